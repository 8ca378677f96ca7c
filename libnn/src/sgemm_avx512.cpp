// Packed FP32 GEMM, BLIS-style: C is cut into KC x NC x MC blocks; B's block is packed into
// panels of NR = 48 columns (three zmm per k), A's into panels of MR = 8 rows (the model's channel
// counts are multiples of 8, so M has no edge); the micro-kernel keeps an 8 x 48 tile of C in 24
// zmm accumulators and does 24 FMAs per k against 3 loads and 8 broadcasts. Edge tiles run on zero-padded panels and are added to C through a buffer.
#include "sgemm_avx512.h"

#include "avx512_target.h"

#ifdef NN_HAVE_AVX512_TARGET
#include <algorithm>
#include <cstring>
#include <vector>

namespace nn::detail {

bool sgemm_avx512_available() { return cpu_has_avx512f(); }

namespace {

constexpr int64_t MR = 8, NR = kSgemmPanelN, NV = NR / 16;
constexpr int64_t KC = 256, MC = 128, NC = 2400;

// dst[i * ldd + j] = src[j * lds + i] for a 16 x 16 block (four rounds of in-register shuffles).
NN_AVX512 inline void transpose16(const float* src, int64_t lds, float* dst, int64_t ldd) {
  __m512 r[16], t[16];
  for (int i = 0; i < 16; ++i) r[i] = _mm512_loadu_ps(src + i * lds);
  for (int i = 0; i < 16; i += 2) {
    t[i] = _mm512_unpacklo_ps(r[i], r[i + 1]);
    t[i + 1] = _mm512_unpackhi_ps(r[i], r[i + 1]);
  }
  for (int i = 0; i < 16; i += 4) {
    r[i] = _mm512_shuffle_ps(t[i], t[i + 2], 0x44);
    r[i + 1] = _mm512_shuffle_ps(t[i], t[i + 2], 0xEE);
    r[i + 2] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0x44);
    r[i + 3] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0xEE);
  }
  for (int i = 0; i < 16; i += 8)
    for (int j = 0; j < 4; ++j) {
      t[i + j] = _mm512_shuffle_f32x4(r[i + j], r[i + j + 4], 0x88);
      t[i + j + 4] = _mm512_shuffle_f32x4(r[i + j], r[i + j + 4], 0xDD);
    }
  for (int j = 0; j < 8; ++j) {
    r[j] = _mm512_shuffle_f32x4(t[j], t[j + 8], 0x88);
    r[j + 8] = _mm512_shuffle_f32x4(t[j], t[j + 8], 0xDD);
  }
  for (int i = 0; i < 16; ++i) _mm512_storeu_ps(dst + i * ldd, r[i]);
}

// op(B) (kc, nc) -> panels of NR columns: panel j holds kc rows of NR floats (zero-padded).
// Element (k, j) of op(B) is B[k * ldb + j] (tb false) or B[j * ldb + k] (tb true).
NN_AVX512 void pack_b(bool tb, int64_t kc, int64_t nc, const float* B, int64_t ldb, float* out) {
  for (int64_t j0 = 0; j0 < nc; j0 += NR) {
    const int64_t nr = std::min(NR, nc - j0);
    float* dst = out + j0 * kc;
    if (!tb && nr == NR) {
      for (int64_t k = 0; k < kc; ++k) {
        const float* src = B + k * ldb + j0;
        for (int v = 0; v < NV; ++v) _mm512_storeu_ps(dst + k * NR + 16 * v, _mm512_loadu_ps(src + 16 * v));
      }
    } else if (!tb) {
      for (int64_t k = 0; k < kc; ++k) {
        const float* src = B + k * ldb + j0;
        float* d = dst + k * NR;
        for (int64_t j = 0; j < nr; ++j) d[j] = src[j];
        for (int64_t j = nr; j < NR; ++j) d[j] = 0.f;
      }
    } else {
      // rows of B are columns of op(B) (the weight gradients: gy x col^T): 16 x 16 blocks read
      // along k and transposed in registers; the rest element by element
      const int64_t k16 = kc / 16 * 16;
      for (int64_t jb = 0; jb + 16 <= nr; jb += 16)
        for (int64_t kb = 0; kb < k16; kb += 16) transpose16(B + (j0 + jb) * ldb + kb, ldb, dst + kb * NR + jb, NR);
      const int64_t j16 = nr / 16 * 16;
      for (int64_t j = 0; j < NR; ++j) {
        float* d = dst + j;
        if (j >= nr) {
          for (int64_t k = 0; k < kc; ++k) d[k * NR] = 0.f;
          continue;
        }
        const float* src = B + (j0 + j) * ldb;
        for (int64_t k = j < j16 ? k16 : 0; k < kc; ++k) d[k * NR] = src[k];
      }
    }
  }
}

