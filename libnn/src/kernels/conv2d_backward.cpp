// conv2d backward. Per image and group (col recomputed, not stored: memory over time):
//   gW_g += gy_g (OC/G, N) x col^T (N, K)       accumulated over the batch in image order
//   gcol  = W_g^T (K, OC/G) x gy_g (OC/G, N);   gx = col2im(gcol)
//   gbias = sum of gy over batch and positions
// Stride 1, dilation 1 (the model's 3x3 bottlenecks): gx is itself a convolution, of gy with the
// weights flipped in space and swapped in/out (padding k-1-p), so it runs on the tiled forward
// path (im2col tiles in cache) instead of a K x N gcol matrix written and read back by col2im.
#include "im2col_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"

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
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    ScratchScope scratch(ctx.scratch());
    T* col = direct ? nullptr : scratch.alloc<T>(K * N);
    T* gcol = (need_x && !direct) ? scratch.alloc<T>(K * N) : nullptr;
    const T* px = x.data<T>();
    const T* pw = w.data<T>();
    const T* pg = gy.data<T>();
    for (int64_t b = 0; b < B; ++b)
      for (int64_t gi = 0; gi < G; ++gi) {
        const T* gyg = pg + (b * OC + gi * OCg) * N;
        const T* xin = px + (b * C + gi * Cg) * H * W;
        if (need_w) {
          const T* cols = xin;
          if (!direct) {
            im2col<T>(ctx, xin, Cg, H, W, KH, KW, p, OH, OW, col);
            cols = col;
          }
          gemm<T>(ctx, false, true, OCg, K, N, T(1), gyg, N, cols, N, T(1), g.w.data<T>() + gi * OCg * K, K);
        }
        if (need_x) {
          T* gxin = g.x.data<T>() + (b * C + gi * Cg) * H * W;
          if (direct) {
            gemm<T>(ctx, true, false, K, N, OCg, T(1), pw + gi * OCg * K, K, gyg, N, T(0), gxin, N);
          } else {
            gemm<T>(ctx, true, false, K, N, OCg, T(1), pw + gi * OCg * K, K, gyg, N, T(0), gcol, N);
            col2im_add<T>(ctx, gcol, Cg, H, W, KH, KW, p, OH, OW, gxin);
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
