// Small scalar helpers shared by kernels (internal header).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "../silu_avx512.h"
#include "nn/context.h"
#include "tiling.h"

namespace nn::kernels {

template <class T>
inline T sigmoid_t(T x) {
  // Split by sign so exp never overflows.
  if (x >= 0) return T(1) / (T(1) + std::exp(-x));
  const T e = std::exp(x);
  return e / (T(1) + e);
}

// exp for float without a libm call or a branch, so that loops over it vectorise (std::exp is a
// scalar call: it was 17% of an inference pass through SiLU and sigmoid). Cephes expf: x = n ln2 + r,
// |r| <= ln2/2, degree-6 polynomial for e^r, 2^n from the exponent bits. Max relative error
// about 2 ulp over the clamped range [-87.3, 88.376] (2^n stays a normal float: n in [-126, 127]);
// outside it the result saturates at the range ends (e^-87.3 = 1.2e-38, e^88.376 = 2.4e38: the
// last 0.35 below float's overflow at 88.72 are given up), so sigmoid_f32 stays finite.
// A NaN stays NaN (a non-finite loss must stay visible to the trainer's check), without ever reaching the
// float-to-int conversion and the shift below with it (undefined behaviour, found by UBSan).
inline float exp_f32(float x_in) {
  const bool nan = x_in != x_in;
  const float x = nan ? 0.0f : (x_in < -87.3f ? -87.3f : (x_in > 88.376f ? 88.376f : x_in));
  const float n = std::nearbyint(x * 1.44269504088896341f);
  float r = x - n * 0.693359375f;
  r = r - n * -2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return nan ? x_in : p * scale;
}

// 1 / (1 + e^-x) on exp_f32: relative error below 1e-6 down to x = -87.3 (below, the true value is
// under 1.2e-38, a float denormal, and the result is within 1.2e-38 of it); exactly 0 for x < -88.7.
inline float sigmoid_f32(float x) { return x < -88.7f ? 0.0f : 1.0f / (1.0f + exp_f32(-x)); }

// The vectorisable float path, the exact split form otherwise (float64 gradient checks).
template <class T>
inline T sigmoid_fast(T x) {
  if constexpr (std::is_same_v<T, float>) return sigmoid_f32(x);
  else return sigmoid_t(x);
}

// g * silu'(v) = g * s * (1 + v * (1 - s)), s = sigmoid(v): the SiLU backward, written once for the
// SiLU op and the fused BN + SiLU, rounded the same way in both (an explicit fma where the target
// has FMA; without it no contraction can happen and a libm fma call would be slow).
template <class T>
inline T silu_grad(T g, T v) {
  const T s = sigmoid_fast(v);
#ifdef __FMA__
  return g * (s * std::fma(v, T(1) - s, T(1)));
#else
  const T p = v * (T(1) - s);
  return g * (s * (p + T(1)));
#endif
}

// sum over i in [0, n) of f(i) in float64 with 8 independent partial sums (lane j takes the i with
// i % 8 == j; the tail goes to lane 0), combined in a fixed order: deterministic, and the loop
// vectorises instead of waiting on one add chain (BatchNorm's statistics were latency-bound).
template <class F>
inline double lane_sum(int64_t n, F f) {
  double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
  for (; i + 8 <= n; i += 8)
    for (int j = 0; j < 8; ++j) acc[j] += f(i + j);
  for (; i < n; ++i) acc[0] += f(i);
  return ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
}

// y[i] = silu(y[i]) in place (the conv epilogue); float on AVX-512 CPUs: silu_avx512.cpp (a
// reciprocal estimate instead of the division; relative error 2.3e-7, this loop's 1.7e-7).
template <class T>
inline void silu_inplace(T* y, int64_t n) {
  if constexpr (std::is_same_v<T, float>) {
    if (detail::silu_avx512_available()) {
      detail::silu_avx512(y, n);
      return;
    }
  }
  for (int64_t i = 0; i < n; ++i) y[i] = y[i] * sigmoid_fast(y[i]);
}

// The same over a whole output, in 4096-element chunks split over the context's threads.
template <class T>
inline void silu_inplace(Context& ctx, T* y, int64_t n) {
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
  for (int64_t c0 = 0; c0 < n; c0 += 4096) silu_inplace(y + c0, n - c0 < 4096 ? n - c0 : 4096);
}

// log(1 + u) for u in [0, 1] without a libm call or a branch the vectoriser cannot take: Cephes
// logf on y = 1 + u (y/2 above sqrt 2), then the classic log1p correction u / (y - 1), which
// gives back what the rounding of 1 + u lost. (The BCE losses' log1p was 3-4 % of a training step
// as a scalar libm call.) The BCE built on it is within 2e-7 of float64 over the logit range (tested).
inline float log1p_f32(float u) {
  const float y = 1.0f + u;
  const bool hi = y > 1.41421356f;
  const float m = hi ? 0.5f * y : y, e = hi ? 1.0f : 0.0f;  // y = m * 2^e, m in [0.707, 1.415)
  const float z = m - 1.0f, z2 = z * z;
  float p = 7.0376836292e-2f;
  p = p * z - 1.1514610310e-1f;
  p = p * z + 1.1676998740e-1f;
  p = p * z - 1.2420140846e-1f;
  p = p * z + 1.4249322787e-1f;
  p = p * z - 1.6668057665e-1f;
  p = p * z + 2.0000714765e-1f;
  p = p * z - 2.4999993993e-1f;
  p = p * z + 3.3333331174e-1f;
  float r = z * z2 * p + e * -2.12194440e-4f - 0.5f * z2;
  r = (z + r) + e * 0.693359375f;  // log(y)
  const float d = y - 1.0f;
  return d == 0.0f ? u : r * (u / d);
}

// log(1 + exp(-|x|)) + max(-x, 0) = -log(sigmoid(x)), stable for any x; float without libm calls.
template <class T>
inline T neg_log_sigmoid(T x) {
  if constexpr (std::is_same_v<T, float>) return log1p_f32(exp_f32(-std::abs(x))) + (x < 0 ? -x : 0.0f);
  else return std::log1p(std::exp(-std::abs(x))) + (x < 0 ? -x : T(0));
}

}  // namespace nn::kernels
