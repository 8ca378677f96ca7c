// Shape kernels that move data: concat and nearest upsampling.
#include <algorithm>
#include <cstring>

#include "nn/dispatch.h"
#include "nn/kernels.h"

namespace nn::kernels {

Tensor concat(const std::vector<Tensor>& xs, int64_t axis) {
  NN_CHECK(!xs.empty(), "concat: no tensors");
  const Tensor& first = xs[0];
  const int64_t a = wrap_axis(axis, first.dim(), "concat");
  Shape out = first.shape();
  out[a] = 0;
  for (size_t i = 0; i < xs.size(); ++i) {
    const Tensor& t = xs[i];
    NN_CHECK(t.dim() == first.dim() && t.dtype() == first.dtype(),
             "concat: tensor " + std::to_string(i) + " is " + t.str() + ", first is " + first.str());
    for (int64_t d = 0; d < t.dim(); ++d)
      NN_CHECK(d == a || t.size(d) == first.size(d),
               "concat: tensor " + std::to_string(i) + " " + t.str() + " does not match " + first.str() +
                   " outside axis " + std::to_string(a));
    out[a] += t.size(a);
  }
  Tensor y = Tensor::empty(out, first.dtype());
  int64_t at = 0;
  for (const Tensor& t : xs) {
    y.slice(a, at, at + t.size(a)).copy_from(t);
    at += t.size(a);
  }
  return y;
}

Tensor index_select(const Tensor& x_in, const std::vector<int64_t>& index) {
  NN_CHECK(x_in.dim() >= 1, "index_select: needs at least 1-d input");
  Tensor x = x_in.contiguous();
  const int64_t n = x.size(0), row = n ? x.numel() / n : 0;
  Shape out = x.shape();
  out[0] = static_cast<int64_t>(index.size());
  Tensor y = Tensor::empty(out, x.dtype());
  const size_t bytes = row * dtype_size(x.dtype());
  for (size_t i = 0; i < index.size(); ++i) {
    NN_CHECK(index[i] >= 0 && index[i] < n,
             "index_select: index " + std::to_string(index[i]) + " out of range for " + x.str());
    std::memcpy(static_cast<char*>(y.raw_data()) + i * bytes, static_cast<char*>(x.raw_data()) + index[i] * bytes, bytes);
  }
  return y;
}

Tensor upsample_nearest(const Tensor& x_in, int64_t s) {
  NN_CHECK(x_in.dim() == 4, "upsample_nearest: expects (B,C,H,W), got " + x_in.str());
  NN_CHECK(s >= 1, "upsample_nearest: scale must be >= 1");
  Tensor x = x_in.contiguous();
  const int64_t BC = x.size(0) * x.size(1), H = x.size(2), W = x.size(3);
  Tensor y = Tensor::empty({x.size(0), x.size(1), H * s, W * s}, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    T* py = y.data<T>();
    // One widened output row per input row, then s-1 copies of it (no division per element).
    const int64_t Wo = W * s;
    for (int64_t p = 0; p < BC; ++p)
      for (int64_t h = 0; h < H; ++h) {
        const T* row = px + (p * H + h) * W;
        T* out = py + (p * H + h) * s * Wo;
        if (s == 2) {
          for (int64_t w = 0; w < W; ++w) out[2 * w] = out[2 * w + 1] = row[w];
        } else {
          for (int64_t w = 0; w < W; ++w)
            for (int64_t k = 0; k < s; ++k) out[w * s + k] = row[w];
        }
        for (int64_t k = 1; k < s; ++k) std::copy(out, out + Wo, out + k * Wo);
      }
  });
  return y;
}


}  // namespace nn::kernels
