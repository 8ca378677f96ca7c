// The int8 GEMM's x86 micro-kernels (layouts: qgemm_kernels.h), chosen at run time by gemm_int8.cpp.
//   VNNI: 24 zmm accumulators (8 rows x 3 x 16 columns); per group of 4 k values 3 loads of B,
//         8 broadcasts of 4 A bytes, 24 vpdpbusd (u8 B x s8 A, four products per int32 lane).
//   AVX2: no vpmaddubsw (its int16 pair sums saturate: 255*127*2 > 32767). 8 columns x 4 bytes of
//         B are widened to int16 (vpmovzxbw) and multiplied by the 4 A bytes widened (vpmovsxbw)
//         with vpmaddwd: int32 sums of pairs (exact), two per column, accumulated over k; the
//         pairs are added once at the end (hadd), so every sum is the exact integer of the others.
#include "qgemm_kernels.h"

#include "avx512_target.h"

#ifdef NN_HAVE_AVX512_TARGET
#include <cstring>

namespace nn::detail {

bool qgemm_vnni_available() { return cpu_has_avx512_vnni(); }
bool qgemm_avx2_available() { return cpu_has_avx2(); }

namespace {
constexpr int64_t MR = kQgemmMR, NR = kQgemmNR, NV = NR / 16;

inline int32_t load4(const int8_t* p) {
  int32_t v;
  std::memcpy(&v, p, 4);
  return v;
}
}  // namespace

// acc += four u8 x s8 products per int32 lane. Inline asm rather than _mm512_dpbusd_epi32: GCC 12
// copies the accumulator of that builtin into a scratch register and back, which with 24
// accumulators spills them to the stack on every k group (the kernel ran at about half its speed).
NN_AVX512_VNNI static inline __m512i dpbusd(__m512i acc, __m512i u8, __m512i s8) {
  asm("vpdpbusd %2, %1, %0" : "+v"(acc) : "v"(u8), "v"(s8));
  return acc;
}

NN_AVX512_VNNI void qgemm_tile_vnni(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int32_t* C, int64_t ldc,
                                    bool store) {
  __m512i c[MR][NV];
  for (int i = 0; i < MR; ++i)
    for (int v = 0; v < NV; ++v) c[i][v] = _mm512_setzero_si512();
  for (int64_t g = 0; g < gc; ++g) {
    __m512i b[NV];
    for (int v = 0; v < NV; ++v) b[v] = _mm512_loadu_si512(Bp + g * NR * 4 + 64 * v);
    const int8_t* a = Ap + g * MR * 4;
    for (int i = 0; i < MR; ++i) {
      const __m512i ai = _mm512_set1_epi32(load4(a + 4 * i));
      for (int v = 0; v < NV; ++v) c[i][v] = dpbusd(c[i][v], b[v], ai);
    }
  }
  for (int i = 0; i < MR; ++i)
    for (int v = 0; v < NV; ++v) {
      int32_t* p = C + i * ldc + 16 * v;
      _mm512_storeu_si512(p, store ? c[i][v] : _mm512_add_epi32(_mm512_loadu_si512(p), c[i][v]));
    }
}

// Rows [r0, r0 + 4) x columns [8 cg, 8 cg + 8) of the tile.
NN_AVX2 static inline void avx2_block(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int r0, int cg, int32_t* C,
                                      int64_t ldc, bool store) {
  __m256i lo[4], hi[4];  // per row: int32 pair sums of columns 0-3 (lo) and 4-7 (hi), two per column
  for (int i = 0; i < 4; ++i) lo[i] = hi[i] = _mm256_setzero_si256();
  for (int64_t g = 0; g < gc; ++g) {
    const uint8_t* b = Bp + g * NR * 4 + cg * 32;
    const __m256i b_lo = _mm256_cvtepu8_epi16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(b)));
    const __m256i b_hi = _mm256_cvtepu8_epi16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(b + 16)));
    const int8_t* a = Ap + g * MR * 4 + r0 * 4;
    for (int i = 0; i < 4; ++i) {
      const __m256i ai = _mm256_cvtepi8_epi16(_mm_set1_epi32(load4(a + 4 * i)));
      lo[i] = _mm256_add_epi32(lo[i], _mm256_madd_epi16(b_lo, ai));
      hi[i] = _mm256_add_epi32(hi[i], _mm256_madd_epi16(b_hi, ai));
    }
  }
  for (int i = 0; i < 4; ++i) {
    // hadd per 128-bit lane: [c0 c1 c4 c5 | c2 c3 c6 c7]; the permute restores column order
    const __m256i s = _mm256_permute4x64_epi64(_mm256_hadd_epi32(lo[i], hi[i]), 0xD8);
    int32_t* p = C + (r0 + i) * ldc + cg * 8;
    const __m256i prev = store ? _mm256_setzero_si256() : _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), _mm256_add_epi32(prev, s));
  }
}

NN_AVX2 void qgemm_tile_avx2(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int32_t* C, int64_t ldc, bool store) {
  for (int r0 = 0; r0 < MR; r0 += 4)
    for (int cg = 0; cg < NR / 8; ++cg) avx2_block(gc, Ap, Bp, r0, cg, C, ldc, store);
}

}  // namespace nn::detail

#else

namespace nn::detail {
bool qgemm_vnni_available() { return false; }
bool qgemm_avx2_available() { return false; }
void qgemm_tile_vnni(int64_t, const int8_t*, const uint8_t*, int32_t*, int64_t, bool) {}
void qgemm_tile_avx2(int64_t, const int8_t*, const uint8_t*, int32_t*, int64_t, bool) {}
}  // namespace nn::detail

#endif
