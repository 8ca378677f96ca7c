// Deformable-conv sampling helpers with torchvision.ops.deform_conv2d semantics (internal header).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

// True when (y,x) is close enough to plane (H,W) for a bilinear sample; false outside and for a
// NaN coordinate (written positively so that NaN fails it: floor(NaN) would make garbage indices).
template <class T>
inline bool deform_in_range(int64_t H, int64_t W, T y, T x) {
  return y > T(-1) && y < T(H) && x > T(-1) && x < T(W);
}

// Bilinear sample of plane (H,W) at (y,x); zero outside (torchvision's bilinear_interpolate).
template <class T>
inline T deform_bilinear(const T* plane, int64_t H, int64_t W, T y, T x) {
  if (!deform_in_range(H, W, y, x)) return T(0);
  const int64_t y0 = static_cast<int64_t>(std::floor(y)), x0 = static_cast<int64_t>(std::floor(x));
  const int64_t y1 = y0 + 1, x1 = x0 + 1;
  const T ly = y - T(y0), lx = x - T(x0), hy = T(1) - ly, hx = T(1) - lx;
  const T v00 = (y0 >= 0 && x0 >= 0) ? plane[y0 * W + x0] : T(0);
  const T v01 = (y0 >= 0 && x1 <= W - 1) ? plane[y0 * W + x1] : T(0);
  const T v10 = (y1 <= H - 1 && x0 >= 0) ? plane[y1 * W + x0] : T(0);
  const T v11 = (y1 <= H - 1 && x1 <= W - 1) ? plane[y1 * W + x1] : T(0);
  return hy * hx * v00 + hy * lx * v01 + ly * hx * v10 + ly * lx * v11;
}

// d sample / dy and d sample / dx (torchvision's get_coordinate_weight, both directions at once).
template <class T>
inline void deform_bilinear_grad_coord(const T* plane, int64_t H, int64_t W, T y, T x, T* dy, T* dx) {
  const int64_t y0 = static_cast<int64_t>(std::floor(y)), x0 = static_cast<int64_t>(std::floor(x));
  const int64_t y1 = y0 + 1, x1 = x0 + 1;
  const bool vy0 = y0 >= 0 && y0 < H, vy1 = y1 >= 0 && y1 < H, vx0 = x0 >= 0 && x0 < W, vx1 = x1 >= 0 && x1 < W;
  const T v00 = (vy0 && vx0) ? plane[y0 * W + x0] : T(0);
  const T v01 = (vy0 && vx1) ? plane[y0 * W + x1] : T(0);
  const T v10 = (vy1 && vx0) ? plane[y1 * W + x0] : T(0);
  const T v11 = (vy1 && vx1) ? plane[y1 * W + x1] : T(0);
  const T fx = x - T(x0), fy = y - T(y0);
  *dy = fx * (v11 - v01) + (T(1) - fx) * (v10 - v00);
  *dx = fy * (v11 - v10) + (T(1) - fy) * (v01 - v00);
}

// plane (H,W) += g * bilinear weights at (y,x): the adjoint of deform_bilinear.
template <class T>
inline void deform_bilinear_scatter(T* plane, int64_t H, int64_t W, T y, T x, T g) {
  if (!deform_in_range(H, W, y, x)) return;
  const int64_t y0 = static_cast<int64_t>(std::floor(y)), x0 = static_cast<int64_t>(std::floor(x));
  const int64_t y1 = y0 + 1, x1 = x0 + 1;
  const T ly = y - T(y0), lx = x - T(x0), hy = T(1) - ly, hx = T(1) - lx;
  if (y0 >= 0 && x0 >= 0) plane[y0 * W + x0] += g * hy * hx;
  if (y0 >= 0 && x1 <= W - 1) plane[y0 * W + x1] += g * hy * lx;
  if (y1 <= H - 1 && x0 >= 0) plane[y1 * W + x0] += g * ly * hx;
  if (y1 <= H - 1 && x1 <= W - 1) plane[y1 * W + x1] += g * ly * lx;
}

