// AVX-512 kernels built into every x86-64 binary with per-function target attributes and chosen at
// run time (internal header of sgemm_avx512.cpp and silu_avx512.cpp). Only functions marked
// NN_AVX512 use AVX-512: the rest of a file, including the library templates it instantiates, is
// built for the baseline ISA, so nothing AVX-512 can be reached on a CPU without it.
#pragma once

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define NN_HAVE_AVX512_TARGET 1
#if defined(__GNUC__) && !defined(__clang__)
// GCC 12 warns inside its own avx512fintrin.h (the _mm512_undefined_ps idiom, GCC bug 105593).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#endif
#include <immintrin.h>

#define NN_AVX512 __attribute__((target("avx512f")))

namespace nn::detail {
inline bool cpu_has_avx512f() {
  static const bool ok = __builtin_cpu_supports("avx512f");
  return ok;
}
}  // namespace nn::detail
#endif
