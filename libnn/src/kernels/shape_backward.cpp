// Backward of max_pool2d and nearest upsampling (nn_autograd: not linked by inference).
#include "nn/dispatch.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

Tensor max_pool2d_backward(const Tensor& gy_in, const Shape& x_shape, const std::vector<int64_t>& argmax) {
  Tensor gy = gy_in.contiguous();
  NN_CHECK(static_cast<int64_t>(argmax.size()) == gy.numel(), "max_pool2d_backward: argmax size mismatch");
  Tensor gx = Tensor::zeros(x_shape, gy.dtype());
  dispatch(gy.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* pg = gy.data<T>();
    T* px = gx.data<T>();
    for (int64_t i = 0; i < gy.numel(); ++i) px[argmax[i]] += pg[i];
  });
  return gx;
}

namespace {
// Each (B,C) plane's gradient sums its s x s blocks; the planes are split over `threads` (the same
// additions in the same order for any thread count).
Tensor upsample_backward_planes(int threads, const Tensor& gy_in, int64_t s) {
  Tensor gy = gy_in.contiguous();
  const int64_t H = gy.size(2) / s, W = gy.size(3) / s, BC = gy.size(0) * gy.size(1);
  Tensor gx = Tensor::zeros({gy.size(0), gy.size(1), H, W}, gy.dtype());
  dispatch(gy.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* pg = gy.data<T>();
    T* px = gx.data<T>();
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1 && gy.numel() > tiling::kCopyParallelMin)
    for (int64_t p = 0; p < BC; ++p)
      for (int64_t h = 0; h < H * s; ++h) {
        T* row = px + (p * H + h / s) * W;
        const T* in = pg + (p * H * s + h) * W * s;
        // the same additions in the same order as row[w / s] += in[w], without a division each
        for (int64_t w = 0; w < W; ++w) {
          T v = row[w];
          for (int64_t k = 0; k < s; ++k) v += in[w * s + k];
          row[w] = v;
        }
      }
  });
  return gx;
}
}  // namespace

Tensor upsample_nearest_backward(const Tensor& gy, int64_t s) { return upsample_backward_planes(1, gy, s); }
Tensor upsample_nearest_backward(Context& ctx, const Tensor& gy, int64_t s) {
  return upsample_backward_planes(ctx.threads(), gy, s);
}

Tensor index_select_backward(const Tensor& gy_in, const Shape& x_shape, const std::vector<int64_t>& index) {
  Tensor gy = gy_in.contiguous();
  Tensor gx = Tensor::zeros(x_shape, gy.dtype());
  const int64_t row = x_shape[0] ? shape_numel(x_shape) / x_shape[0] : 0;
  dispatch(gy.dtype(), [&](auto tag) {
    using T = NN_TYPE(tag);
    const T* pg = gy.data<T>();
    T* po = gx.data<T>();
    for (size_t i = 0; i < index.size(); ++i)
      for (int64_t k = 0; k < row; ++k) po[index[i] * row + k] += pg[i * row + k];
  });
  return gx;
}

}  // namespace nn::kernels
