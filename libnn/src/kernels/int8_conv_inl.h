// Shared by conv2d_int8 and deform_conv2d's int8 GEMM (internal header): the quantization of one
// value and the epilogue of an int32 tile.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "math_inl.h"
#include "nn/kernels.h"

namespace nn::kernels {

// q = clamp(round_half_up(x / scale) + zero, 0, 255), with inv_scale = 1 / scale.
inline uint8_t quantize_one(float x, float inv_scale, float zero) {
  const float v = x * inv_scale + zero;
  const float c = std::min(255.f, std::max(0.f, v));  // std::max(0, NaN) is 0
  return static_cast<uint8_t>(static_cast<int32_t>(c + 0.5f));
}

// Rows [m0, m1) of a tile: acc (rows, nt) int32 holding rows m0.. -> y (leading dimension ldy, row 0):
//   y = float(acc - zero * row_sum[o]) * (x_scale * w_scale[o]) + bias[o], SiLU, + res
// (a multiply and an add, fused or not as the build contracts them: no libm fma call in the
// portable build).
inline void int8_epilogue(const Int8ConvWeights& w, Int8Quant xq, const float* bias, ConvEpilogue ep, int64_t m0,
                          int64_t m1, int64_t nt, const int32_t* acc, const float* res, float* y, int64_t ldy) {
  const std::vector<int32_t>& rs = w.packed().row_sums();
  for (int64_t o = m0; o < m1; ++o) {
    const float s = xq.scale * w.scales()[static_cast<size_t>(o)], b = bias ? bias[o] : 0.f;
    const int32_t corr = xq.zero * rs[static_cast<size_t>(o)];
    const int32_t* a = acc + (o - m0) * nt;
    float* row = y + o * ldy;
    for (int64_t j = 0; j < nt; ++j) row[j] = static_cast<float>(a[j] - corr) * s + b;
    if (ep == ConvEpilogue::SiLU) silu_inplace(row, nt);
    if (res)
      for (int64_t j = 0; j < nt; ++j) row[j] += res[o * ldy + j];
  }
}

// x (n) -> out (n) u8 on the calling thread (quantize_u8's loop, for rows already in cache).
inline void quantize_row(const float* x, int64_t n, Int8Quant q, uint8_t* out) {
  const float inv = 1.f / q.scale, zero = static_cast<float>(q.zero);
  for (int64_t i = 0; i < n; ++i) out[i] = quantize_one(x[i], inv, zero);
}

// Rows [m0, m1) of a tile of quantized columns q (K, nt) (deform_conv2d's): the int8 GEMM into acc
// ((m1 - m0) x nt), the epilogue into y.
inline void int8_tile_rows_u8(const Int8ConvWeights& w, Int8Quant xq, const uint8_t* q, int64_t nt, int32_t* acc,
                              int64_t m0, int64_t m1, const float* bias, ConvEpilogue ep, const float* res, float* y,
                              int64_t ldy) {
  gemm_s8u8_packed_rows(w.packed(), m0, m1 - m0, nt, q, nt, acc, nt);
  int8_epilogue(w, xq, bias, ep, m0, m1, nt, acc, res, y, ldy);
}

}  // namespace nn::kernels