struct DeformGeom {
  int64_t C, H, W, KH, KW, OH, OW;
  DeformConv2dParams p;
  // Sampling position of tap k = ky*KW+kx at output (oh,ow), before adding the learned offset.
  int64_t base_y(int64_t k, int64_t oh) const { return oh * p.stride[0] - p.padding[0] + (k / KW) * p.dilation[0]; }
  int64_t base_x(int64_t k, int64_t ow) const { return ow * p.stride[1] - p.padding[1] + (k % KW) * p.dilation[1]; }
};

// The sampling point of tap k at output pos is the same for every channel, so its four corner
// indices and bilinear weights (times the mask) are computed once per chunk of positions (a table
// that stays in L2) and then applied to all C planes: the floor / bounds work is done KK*N times,
// not C*KK*N. The gather takes four channels per pass over the table, so each index and weight
// is loaded once for four samples. Versus deform_bilinear(...) * mask the only difference is
// rounding (the mask multiplies the four weights rather than their sum), and a corner outside the
// image contributes weight 0 times pixel (0,0) rather than an exact 0 (differs only in the sign of
// an exact zero, or when that pixel is not finite).
//
// Tables of positions [p0, p0+np) for all taps: tap k's corner c at I/Wt[(k*stride + j)*4 + c] (a
// position's four corners side by side: one pointer each for the gather's loop, which with four
// pointers per table ran out of registers).
// offset (2*KH*KW, OH*OW); mask (KH*KW, OH*OW) or nullptr.
template <class T>
void deform_tap_tables(const DeformGeom& g, const T* offset, const T* mask, int64_t p0, int64_t np, int64_t stride,
                       int32_t* idx, T* wt) {
  const int64_t KK = g.KH * g.KW, N = g.OH * g.OW;
  for (int64_t k = 0; k < KK; ++k) {
    int32_t* I = idx + k * 4 * stride;
    T* Wt = wt + k * 4 * stride;
    const T* offy = offset + (2 * k) * N + p0;
    const T* offx = offset + (2 * k + 1) * N + p0;
    const T* m = mask ? mask + k * N + p0 : nullptr;
    for (int64_t j = 0; j < np; ++j) {
      const int64_t pos = p0 + j, oh = pos / g.OW, ow = pos - oh * g.OW;
      const T y = T(g.base_y(k, oh)) + offy[j], x = T(g.base_x(k, ow)) + offx[j];
      T w00 = 0, w01 = 0, w10 = 0, w11 = 0;
      int64_t i00 = 0, i01 = 0, i10 = 0, i11 = 0;
      if (deform_in_range(g.H, g.W, y, x)) {
        const int64_t y0 = static_cast<int64_t>(std::floor(y)), x0 = static_cast<int64_t>(std::floor(x));
        const int64_t y1 = y0 + 1, x1 = x0 + 1;
        const T ly = y - T(y0), lx = x - T(x0), hy = T(1) - ly, hx = T(1) - lx;
        if (y0 >= 0 && x0 >= 0) w00 = hy * hx, i00 = y0 * g.W + x0;
        if (y0 >= 0 && x1 <= g.W - 1) w01 = hy * lx, i01 = y0 * g.W + x1;
        if (y1 <= g.H - 1 && x0 >= 0) w10 = ly * hx, i10 = y1 * g.W + x0;
        if (y1 <= g.H - 1 && x1 <= g.W - 1) w11 = ly * lx, i11 = y1 * g.W + x1;
      }
      if (m) w00 *= m[j], w01 *= m[j], w10 *= m[j], w11 *= m[j];
      I[4 * j] = static_cast<int32_t>(i00), I[4 * j + 1] = static_cast<int32_t>(i01);
      I[4 * j + 2] = static_cast<int32_t>(i10), I[4 * j + 3] = static_cast<int32_t>(i11);
      Wt[4 * j] = w00, Wt[4 * j + 1] = w01, Wt[4 * j + 2] = w10, Wt[4 * j + 3] = w11;
    }
  }
}

