// AVX-512 (and the int8 GEMM's AVX2) kernels built into every x86-64 binary with per-function target
// attributes and chosen at run time (internal header of sgemm_avx512.cpp, silu_avx512.cpp and
// qgemm_x86.cpp). Only functions marked NN_AVX512 (NN_AVX512_VNNI, NN_AVX2) use those ISAs: the rest of a file, including the library templates it instantiates, is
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
// The int8 GEMM's kernels (qgemm_x86.cpp): AVX512-VNNI (vpdpbusd) and AVX2.
#define NN_AVX512_VNNI __attribute__((target("avx512f,avx512bw,avx512vnni")))
#define NN_AVX2 __attribute__((target("avx2")))

namespace nn::detail {
inline bool cpu_has_avx512f() {
  static const bool ok = __builtin_cpu_supports("avx512f");
  return ok;
}
inline bool cpu_has_avx512_vnni() {
  static const bool ok = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                         __builtin_cpu_supports("avx512vnni");
  return ok;
}
inline bool cpu_has_avx2() {
  static const bool ok = __builtin_cpu_supports("avx2");
  return ok;
}
}  // namespace nn::detail
#endif