// op(A) (mc, kc) -> panels of MR rows: panel i holds kc columns of MR floats (zero-padded).
// Element (i, k) of op(A) is A[i * lda + k] (ta false) or A[k * lda + i] (ta true).
void pack_a(bool ta, int64_t mc, int64_t kc, const float* A, int64_t lda, float* out) {
  for (int64_t i0 = 0; i0 < mc; i0 += MR) {
    const int64_t mr = std::min(MR, mc - i0);
    float* dst = out + i0 * kc;
    for (int64_t k = 0; k < kc; ++k) {
      float* d = dst + k * MR;
      if (ta)
        for (int64_t i = 0; i < mr; ++i) d[i] = A[k * lda + i0 + i];
      else
        for (int64_t i = 0; i < mr; ++i) d[i] = A[(i0 + i) * lda + k];
      for (int64_t i = mr; i < MR; ++i) d[i] = 0.f;
    }
  }
}

// C tile (MR, NR) at C (leading dimension ldc) += Ap (kc x MR) x Bp (kc x NR); with store, C =
// 0 + the product (C not read: the first K block of a beta-0 product).
NN_AVX512 inline void micro_kernel(int64_t kc, const float* Ap, const float* Bp, float* C, int64_t ldc,
                                   bool store = false) {
  __m512 c[MR][NV];
  for (int i = 0; i < MR; ++i)
    for (int v = 0; v < NV; ++v) c[i][v] = _mm512_setzero_ps();
  for (int64_t k = 0; k < kc; ++k) {
    __m512 b[NV];
    for (int v = 0; v < NV; ++v) b[v] = _mm512_loadu_ps(Bp + k * NR + 16 * v);
    const float* a = Ap + k * MR;
    for (int i = 0; i < MR; ++i) {
      const __m512 ai = _mm512_set1_ps(a[i]);
      for (int v = 0; v < NV; ++v) c[i][v] = _mm512_fmadd_ps(ai, b[v], c[i][v]);
    }
  }
  const __m512 zero = _mm512_setzero_ps();
  for (int i = 0; i < MR; ++i) {
    float* row = C + i * ldc;
    for (int v = 0; v < NV; ++v)
      _mm512_storeu_ps(row + 16 * v, _mm512_add_ps(store ? zero : _mm512_loadu_ps(row + 16 * v), c[i][v]));
  }
}

// Per-thread B packing buffer, kept between calls (no allocation in the hot loop); one per thread
// for every instantiation of sgemm_blocked.
std::vector<float>& packing_buffer_b() {
  thread_local std::vector<float> buf(static_cast<size_t>(((NC + NR - 1) / NR) * NR * KC));
  return buf;
}

// The blocked loop over C. a_block(k0, kc, i0, mc) returns the packed MR-row panels of rows
// [i0, i0+mc) and columns [k0, k0+kc) of op(A) (panel ir at offset ir * kc).
template <class ABlock>
NN_AVX512 inline void sgemm_blocked(int64_t M, int64_t N, int64_t K, ABlock&& a_block, bool tb, const float* B,
                                    int64_t ldb, float* C, int64_t ldc, bool overwrite) {
  std::vector<float>& bufB = packing_buffer_b();
  alignas(64) float edge[MR * NR];
  for (int64_t j0 = 0; j0 < N; j0 += NC) {
    const int64_t nc = std::min(NC, N - j0);
    for (int64_t k0 = 0; k0 < K; k0 += KC) {
      const int64_t kc = std::min(KC, K - k0);
      pack_b(tb, kc, nc, tb ? B + j0 * ldb + k0 : B + k0 * ldb + j0, ldb, bufB.data());
      for (int64_t i0 = 0; i0 < M; i0 += MC) {
        const int64_t mc = std::min(MC, M - i0);
        const float* Apanels = a_block(k0, kc, i0, mc);
        for (int64_t jr = 0; jr < nc; jr += NR) {
          const int64_t nr = std::min(NR, nc - jr);
          const float* Bp = bufB.data() + jr * kc;
          const bool store = overwrite && k0 == 0;  // the first K block writes C, the others add
          for (int64_t ir = 0; ir < mc; ir += MR) {
            const int64_t mr = std::min(MR, mc - ir);
            const float* Ap = Apanels + ir * kc;
            float* Ct = C + (i0 + ir) * ldc + j0 + jr;
            if (mr == MR && nr == NR) {
              micro_kernel(kc, Ap, Bp, Ct, ldc, store);
            } else {
              micro_kernel(kc, Ap, Bp, edge, NR, /*store=*/true);
              for (int64_t i = 0; i < mr; ++i)
                for (int64_t j = 0; j < nr; ++j) Ct[i * ldc + j] = (store ? 0.0f : Ct[i * ldc + j]) + edge[i * NR + j];
            }
          }
        }
      }
    }
  }
}