// Columns of positions [p0, p0+np) for channels [c0, c1) from the tables: row (c*KK + k) at
// out + (c*KK + k) * ld.
template <class T>
void deform_gather(const DeformGeom& g, const T* im, int64_t np, int64_t c0, int64_t c1, const int32_t* idx,
                   const T* wt, int64_t stride, T* out, int64_t ld) {
  const int64_t KK = g.KH * g.KW, HW = g.H * g.W;
  int64_t c = c0;
  for (; c + 4 <= c1; c += 4) {
    const T* p0 = im + c * HW;
    const T* p1 = p0 + HW;
    const T* p2 = p1 + HW;
    const T* p3 = p2 + HW;
    for (int64_t k = 0; k < KK; ++k) {
      const int32_t* I = idx + k * 4 * stride;
      const T* Wt = wt + k * 4 * stride;
      T* o0 = out + (c * KK + k) * ld;
      T* o1 = o0 + KK * ld;
      T* o2 = o1 + KK * ld;
      T* o3 = o2 + KK * ld;
      for (int64_t j = 0; j < np; ++j) {
        const int32_t a = I[4 * j], b = I[4 * j + 1], cc = I[4 * j + 2], d = I[4 * j + 3];
        const T wa = Wt[4 * j], wb = Wt[4 * j + 1], wc = Wt[4 * j + 2], wd = Wt[4 * j + 3];
        o0[j] = wa * p0[a] + wb * p0[b] + wc * p0[cc] + wd * p0[d];
        o1[j] = wa * p1[a] + wb * p1[b] + wc * p1[cc] + wd * p1[d];
        o2[j] = wa * p2[a] + wb * p2[b] + wc * p2[cc] + wd * p2[d];
        o3[j] = wa * p3[a] + wb * p3[b] + wc * p3[cc] + wd * p3[d];
      }
    }
  }
  for (; c < c1; ++c) {
    const T* plane = im + c * HW;
    for (int64_t k = 0; k < KK; ++k) {
      const int32_t* I = idx + k * 4 * stride;
      const T* Wt = wt + k * 4 * stride;
      T* o = out + (c * KK + k) * ld;
      for (int64_t j = 0; j < np; ++j)
        o[j] = Wt[4 * j] * plane[I[4 * j]] + Wt[4 * j + 1] * plane[I[4 * j + 1]] +
               Wt[4 * j + 2] * plane[I[4 * j + 2]] + Wt[4 * j + 3] * plane[I[4 * j + 3]];
    }
  }
}

// Deformable im2col for one image: col (C*KH*KW, OH*OW) with leading dimension ld (default OH*OW),
// row (c*KH*KW + k), in chunks of 256 positions (and channel groups when the chunks are too few for
// the threads).
// threads: the OpenMP threads to use (1 inside a caller's own parallel loop over images).
template <class T>
void deform_im2col(int threads, const DeformGeom& g, const T* im, const T* offset, const T* mask, T* col,
                   int64_t ld = -1) {
  const int64_t KK = g.KH * g.KW, N = g.OH * g.OW;
  if (ld < 0) ld = N;
  constexpr int64_t kChunk = tiling::kDeformChunk;
  const int64_t nchunks = (N + kChunk - 1) / kChunk;
  // Few chunks (small outputs): split the channels too, so every thread has work.
  const int64_t ngroups = nchunks >= 4 * threads ? 1 : std::min<int64_t>(g.C, 4 * threads);
  const int64_t cper = (g.C + ngroups - 1) / ngroups;
#pragma omp parallel num_threads(threads) if (threads > 1 && g.C * KK * N > tiling::kElementwiseParallelMin)
  {
    std::vector<int32_t> idx(static_cast<size_t>(KK * 4 * kChunk));
    std::vector<T> wt(static_cast<size_t>(KK * 4 * kChunk));
#pragma omp for schedule(static) collapse(2)
    for (int64_t ch = 0; ch < nchunks; ++ch)
      for (int64_t cg = 0; cg < ngroups; ++cg) {
        const int64_t p0 = ch * kChunk, np = std::min(kChunk, N - p0);
        const int64_t c0 = cg * cper, c1 = std::min(g.C, c0 + cper);
        if (c0 >= c1) continue;
        deform_tap_tables(g, offset, mask, p0, np, kChunk, idx.data(), wt.data());
        deform_gather(g, im, np, c0, c1, idx.data(), wt.data(), kChunk, col + p0, ld);
      }
  }
}

}  // namespace nn::kernels
