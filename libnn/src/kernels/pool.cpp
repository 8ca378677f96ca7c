// max_pool2d forward and backward. Padding reads as -inf (PyTorch semantics).
#include <algorithm>
#include <limits>
#include <vector>

#include "nn/dispatch.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

static int64_t pool_out(int64_t in, int64_t k, int64_t s, int64_t p) { return (in + 2 * p - k) / s + 1; }

Tensor max_pool2d(Context& ctx, const Tensor& x_in, const Pool2dParams& p, std::vector<int64_t>* argmax) {
  NN_CHECK(x_in.dim() == 4, "max_pool2d: expects (B,C,H,W), got " + x_in.str());
  NN_CHECK(p.kernel[0] >= 1 && p.kernel[1] >= 1 && p.stride[0] >= 1 && p.stride[1] >= 1,
           "max_pool2d: kernel and stride must be >= 1");
  NN_CHECK(p.padding[0] * 2 <= p.kernel[0] && p.padding[1] * 2 <= p.kernel[1],
           "max_pool2d: padding must be at most half the kernel");
  Tensor x = x_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3);
  const int64_t OH = pool_out(H, p.kernel[0], p.stride[0], p.padding[0]);
  const int64_t OW = pool_out(W, p.kernel[1], p.stride[1], p.padding[1]);
  NN_CHECK(OH > 0 && OW > 0, "max_pool2d: output would be empty for input " + x.str());
  Tensor y = Tensor::empty({B, C, OH, OW}, x.dtype());
  if (argmax) argmax->assign(B * C * OH * OW, 0);
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    T* py = y.data<T>();
    if (!argmax && p.stride[0] == 1 && p.stride[1] == 1 && H > 0 && W > 0) {
      // Inference (no argmax), stride 1 (SPPF): the window max is the max over rows of the max
      // over columns, two passes of KH and KW compares instead of KH*KW per output. Same values
      // as the loop below for finite inputs (a NaN may propagate differently). Threads only for
      // big inputs: at SPPF's 20x20 maps a second thread costs more than it saves.
      const int64_t KH = p.kernel[0], KW = p.kernel[1], ph = p.padding[0], pw = p.padding[1];
#pragma omp parallel num_threads(ctx.threads()) if (B * C * H * W >= tiling::kPoolParallelMin)
      {
        std::vector<T> rowmax(static_cast<size_t>(H * OW));
#pragma omp for schedule(static)
        for (int64_t bc = 0; bc < B * C; ++bc) {
          const T* plane = px + bc * H * W;
          for (int64_t h = 0; h < H; ++h) {
            const T* in = plane + h * W;
            T* rm = rowmax.data() + h * OW;
            for (int64_t ow = 0; ow < OW; ++ow) {
              const int64_t lo = std::max<int64_t>(0, ow - pw), hi = std::min<int64_t>(W, ow - pw + KW);
              T best = in[lo];
              for (int64_t iw = lo + 1; iw < hi; ++iw) best = in[iw] > best ? in[iw] : best;
              rm[ow] = best;
            }
          }
          T* out = py + bc * OH * OW;
          for (int64_t oh = 0; oh < OH; ++oh) {
            const int64_t lo = std::max<int64_t>(0, oh - ph), hi = std::min<int64_t>(H, oh - ph + KH);
            T* o = out + oh * OW;
            std::copy(rowmax.data() + lo * OW, rowmax.data() + (lo + 1) * OW, o);
            for (int64_t ih = lo + 1; ih < hi; ++ih) {
              const T* r = rowmax.data() + ih * OW;
              for (int64_t ow = 0; ow < OW; ++ow) o[ow] = r[ow] > o[ow] ? r[ow] : o[ow];
            }
          }
        }
      }
      return;
    }
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
    for (int64_t bc = 0; bc < B * C; ++bc) {
      const T* plane = px + bc * H * W;
      for (int64_t oh = 0; oh < OH; ++oh)
        for (int64_t ow = 0; ow < OW; ++ow) {
          T best = -std::numeric_limits<T>::infinity();
          int64_t bi = -1;
          for (int64_t kh = 0; kh < p.kernel[0]; ++kh) {
            const int64_t ih = oh * p.stride[0] - p.padding[0] + kh;
            if (ih < 0 || ih >= H) continue;
            for (int64_t kw = 0; kw < p.kernel[1]; ++kw) {
              const int64_t iw = ow * p.stride[1] - p.padding[1] + kw;
              if (iw < 0 || iw >= W) continue;
              const T v = plane[ih * W + iw];
              if (bi < 0 || v > best) {
                best = v;
                bi = ih * W + iw;
              }
            }
          }
          const int64_t o = (bc * OH + oh) * OW + ow;
          py[o] = best;
          if (argmax) (*argmax)[o] = bc * H * W + bi;
        }
    }
  });
  return y;
}


}  // namespace nn::kernels
