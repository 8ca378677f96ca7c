// conv2d backward. Per image (or, for small outputs, per group of nb images whose columns lie side
// by side: N below becomes nb*N) and group (col recomputed, not stored: memory over time):
//   gW_g += gy_g (OC/G, N) x col^T (N, K)       per work item of images, then summed (weight_grad)
//   gcol  = W_g^T (K, OC/G) x gy_g (OC/G, N);   gx = col2im(gcol)
//   gbias = sum of gy over batch and positions
// Stride 1, dilation 1 (the model's 3x3 bottlenecks): gx is itself a convolution, of gy with the
// weights flipped in space and swapped in/out (padding k-1-p), so it runs on the tiled forward
// path (im2col tiles in cache) instead of a K x N gcol matrix written and read back by col2im.
#ifdef _OPENMP
#include <omp.h>
#endif

#include <algorithm>

#include "im2col_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {

// The weight gradient gw (OC, Cg*KH*KW) += sum over the batch of gy_b x col_b^T, per group.
// x (B,C,H,W), gy (B,OC,OH,OW). The batch is cut into work items of nb images (nb from the layer's
// shape only, at most half the batch, so two threads always share the work); each item is one
// thread's serial GEMMs into its own partial sum: a big image's columns a cache-sized chunk at a
// time (im2col of the chunk, then gy's chunk x its transpose), small images side by side in one
// GEMM. The partial sums are then added in item order, so the values do not depend on the thread
// count, and no GEMM is split into panels that would each pack the same operand again.
template <class T>
void weight_grad(Context& ctx, const T* px, const T* pg, int64_t B, int64_t C, int64_t H, int64_t W, int64_t OC,
                 int64_t KH, int64_t KW, int64_t G, const Conv2dParams& p, int64_t OH, int64_t OW, T* gw) {
  const int64_t Cg = C / G, OCg = OC / G, K = Cg * KH * KW, N = OH * OW;
  const bool direct = KH == 1 && KW == 1 && p.stride[0] == 1 && p.stride[1] == 1 && p.padding[0] == 0 &&
                      p.padding[1] == 0;
  const int64_t half = std::max<int64_t>(1, B / 2);
  const int64_t nb = N < 1024 ? std::clamp<int64_t>((int64_t(1) << 20) / std::max<int64_t>(1, K * N), 1, half) : 1;
  const int64_t items = (B + nb - 1) / nb, L = nb * N;
  // a big image's column chunk: about 1 MB of columns (four forward tiles)
  const int64_t chunk = nb > 1 ? L : std::min(N, 4 * tiling::column_tile_cap(K));
  const int threads = ctx.threads();
  const GemmPrecision prec = ctx.gemm_precision();
  ScratchScope scratch(ctx.scratch());
  T* partial = scratch.alloc<T>(items * OC * K);
  const bool need_col = !direct || nb > 1;
  T* cols = need_col ? scratch.alloc<T>(threads * K * chunk) : nullptr;
  T* gys = nb > 1 ? scratch.alloc<T>(threads * OCg * L) : nullptr;
#pragma omp parallel num_threads(threads) if (items > 1 && 2.0 * OC * K * N * B > tiling::kConvParallelMinFlops)
  {
    int tid = 0;
#ifdef _OPENMP
    tid = omp_get_thread_num();
#endif
    T* col = cols ? cols + tid * K * chunk : nullptr;
    T* gyc = gys ? gys + tid * OCg * L : nullptr;
#pragma omp for schedule(dynamic, 1)
    for (int64_t it = 0; it < items; ++it) {
      const int64_t b0 = it * nb, n_img = std::min(nb, B - b0);
      T* part = partial + it * OC * K;
      for (int64_t gi = 0; gi < G; ++gi) {
        T* gwg = part + gi * OCg * K;
        if (nb > 1) {  // small images side by side: gy (OC/G, n_img * N) and columns (K, n_img * N)
          for (int64_t j = 0; j < n_img; ++j) {
            const T* xin = px + ((b0 + j) * C + gi * Cg) * H * W;
            for (int64_t o = 0; o < OCg; ++o) {
              const T* src = pg + ((b0 + j) * OC + gi * OCg + o) * N;
              std::copy(src, src + N, gyc + o * L + j * N);
            }
            if (direct)
              for (int64_t r = 0; r < K; ++r) std::copy(xin + r * N, xin + (r + 1) * N, col + r * L + j * N);
            else
              im2col_tile<T>(xin, Cg, H, W, KH, KW, p, OH, OW, 0, N, col + j * N, L);
          }
          gemm_serial<T>(false, true, OCg, K, n_img * N, T(1), gyc, L, col, L, T(0), gwg, K, prec);
          continue;
        }
        const T* xin = px + (b0 * C + gi * Cg) * H * W;
        const T* gyg = pg + (b0 * OC + gi * OCg) * N;
        for (int64_t n0 = 0; n0 < N; n0 += chunk) {  // one image, chunk by chunk
          const int64_t q = std::min(chunk, N - n0);
          const T beta = n0 == 0 ? T(0) : T(1);
          if (direct) {
            gemm_serial<T>(false, true, OCg, K, q, T(1), gyg + n0, N, xin + n0, N, beta, gwg, K, prec);
          } else {
            im2col_tile<T>(xin, Cg, H, W, KH, KW, p, OH, OW, n0, q, col);
            gemm_serial<T>(false, true, OCg, K, q, T(1), gyg + n0, N, col, q, beta, gwg, K, prec);
          }
        }
      }
    }
    // the items' sums, in item order for every element
#pragma omp for schedule(static)
    for (int64_t i = 0; i < OC * K; ++i) {
      T v = partial[i];
      for (int64_t it = 1; it < items; ++it) v += partial[it * OC * K + i];
      gw[i] = v;
    }
  }
}

}  // namespace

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
  if (need_w) {
    g.w = Tensor::empty(w.shape(), w.dtype());
    dispatch(x.dtype(), [&](auto tag_T) {
      using T = NN_TYPE(tag_T);
      weight_grad<T>(ctx, x.data<T>(), gy.data<T>(), B, C, H, W, OC, KH, KW, G, p, OH, OW, g.w.data<T>());
    });
  }
  if (need_bias) g.bias = Tensor::zeros({OC}, x.dtype());
  // The input gradient of the convs not done as a conv above (1x1, strided). Images per GEMM: small
  // outputs (the deep layers at training sizes) multiply several images' columns side by side, so
  // the packing of W^T is shared by nb images; at most 4M values for the columns' gradient (16 MB
  // in float32).
  const int64_t nb = N < 1024 ? std::clamp<int64_t>((int64_t(4) << 20) / std::max<int64_t>(1, K * N), 1, B) : 1;
  const bool batched = nb > 1;
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    ScratchScope scratch(ctx.scratch());
    const int64_t L = nb * N;  // columns of one GEMM
    T* gcol = need_x && (!direct || batched) ? scratch.alloc<T>(K * L) : nullptr;
    T* gyc = batched ? scratch.alloc<T>(OCg * L) : nullptr;
    const T* pw = w.data<T>();
    const T* pg = gy.data<T>();
    for (int64_t b0 = 0; need_x && b0 < B; b0 += nb) {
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
