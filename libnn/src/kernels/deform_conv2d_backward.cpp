// Deformable conv backward, per image or, for small outputs, per group of nb images whose columns lie
// side by side in the two GEMMs (col recomputed rather than stored):
//   gW    += gy (OC, N) x col^T (N, C*KK)
//   gcol   = W^T (C*KK, OC) x gy (OC, N)
//   gx     : each gcol entry scattered with mask * bilinear weights        (parallel over channels)
//   goff   : sum_c gcol * mask * d sample / d(y,x)                         (parallel over taps)
//   gmask  : sum_c gcol * sample
#include <algorithm>
#include <cstdint>
#include <vector>

#include "deform_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {

// Input, offset and mask gradients of image b from its column gradients gcol (C*KK, N) with leading
// dimension ldg (other images' columns may lie beside them).
// threads: the OpenMP threads to use (1 inside the caller's parallel loop over images).
template <class T>
void sampling_gradients(int threads, const DeformGeom& g, const T* x, const T* off_all, const T* mask_all,
                        const T* gcol, int64_t ldg, int64_t b, DeformConv2dGrads& r) {
  const int64_t KK = g.KH * g.KW, N = g.OH * g.OW, HW = g.H * g.W;
  const T* im = x + b * g.C * HW;
  const T* ob = off_all + b * 2 * KK * N;
  const T* mb = mask_all ? mask_all + b * KK * N : nullptr;
    // The sampling point of tap k at pos is the same for every channel: its floor, fractions and
    // corner flags are computed once per image here, then used for all C channels (before, each
    // channel recomputed them). The arithmetic per channel is unchanged (same products in the
    // same order, as in deform_bilinear / _grad_coord / _scatter), so the gradients equal the
    // per-channel formulas up to the compiler's FMA contraction.
    std::vector<int32_t> idx(static_cast<size_t>(4 * KK * N));
    std::vector<T> fy(static_cast<size_t>(KK * N)), fx(static_cast<size_t>(KK * N));
    // bits 0-3: corner (00,01,10,11) inside the image; bit 4: the sample is inside (bilinear's test)
    std::vector<uint8_t> flags(static_cast<size_t>(KK * N));
#pragma omp parallel for num_threads(threads) schedule(static)
    for (int64_t kp = 0; kp < KK * N; ++kp) {
      const int64_t k = kp / N, pos = kp % N, oh = pos / g.OW, ow = pos % g.OW;
      const T yy = T(g.base_y(k, oh)) + ob[2 * k * N + pos];
      const T xx = T(g.base_x(k, ow)) + ob[(2 * k + 1) * N + pos];
      const int64_t y0 = static_cast<int64_t>(std::floor(yy)), x0 = static_cast<int64_t>(std::floor(xx));
      const int64_t y1 = y0 + 1, x1 = x0 + 1;
      const bool vy0 = y0 >= 0 && y0 < g.H, vy1 = y1 >= 0 && y1 < g.H, vx0 = x0 >= 0 && x0 < g.W,
                 vx1 = x1 >= 0 && x1 < g.W;
      const bool inside = deform_in_range(g.H, g.W, yy, xx);
      flags[kp] = static_cast<uint8_t>((vy0 && vx0) | (vy0 && vx1) << 1 | (vy1 && vx0) << 2 | (vy1 && vx1) << 3 |
                                       inside << 4);
      int32_t* I = idx.data() + 4 * kp;
      I[0] = (vy0 && vx0) ? static_cast<int32_t>(y0 * g.W + x0) : 0;
      I[1] = (vy0 && vx1) ? static_cast<int32_t>(y0 * g.W + x1) : 0;
      I[2] = (vy1 && vx0) ? static_cast<int32_t>(y1 * g.W + x0) : 0;
      I[3] = (vy1 && vx1) ? static_cast<int32_t>(y1 * g.W + x1) : 0;
      fy[kp] = yy - T(y0);
      fx[kp] = xx - T(x0);
    }

    // gx: scatter of gcol * mask with the bilinear weights (deform_bilinear_scatter); one thread
    // per channel plane, taps and positions in order.
    T* gxb = r.x.data<T>() + b * g.C * HW;
#pragma omp parallel for num_threads(threads) schedule(static)
    for (int64_t c = 0; c < g.C; ++c) {
      T* plane = gxb + c * HW;
      for (int64_t k = 0; k < KK; ++k) {
        const T* gc = gcol + (c * KK + k) * ldg;
        for (int64_t pos = 0; pos < N; ++pos) {
          const int64_t kp = k * N + pos;
          const uint8_t f = flags[kp];
          if (!(f & 16)) continue;
          const T m = mb ? mb[kp] : T(1);
          const T gv = gc[pos] * m;
          const T ly = fy[kp], lx = fx[kp], hy = T(1) - ly, hx = T(1) - lx;
          const int32_t* I = idx.data() + 4 * kp;
          if (f & 1) plane[I[0]] += gv * hy * hx;
          if (f & 2) plane[I[1]] += gv * hy * lx;
          if (f & 4) plane[I[2]] += gv * ly * hx;
          if (f & 8) plane[I[3]] += gv * ly * lx;
        }
      }
    }

    // goff, gmask: sums over channels (deform_bilinear_grad_coord, deform_bilinear), for a chunk of
    // positions at a time with the channel loop outside, so planes and gcol rows are read in order.
    T* gob = r.offset.data<T>() + b * 2 * KK * N;
    T* gmb = mask_all ? r.mask.data<T>() + b * KK * N : nullptr;
    constexpr int64_t kChunk = tiling::kDeformChunk;
    const int64_t nchunks = (N + kChunk - 1) / kChunk;
#pragma omp parallel num_threads(threads)
    {
      std::vector<T> sy(static_cast<size_t>(KK * kChunk)), sx(sy.size()), sm(sy.size());
#pragma omp for schedule(static)
      for (int64_t ch = 0; ch < nchunks; ++ch) {
        const int64_t p0 = ch * kChunk, np = std::min(kChunk, N - p0);
        std::fill(sy.begin(), sy.end(), T(0));
        std::fill(sx.begin(), sx.end(), T(0));
        std::fill(sm.begin(), sm.end(), T(0));
        for (int64_t c = 0; c < g.C; ++c) {
          const T* plane = im + c * HW;
          for (int64_t k = 0; k < KK; ++k) {
            const T* gc = gcol + (c * KK + k) * ldg + p0;
            T* ay = sy.data() + k * kChunk;
            T* ax = sx.data() + k * kChunk;
            T* am = sm.data() + k * kChunk;
            for (int64_t j = 0; j < np; ++j) {
              const int64_t kp = k * N + p0 + j;
              const uint8_t f = flags[kp];
              const int32_t* I = idx.data() + 4 * kp;
              const T v00 = (f & 1) ? plane[I[0]] : T(0), v01 = (f & 2) ? plane[I[1]] : T(0);
              const T v10 = (f & 4) ? plane[I[2]] : T(0), v11 = (f & 8) ? plane[I[3]] : T(0);
              const T ly = fy[kp], lx = fx[kp];
              const T dy = lx * (v11 - v01) + (T(1) - lx) * (v10 - v00);
              const T dx = ly * (v11 - v10) + (T(1) - ly) * (v01 - v00);
              const T m = mb ? mb[kp] : T(1);
              ay[j] += gc[j] * m * dy;
              ax[j] += gc[j] * m * dx;
              if (gmb) {
                const T hy = T(1) - ly, hx = T(1) - lx;
                const T smp = (f & 16) ? hy * hx * v00 + hy * lx * v01 + ly * hx * v10 + ly * lx * v11 : T(0);
                am[j] += gc[j] * smp;
              }
            }
          }
        }
        for (int64_t k = 0; k < KK; ++k)
          for (int64_t j = 0; j < np; ++j) {
            gob[2 * k * N + p0 + j] = sy[k * kChunk + j];
            gob[(2 * k + 1) * N + p0 + j] = sx[k * kChunk + j];
            if (gmb) gmb[k * N + p0 + j] = sm[k * kChunk + j];
          }
      }
    }
}

}  // namespace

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
    // Small outputs: the two GEMMs take nb images' columns side by side (inner dimension nb * N for
    // the weight gradient), as in conv2d_backward; the sampling gradients stay per image.
    const int64_t nb = N < 1024 ? std::clamp<int64_t>((int64_t(4) << 20) / std::max<int64_t>(1, K * N), 1, B) : 1;
    const int64_t L = nb * N;
    T* col = scratch.alloc<T>(K * L);
    T* gcol_all = scratch.alloc<T>(K * L);
    T* gyc = nb > 1 ? scratch.alloc<T>(OC * L) : nullptr;
    const int threads = ctx.threads();
    for (int64_t b0 = 0; b0 < B; b0 += nb) {
      const int64_t n_img = std::min(nb, B - b0), cols = n_img * N;
      const T* gyg = gy.data<T>() + b0 * OC * N;
      if (gyc) {
        for (int64_t j = 0; j < n_img; ++j)
          for (int64_t o = 0; o < OC; ++o) {
            const T* src = gy.data<T>() + ((b0 + j) * OC + o) * N;
            std::copy(src, src + N, gyc + o * L + j * N);
          }
        gyg = gyc;
      }
      // Several small images: one image per thread (the per-image loops have too few positions
      // to split: down4 at 128 px has 16), each image's work on one thread as with one thread.
      const bool by_image = threads > 1 && n_img >= threads && (N <= 512 || n_img % threads == 0);
      const int inner = by_image ? 1 : threads;
      const T* mp = mask.defined() ? mask.data<T>() : nullptr;
#pragma omp parallel for num_threads(threads) schedule(static) if (by_image)
      for (int64_t j = 0; j < n_img; ++j)
        deform_im2col<T>(inner, g, x.data<T>() + (b0 + j) * g.C * HW, off.data<T>() + (b0 + j) * 2 * KK * N,
                         mp ? mp + (b0 + j) * KK * N : nullptr, col + j * N, L);
      gemm<T>(ctx, false, true, OC, K, cols, T(1), gyg, L, col, L, T(1), r.w.data<T>(), K);
      gemm<T>(ctx, true, false, K, cols, OC, T(1), w.data<T>(), K, gyg, L, T(0), gcol_all, L);
#pragma omp parallel for num_threads(threads) schedule(static) if (by_image)
      for (int64_t j = 0; j < n_img; ++j)
        sampling_gradients(inner, g, x.data<T>(), off.data<T>(), mp, gcol_all + j * N, L, b0 + j, r);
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
