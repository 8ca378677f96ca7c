// Deformable-conv sampling helpers with torchvision.ops.deform_conv2d semantics (internal header).
#pragma once

#include <cmath>
#include <cstdint>

#include "nn/kernels.h"

namespace nn::kernels {

// Bilinear sample of plane (H,W) at (y,x); zero outside (torchvision's bilinear_interpolate).
template <class T>
inline T deform_bilinear(const T* plane, int64_t H, int64_t W, T y, T x) {
  if (y <= T(-1) || T(H) <= y || x <= T(-1) || T(W) <= x) return T(0);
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
  if (y <= T(-1) || T(H) <= y || x <= T(-1) || T(W) <= x) return;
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

// Deformable im2col for one image: col (C*KH*KW, OH*OW), row (c*KH*KW + k); value = mask * sample.
// offset (2*KH*KW, OH*OW), mask (KH*KW, OH*OW) or nullptr.
template <class T>
void deform_im2col(Context& ctx, const DeformGeom& g, const T* im, const T* offset, const T* mask, T* col) {
  const int64_t KK = g.KH * g.KW, N = g.OH * g.OW;
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (g.C * KK * N > 32768)
  for (int64_t r = 0; r < g.C * KK; ++r) {
    const int64_t c = r / KK, k = r % KK;
    const T* plane = im + c * g.H * g.W;
    const T* offy = offset + (2 * k) * N;
    const T* offx = offset + (2 * k + 1) * N;
    const T* m = mask ? mask + k * N : nullptr;
    T* out = col + r * N;
    for (int64_t oh = 0; oh < g.OH; ++oh) {
      const T by = T(g.base_y(k, oh));
      for (int64_t ow = 0; ow < g.OW; ++ow) {
        const int64_t pos = oh * g.OW + ow;
        const T v = deform_bilinear(plane, g.H, g.W, by + offy[pos], T(g.base_x(k, ow)) + offx[pos]);
        out[pos] = m ? v * m[pos] : v;
      }
    }
  }
}

}  // namespace nn::kernels