int64_t padded_m(int64_t M) { return (M + MR - 1) / MR * MR; }

}  // namespace

NN_AVX512 void sgemm_avx512(bool ta, bool tb, int64_t M, int64_t N, int64_t K, const float* A, int64_t lda,
                            const float* B, int64_t ldb, float* C, int64_t ldc, bool overwrite) {
  if (M <= 0 || N <= 0 || K <= 0) return;
  thread_local std::vector<float> bufA;
  bufA.resize(static_cast<size_t>(padded_m(MC) * KC));
  sgemm_blocked(
      M, N, K,
      [&](int64_t k0, int64_t kc, int64_t i0, int64_t mc) {
        pack_a(ta, mc, kc, ta ? A + k0 * lda + i0 : A + i0 * lda + k0, lda, bufA.data());
        return static_cast<const float*>(bufA.data());
      },
      tb, B, ldb, C, ldc, overwrite);
}

// Layout of a pre-packed op(A): K block k0 (KC columns) starts at padded_m(M) * k0 and holds the
// MR-row panels of all M rows, panel i at offset i * kc: the layout pack_a writes for one block,
// so the products (and the order of every sum) are those of sgemm_avx512.
int64_t sgemm_avx512_packed_a_floats(int64_t M, int64_t K) { return padded_m(M) * K; }

void sgemm_avx512_pack_a(bool ta, int64_t M, int64_t K, const float* A, int64_t lda, float* out) {
  for (int64_t k0 = 0; k0 < K; k0 += KC) {
    const int64_t kc = std::min(KC, K - k0);
    pack_a(ta, M, kc, ta ? A + k0 * lda : A + k0, lda, out + padded_m(M) * k0);
  }
}

NN_AVX512 void sgemm_avx512_prepacked(int64_t M, int64_t N, int64_t K, const float* Ap, bool tb, const float* B,
                                      int64_t ldb, float* C, int64_t ldc) {
  sgemm_avx512_prepacked_rows(M, 0, M, N, K, Ap, tb, B, ldb, C, ldc);
}

NN_AVX512 void sgemm_avx512_prepacked_rows(int64_t M, int64_t m0, int64_t mr, int64_t N, int64_t K, const float* Ap,
                                           bool tb, const float* B, int64_t ldb, float* C, int64_t ldc,
                                           bool overwrite) {
  if (mr <= 0 || N <= 0 || K <= 0) return;
  const int64_t Mp = padded_m(M);
  // block k0 holds all Mp rows' panels (panel i at i * kc): rows m0.. start at panel m0 / MR
  sgemm_blocked(
      mr, N, K, [&](int64_t k0, int64_t kc, int64_t i0, int64_t) { return Ap + Mp * k0 + (m0 + i0) * kc; }, tb, B,
      ldb, C, ldc, overwrite);
}

}  // namespace nn::detail

#else

namespace nn::detail {
bool sgemm_avx512_available() { return false; }
void sgemm_avx512(bool, bool, int64_t, int64_t, int64_t, const float*, int64_t, const float*, int64_t, float*, int64_t,
                  bool) {}
int64_t sgemm_avx512_packed_a_floats(int64_t, int64_t) { return 0; }
void sgemm_avx512_pack_a(bool, int64_t, int64_t, const float*, int64_t, float*) {}
void sgemm_avx512_prepacked(int64_t, int64_t, int64_t, const float*, bool, const float*, int64_t, float*, int64_t) {}
void sgemm_avx512_prepacked_rows(int64_t, int64_t, int64_t, int64_t, int64_t, const float*, bool, const float*, int64_t,
                                 float*, int64_t, bool) {}
}  // namespace nn::detail

#endif
