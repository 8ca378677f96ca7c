#include "fma_peak.h"


#include <algorithm>
#include <chrono>

#if defined(__AVX512F__) || defined(__AVX2__)
#include <immintrin.h>
#endif

namespace aerolite::bench {
namespace {

// 12 independent accumulators: FMA latency 4 cycles x 2 ports (x 1.5 margin) keeps both pipes busy.
// Returns a value that depends on every accumulator so the compiler cannot drop the loop.
float fma_chains(long iters) {
#if defined(__AVX512F__)
  __m512 a[12];
  for (int i = 0; i < 12; ++i) a[i] = _mm512_set1_ps(1.0f + 1e-3f * i);
  const __m512 m = _mm512_set1_ps(0.999999f), c = _mm512_set1_ps(1e-7f);
  for (long it = 0; it < iters; ++it)
    for (int i = 0; i < 12; ++i) a[i] = _mm512_fmadd_ps(a[i], m, c);
  __m512 s = a[0];
  for (int i = 1; i < 12; ++i) s = _mm512_add_ps(s, a[i]);
  alignas(64) float v[16];
  _mm512_store_ps(v, s);
  float r = 0;
  for (float x : v) r += x;
  return r;
#elif defined(__AVX2__) && defined(__FMA__)
  __m256 a[12];
  for (int i = 0; i < 12; ++i) a[i] = _mm256_set1_ps(1.0f + 1e-3f * i);
  const __m256 m = _mm256_set1_ps(0.999999f), c = _mm256_set1_ps(1e-7f);
  for (long it = 0; it < iters; ++it)
    for (int i = 0; i < 12; ++i) a[i] = _mm256_fmadd_ps(a[i], m, c);
  __m256 s = a[0];
  for (int i = 1; i < 12; ++i) s = _mm256_add_ps(s, a[i]);
  alignas(32) float v[8];
  _mm256_store_ps(v, s);
  float r = 0;
  for (float x : v) r += x;
  return r;
#else
  float a[12];
  for (int i = 0; i < 12; ++i) a[i] = 1.0f + 1e-3f * i;
  for (long it = 0; it < iters; ++it)
    for (int i = 0; i < 12; ++i) a[i] = a[i] * 0.999999f + 1e-7f;
  float r = 0;
  for (float x : a) r += x;
  return r;
#endif
}

constexpr int kLanes =
#if defined(__AVX512F__)
    16;
#elif defined(__AVX2__) && defined(__FMA__)
    8;
#else
    1;
#endif

}  // namespace

FmaPeak measure_fma_peak(int threads, double seconds) {
  FmaPeak p;
  p.lanes = kLanes;
  p.isa = kLanes == 16 ? "avx512f" : kLanes == 8 ? "avx2+fma" : "scalar";
  // Calibrate the iteration count on one thread, then run every thread for the same count.
  long iters = 1 << 16;
  volatile float sink = 0;
  for (;;) {
    const auto t0 = std::chrono::steady_clock::now();
    sink = sink + fma_chains(iters);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (s > seconds / 4 || iters > (1L << 40)) {
      iters = static_cast<long>(iters * seconds / std::max(s, 1e-6));
      break;
    }
    iters *= 4;
  }
  for (int round = 0; round < 3; ++round) {
    const auto t0 = std::chrono::steady_clock::now();
    float acc = 0;
#pragma omp parallel for num_threads(threads) reduction(+ : acc) schedule(static, 1)
    for (int t = 0; t < threads; ++t) acc += fma_chains(iters);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    sink = sink + acc;
    const double flops = 2.0 * kLanes * 12.0 * static_cast<double>(iters) * threads;
    p.gflops = std::max(p.gflops, flops / s * 1e-9);
  }
  return p;
}

}  // namespace aerolite::bench
