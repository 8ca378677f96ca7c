// Deformable conv backward, per image (col recomputed rather than stored):
//   gW    += gy (OC, N) x col^T (N, C*KK)
//   gcol   = W^T (C*KK, OC) x gy (OC, N)
//   gx     : each gcol entry scattered with mask * bilinear weights        (parallel over channels)
//   goff   : sum_c gcol * mask * d sample / d(y,x)                         (parallel over taps)
//   gmask  : sum_c gcol * sample
#include "deform_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"

namespace nn::kernels {

DeformConv2dGrads deform_conv2d_backward(Context& ctx, const Tensor& x_in, const Tensor& off_in,
                                         const Tensor& mask_in, const Tensor& w_in, const Tensor& gy_in,
                                         const DeformConv2dParams& p, bool need_bias) {
  Tensor x = x_in.contiguous(), off = off_in.contiguous(), w = w_in.contiguous(), gy = gy_in.contiguous();
  Tensor mask = mask_in.defined() ? mask_in.contiguous() : Tensor();
  const int64_t B = x.size(0), OC = w.size(0);
  DeformGeom g{x.size(1), x.size(2), x.size(3), w.size(2), w.size(3), gy.size(2), gy.size(3), p};
  const int64_t KK = g.KH * g.KW, K = g.C * KK, N = g.OH * g.OW, HW = g.H * g.W;
  NN_CHECK(gy.shape() == Shape({B, OC, g.OH, g.OW}), "deform_conv2d_backward: gradient " + gy.str());
  DeformConv2dGrads r;
  r.x = Tensor::zeros(x.shape(), x.dtype());
  r.offset = Tensor::zeros(off.shape(), x.dtype());
  if (mask.defined()) r.mask = Tensor::zeros(mask.shape(), x.dtype());
  r.w = Tensor::zeros(w.shape(), x.dtype());
  if (need_bias) r.bias = Tensor::zeros({OC}, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    ScratchScope scratch(ctx.scratch());
    T* col = scratch.alloc<T>(K * N);
    T* gcol = scratch.alloc<T>(K * N);
    for (int64_t b = 0; b < B; ++b) {
      const T* im = x.data<T>() + b * g.C * HW;
      const T* ob = off.data<T>() + b * 2 * KK * N;
      const T* mb = mask.defined() ? mask.data<T>() + b * KK * N : nullptr;
      const T* gyb = gy.data<T>() + b * OC * N;
      deform_im2col<T>(ctx, g, im, ob, mb, col);
      gemm<T>(ctx, false, true, OC, K, N, T(1), gyb, N, col, N, T(1), r.w.data<T>(), K);
      gemm<T>(ctx, true, false, K, N, OC, T(1), w.data<T>(), K, gyb, N, T(0), gcol, N);

      T* gxb = r.x.data<T>() + b * g.C * HW;
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
      for (int64_t c = 0; c < g.C; ++c) {
        T* plane = gxb + c * HW;
        for (int64_t k = 0; k < KK; ++k) {
          const T* gc = gcol + (c * KK + k) * N;
          for (int64_t oh = 0; oh < g.OH; ++oh)
            for (int64_t ow = 0; ow < g.OW; ++ow) {
              const int64_t pos = oh * g.OW + ow;
              const T yy = T(g.base_y(k, oh)) + ob[2 * k * N + pos];
              const T xx = T(g.base_x(k, ow)) + ob[(2 * k + 1) * N + pos];
              const T m = mb ? mb[k * N + pos] : T(1);
              deform_bilinear_scatter(plane, g.H, g.W, yy, xx, gc[pos] * m);
            }
        }
      }

      T* gob = r.offset.data<T>() + b * 2 * KK * N;
      T* gmb = mask.defined() ? r.mask.data<T>() + b * KK * N : nullptr;
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
      for (int64_t kp = 0; kp < KK * N; ++kp) {
        const int64_t k = kp / N, pos = kp % N, oh = pos / g.OW, ow = pos % g.OW;
        const T yy = T(g.base_y(k, oh)) + ob[2 * k * N + pos];
        const T xx = T(g.base_x(k, ow)) + ob[(2 * k + 1) * N + pos];
        const T m = mb ? mb[k * N + pos] : T(1);
        T sy = 0, sx = 0, sm = 0;
        for (int64_t c = 0; c < g.C; ++c) {
          const T* plane = im + c * HW;
          const T gc = gcol[(c * KK + k) * N + pos];
          T dy, dx;
          deform_bilinear_grad_coord(plane, g.H, g.W, yy, xx, &dy, &dx);
          sy += gc * m * dy;
          sx += gc * m * dx;
          if (gmb) sm += gc * deform_bilinear(plane, g.H, g.W, yy, xx);
        }
        gob[2 * k * N + pos] = sy;
        gob[(2 * k + 1) * N + pos] = sx;
        if (gmb) gmb[k * N + pos] = sm;
      }
    }
    if (need_bias) {
      T* gbp = r.bias.data<T>();
      for (int64_t o = 0; o < OC; ++o) {
        double s = 0;
        for (int64_t b = 0; b < B; ++b)
          for (int64_t i = 0; i < N; ++i) s += gy.data<T>()[(b * OC + o) * N + i];
        gbp[o] = static_cast<T>(s);
      }
    }
  });
  return r;
}

}  // namespace nn::kernels
