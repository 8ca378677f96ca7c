// bf16 GEMM kernel (sbgemm_avx512.h) on the blocked loop of gemm_blocked_inl.h. A packed panel
// holds 32-bit words, each a pair of bfloat16 values of two consecutive K (the lower half the even
// k): B's panel of NR = 48 columns is three zmm per pair of k, A's panel MR = 8 words per pair; the
// micro-kernel keeps the 8 x 48 float32 tile in 24 zmm and does 24 `vdpbf16ps` per pair of k, each
// adding the two products of a pair to the float32 sum. An odd K is padded with a zero k.
#include "sbgemm_avx512.h"

#include <cstring>

#include "avx512_target.h"
#include "gemm_blocked_inl.h"

namespace nn {

uint16_t bf16_round(float x) {
  uint32_t u;
  std::memcpy(&u, &x, sizeof u);
  if ((u & 0x7fffffffu) > 0x7f800000u) return static_cast<uint16_t>((u >> 16) | 0x0040u);  // quiet NaN
  return static_cast<uint16_t>((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
}

}  // namespace nn

#ifdef NN_HAVE_AVX512_TARGET
#include <algorithm>

#define NN_AVX512_BF16 __attribute__((target("avx512f,avx512bf16")))

namespace nn::detail {

bool sbgemm_avx512_available() {
  static const bool ok = cpu_has_avx512f() && __builtin_cpu_supports("avx512bf16");
  return ok;
}

namespace {

using blocked::MR;
using blocked::NR;
using blocked::NV;

// The word of the pair (lo: the even k, hi: the odd k).
inline uint32_t pair_word(float lo, float hi) {
  return static_cast<uint32_t>(bf16_round(lo)) | static_cast<uint32_t>(bf16_round(hi)) << 16;
}

// 16 words of pairs from 16 floats of the even k and 16 of the odd k (same rounding as bf16_round).
NN_AVX512_BF16 inline __m512i pair_words16(__m512 lo, __m512 hi) {
  const __m512i l = _mm512_cvtepu16_epi32(reinterpret_cast<__m256i>(_mm512_cvtneps_pbh(lo)));
  const __m512i h = _mm512_cvtepu16_epi32(reinterpret_cast<__m256i>(_mm512_cvtneps_pbh(hi)));
  return _mm512_or_si512(l, _mm512_slli_epi32(h, 16));
}

struct BF16Kernel {
  using Packed = uint32_t;
  static constexpr int64_t KC = 512;  // the float32 kernel's 256 in bytes of packed panels
  static int64_t rows(int64_t kc) { return (kc + 1) / 2; }

  // op(B) (kc, nc) -> panels of NR columns: panel j holds rows(kc) rows of NR words (zero-padded).
  // Element (k, j) of op(B) is B[k * ldb + j] (tb false) or B[j * ldb + k] (tb true).
  NN_AVX512_BF16 static void pack_b(bool tb, int64_t kc, int64_t nc, const float* B, int64_t ldb, uint32_t* out) {
    const int64_t kp = rows(kc);
    auto at = [&](int64_t k, int64_t j) { return k >= kc ? 0.f : tb ? B[j * ldb + k] : B[k * ldb + j]; };
    for (int64_t j0 = 0; j0 < nc; j0 += NR) {
      const int64_t nr = std::min(NR, nc - j0);
      uint32_t* dst = out + j0 * kp;
      int64_t p_done = 0, j_done = 0;  // pairs / columns packed by the vector paths
      if (!tb && nr == NR) {
        p_done = kc / 2;
        for (int64_t p = 0; p < p_done; ++p) {
          const float* r0 = B + 2 * p * ldb + j0;
          for (int v = 0; v < NV; ++v)
            _mm512_storeu_si512(dst + p * NR + 16 * v,
                                pair_words16(_mm512_loadu_ps(r0 + 16 * v), _mm512_loadu_ps(r0 + ldb + 16 * v)));
        }
        j_done = NR;
      } else if (tb) {
        // rows of B are columns of op(B) (the weight gradients): 32 consecutive k of a column are 16
        // pairs; 16 columns of them are transposed in registers into 16 rows of the panel
        p_done = kc / 32 * 16;
        j_done = nr / 16 * 16;
        alignas(64) uint32_t blk[16 * 16];
        for (int64_t jb = 0; jb < j_done; jb += 16)
          for (int64_t p0 = 0; p0 < p_done; p0 += 16) {
            for (int j = 0; j < 16; ++j) {
              const float* src = B + (j0 + jb + j) * ldb + 2 * p0;
              const __m512 even = _mm512_loadu_ps(src), odd = _mm512_loadu_ps(src + 16);
              // k 2p0..2p0+31 as pairs: cvtne2ps puts its second operand in the lower 16 halves
              _mm512_store_si512(blk + 16 * j, reinterpret_cast<__m512i>(_mm512_cvtne2ps_pbh(odd, even)));
            }
            blocked::transpose16(reinterpret_cast<const float*>(blk), 16, reinterpret_cast<float*>(dst + p0 * NR + jb),
                                 NR);
          }
      }
      // the rest element by element: pairs past p_done of every column, all pairs of the columns
      // past j_done up to nr; the padding columns [nr, NR) zeroed a row at a time first (one word
      // per row at a stride of NR was slow where a panel is mostly padding, as in sgemm's pack_b)
      if (nr < NR)
        for (int64_t p = 0; p < kp; ++p)
          for (int64_t v = j_done / 16; v < NV; ++v) _mm512_storeu_si512(dst + p * NR + 16 * v, _mm512_setzero_si512());
      for (int64_t j = 0; j < nr; ++j)
        for (int64_t p = j < j_done ? p_done : 0; p < kp; ++p)
          dst[p * NR + j] = pair_word(at(2 * p, j0 + j), at(2 * p + 1, j0 + j));
    }
  }

  // op(A) (mc, kc) -> panels of MR rows: panel i holds rows(kc) pairs of MR words (zero-padded).
  // Element (i, k) of op(A) is A[i * lda + k] (ta false) or A[k * lda + i] (ta true). Full panels
  // are converted 16 values at a time (the weight gradient's A is the whole gy of a layer).
  NN_AVX512_BF16 static void pack_a(bool ta, int64_t mc, int64_t kc, const float* A, int64_t lda, uint32_t* out) {
    const int64_t kp = rows(kc);
    auto at = [&](int64_t i, int64_t k) { return k >= kc ? 0.f : ta ? A[k * lda + i] : A[i * lda + k]; };
    for (int64_t i0 = 0; i0 < mc; i0 += MR) {
      const int64_t mr = std::min(MR, mc - i0);
      uint32_t* dst = out + i0 * kp;
      int64_t p_done = 0;
      if (mr == MR && ta) {
        // rows k and k + 1 hold the panel's MR values each: one pair per row of the panel
        p_done = kc / 2;
        const __mmask16 lo8 = 0x00ff;
        for (int64_t p = 0; p < p_done; ++p) {
          const float* r = A + 2 * p * lda + i0;
          const __m512i w = pair_words16(_mm512_maskz_loadu_ps(lo8, r), _mm512_maskz_loadu_ps(lo8, r + lda));
          _mm256_storeu_si256(reinterpret_cast<__m256i*>(dst + p * MR), _mm512_castsi512_si256(w));
        }
      } else if (mr == MR) {
        // 32 consecutive k of a row are 16 pairs: 8 rows of them, then scattered to the pairs' rows
        p_done = kc / 32 * 16;
        alignas(64) uint32_t blk[MR * 16];
        for (int64_t p0 = 0; p0 < p_done; p0 += 16) {
          for (int i = 0; i < MR; ++i) {
            const float* src = A + (i0 + i) * lda + 2 * p0;
            _mm512_store_si512(blk + 16 * i, reinterpret_cast<__m512i>(_mm512_cvtne2ps_pbh(_mm512_loadu_ps(src + 16),
                                                                                              _mm512_loadu_ps(src))));
          }
          for (int q = 0; q < 16; ++q)
            for (int i = 0; i < MR; ++i) dst[(p0 + q) * MR + i] = blk[16 * i + q];
        }
      }
      for (int64_t p = p_done; p < kp; ++p)
        for (int64_t i = 0; i < MR; ++i)
          dst[p * MR + i] = i < mr ? pair_word(at(i0 + i, 2 * p), at(i0 + i, 2 * p + 1)) : 0u;
    }
  }

  // C tile (MR, NR) (+)= Ap (rows(kc) x MR pairs) x Bp (rows(kc) x NR pairs), as the float32 kernel.
  NN_AVX512_BF16 static void micro(int64_t kc, const uint32_t* Ap, const uint32_t* Bp, float* C, int64_t ldc,
                                   bool store) {
    __m512 c[MR][NV];
    blocked::clear_tile(c);
    const int64_t kp = rows(kc);
    for (int64_t p = 0; p < kp; ++p) {
      __m512bh b[NV];
      for (int v = 0; v < NV; ++v) b[v] = reinterpret_cast<__m512bh>(_mm512_loadu_si512(Bp + p * NR + 16 * v));
      const uint32_t* a = Ap + p * MR;
      for (int i = 0; i < MR; ++i) {
        const __m512bh ai = reinterpret_cast<__m512bh>(_mm512_set1_epi32(static_cast<int>(a[i])));
        for (int v = 0; v < NV; ++v) c[i][v] = _mm512_dpbf16_ps(c[i][v], ai, b[v]);
      }
    }
    blocked::add_tile(c, C, ldc, store);
  }
};

}  // namespace

NN_AVX512 void sbgemm_avx512(bool ta, bool tb, int64_t M, int64_t N, int64_t K, const float* A, int64_t lda,
                             const float* B, int64_t ldb, float* C, int64_t ldc, bool overwrite) {
  if (M <= 0 || N <= 0 || K <= 0) return;
  blocked::gemm_packing_a<BF16Kernel>(ta, tb, M, N, K, A, lda, B, ldb, C, ldc, overwrite);
}

int64_t sbgemm_avx512_packed_a_words(int64_t M, int64_t K) { return blocked::packed_a_size<BF16Kernel>(M, K); }

void sbgemm_avx512_pack_a(bool ta, int64_t M, int64_t K, const float* A, int64_t lda, uint32_t* out) {
  blocked::pack_a_whole<BF16Kernel>(ta, M, K, A, lda, out);
}

NN_AVX512 void sbgemm_avx512_prepacked_rows(int64_t M, int64_t m0, int64_t mr, int64_t N, int64_t K,
                                            const uint32_t* Ap, bool tb, const float* B, int64_t ldb, float* C,
                                            int64_t ldc, bool overwrite) {
  if (mr <= 0 || N <= 0 || K <= 0) return;
  blocked::gemm_prepacked_rows<BF16Kernel>(M, m0, mr, N, K, Ap, tb, B, ldb, C, ldc, overwrite);
}

}  // namespace nn::detail

#else

namespace nn::detail {
bool sbgemm_avx512_available() { return false; }
void sbgemm_avx512(bool, bool, int64_t, int64_t, int64_t, const float*, int64_t, const float*, int64_t, float*,
                   int64_t, bool) {}
int64_t sbgemm_avx512_packed_a_words(int64_t, int64_t) { return 0; }
void sbgemm_avx512_pack_a(bool, int64_t, int64_t, const float*, int64_t, uint32_t*) {}
void sbgemm_avx512_prepacked_rows(int64_t, int64_t, int64_t, int64_t, int64_t, const uint32_t*, bool, const float*,
                                  int64_t, float*, int64_t, bool) {}
}  // namespace nn::detail

#endif
