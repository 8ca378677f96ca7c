// conv2d backward. Per image (or, for small outputs, per group of nb images whose columns lie side
// by side: N below becomes nb*N) and group (col recomputed, not stored: memory over time):
//   gW_g += gy_g (OC/G, N) x col^T (N, K)       accumulated over the batch in image order
//   gcol  = W_g^T (K, OC/G) x gy_g (OC/G, N);   gx = col2im(gcol)
//   gbias = sum of gy over batch and positions
// Stride 1, dilation 1 (the model's 3x3 bottlenecks): gx is itself a convolution, of gy with the
// weights flipped in space and swapped in/out (padding k-1-p), so it runs on the tiled forward
// path (im2col tiles in cache) instead of a K x N gcol matrix written and read back by col2im.
#include <algorithm>

#include "im2col_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

Conv2dGrads conv2d_backward(Context& ctx, const Tensor& x_in, const Tensor& w_in, const Tensor& gy_in,
                            const Conv2dParams& p, bool need_x, bool need_w, bool need_bias) {
  Tensor x = x_in.contiguous(), w = w_in.contiguous(), gy = gy_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3);
  const int64_t OC = w.size(0), KH = w.size(2), KW = w.size(3), G = p.groups;
  const int64_t OH = gy.size(2), OW = gy.size(3);
  NN_CHECK(gy.dim() == 4 && gy.size(0) == B && gy.size(1) == OC, "conv2d_backward: gradient " + gy.str());
  const int64_t Cg = C / G, OCg = OC / G, K = Cg * KH * KW, N = OH * OW;
  const bool direct = KH == 1 && KW == 1 && p.stride[0] == 1 && p.stride[1] == 1 && p.padding[0] == 0 &&
                      p.padding[1] == 0;
  Conv2dGrads g;
  const bool as_conv = need_x && !direct && p.stride[0] == 1 && p.stride[1] == 1 && p.dilation[0] == 1 &&
                       p.dilation[1] == 1 && p.padding[0] <= KH - 1 && p.padding[1] <= KW - 1;
  if (as_conv) {
    // wt (C, OC/G, KH, KW): wt[g*Cg + c][o][kh][kw] = w[g*OCg + o][c][KH-1-kh][KW-1-kw]
    Tensor wt = Tensor::empty({C, OCg, KH, KW}, w.dtype());
    dispatch(w.dtype(), [&](auto tag_T) {
      using T = NN_TYPE(tag_T);
      const T* pw = w.data<T>();
      T* pt = wt.data<T>();
      // a strided gather over all the weights (2.4M of them for a 512-channel 3x3): split over threads
#pragma omp parallel for collapse(2) num_threads(ctx.threads()) schedule(static) if (w.numel() > tiling::kCopyParallelMin)
      for (int64_t gi = 0; gi < G; ++gi)
        for (int64_t c = 0; c < Cg; ++c)
          for (int64_t o = 0; o < OCg; ++o)
            for (int64_t kh = 0; kh < KH; ++kh)
              for (int64_t kw = 0; kw < KW; ++kw)
                pt[(((gi * Cg + c) * OCg + o) * KH + kh) * KW + kw] =
                    pw[(((gi * OCg + o) * Cg + c) * KH + (KH - 1 - kh)) * KW + (KW - 1 - kw)];
    });
    Conv2dParams q;
    q.padding = {KH - 1 - p.padding[0], KW - 1 - p.padding[1]};
    q.groups = G;
    g.x = conv2d(ctx, gy, wt, Tensor(), q);
    NN_CHECK(g.x.shape() == x.shape(), "conv2d_backward: input gradient " + g.x.str() + " for input " + x.str());
    need_x = false;  // done
  } else if (need_x) {
    g.x = Tensor::zeros(x.shape(), x.dtype());
  }
  if (need_w) g.w = Tensor::zeros(w.shape(), w.dtype());
  if (need_bias) g.bias = Tensor::zeros({OC}, x.dtype());
  // Images per GEMM: small outputs (the deep layers at training sizes) multiply several images'
  // columns side by side, so the weight gradient's inner dimension is nb * N instead of N (16-144)
  // and the packing of gy and of W^T is shared by nb images; at most 4M values each for the
  // columns and their gradient (32 MB in float32).
  const int64_t nb = N < 1024 ? std::clamp<int64_t>((int64_t(4) << 20) / std::max<int64_t>(1, K * N), 1, B) : 1;
  const bool batched = nb > 1;
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    ScratchScope scratch(ctx.scratch());
    const int64_t L = nb * N;  // columns of one GEMM
    T* col = direct && !batched ? nullptr : scratch.alloc<T>(K * L);
    T* gcol = need_x && (!direct || batched) ? scratch.alloc<T>(K * L) : nullptr;
    T* gyc = batched ? scratch.alloc<T>(OCg * L) : nullptr;
    const T* px = x.data<T>();
    const T* pw = w.data<T>();
    const T* pg = gy.data<T>();
    for (int64_t b0 = 0; b0 < B; b0 += nb) {
      const int64_t n_img = std::min(nb, B - b0), cols = n_img * N, ld = batched ? L : N;
      for (int64_t gi = 0; gi < G; ++gi) {
        // gy of the images as (OC/G, cols): the plane itself for one image, else copied side by side
        const T* gyg = pg + (b0 * OC + gi * OCg) * N;
        if (batched) {
          for (int64_t j = 0; j < n_img; ++j)
            for (int64_t o = 0; o < OCg; ++o) {
              const T* src = pg + ((b0 + j) * OC + gi * OCg + o) * N;
              std::copy(src, src + N, gyc + o * L + j * N);
            }
          gyg = gyc;
        }
        if (need_w) {
          const T* cols_m = px + (b0 * C + gi * Cg) * H * W;  // direct, one image: the input plane
          if (!direct || batched) {
            for (int64_t j = 0; j < n_img; ++j)
              im2col<T>(ctx, px + ((b0 + j) * C + gi * Cg) * H * W, Cg, H, W, KH, KW, p, OH, OW, col + j * N, ld);
            cols_m = col;
          }
          gemm<T>(ctx, false, true, OCg, K, cols, T(1), gyg, ld, cols_m, ld, T(1), g.w.data<T>() + gi * OCg * K, K);
        }
        if (need_x) {
          if (direct && !batched) {
            T* gxin = g.x.data<T>() + (b0 * C + gi * Cg) * H * W;
            gemm<T>(ctx, true, false, K, N, OCg, T(1), pw + gi * OCg * K, K, gyg, N, T(0), gxin, N);
            continue;
          }
          gemm<T>(ctx, true, false, K, cols, OCg, T(1), pw + gi * OCg * K, K, gyg, ld, T(0), gcol, ld);
          for (int64_t j = 0; j < n_img; ++j) {
            T* gxin = g.x.data<T>() + ((b0 + j) * C + gi * Cg) * H * W;
            if (direct) {  // gcol rows are the input gradient's channels
              for (int64_t r = 0; r < K; ++r) std::copy(gcol + r * ld + j * N, gcol + r * ld + (j + 1) * N, gxin + r * N);
            } else {
              col2im_add<T>(ctx, gcol + j * N, Cg, H, W, KH, KW, p, OH, OW, gxin, ld);
            }
          }
        }
      }
    }
    if (need_bias) {
      T* gb = g.bias.data<T>();
      for (int64_t o = 0; o < OC; ++o) {
        double s = 0;
        for (int64_t b = 0; b < B; ++b) {
          const T* row = pg + (b * OC + o) * N;
          for (int64_t i = 0; i < N; ++i) s += row[i];
        }
        gb[o] = static_cast<T>(s);
      }
    }
  });
  return g;
}

}  // namespace nn::kernels
