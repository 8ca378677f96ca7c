// Packed FP32 GEMM on the blocked loop of gemm_blocked_inl.h: B's block packed into panels of
// NR = 48 floats per k (three zmm), A's into panels of MR = 8 rows; the micro-kernel keeps an 8 x 48
// tile of C in 24 zmm accumulators and does 24 FMAs per k against 3 loads and 8 broadcasts.
#include "sgemm_avx512.h"

#include "avx512_target.h"
#include "gemm_blocked_inl.h"

#ifdef NN_HAVE_AVX512_TARGET
#include <algorithm>
#include <cstring>
#include <vector>

namespace nn::detail {

bool sgemm_avx512_available() { return cpu_has_avx512f(); }

namespace {

using blocked::MR;
using blocked::NR;
using blocked::NV;

struct F32Kernel {
  using Packed = float;
  static constexpr int64_t KC = 256;
  static int64_t rows(int64_t kc) { return kc; }

  // op(B) (kc, nc) -> panels of NR columns: panel j holds kc rows of NR floats (zero-padded).
  // Element (k, j) of op(B) is B[k * ldb + j] (tb false) or B[j * ldb + k] (tb true).
  NN_AVX512 static void pack_b(bool tb, int64_t kc, int64_t nc, const float* B, int64_t ldb, float* out) {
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
        // along k and transposed in registers; the rest element by element, after the panel's
        // columns from j16 on are zeroed a row at a time (one float per row at a stride of NR
        // took 5 % of the weight-gradient GEMMs where a panel is mostly padding)
        const int64_t k16 = kc / 16 * 16;
        for (int64_t jb = 0; jb + 16 <= nr; jb += 16)
          for (int64_t kb = 0; kb < k16; kb += 16)
            blocked::transpose16(B + (j0 + jb) * ldb + kb, ldb, dst + kb * NR + jb, NR);
        const int64_t j16 = nr / 16 * 16;
        if (nr < NR)
          for (int64_t k = 0; k < kc; ++k)
            for (int64_t v = j16 / 16; v < NV; ++v) _mm512_storeu_ps(dst + k * NR + 16 * v, _mm512_setzero_ps());
        for (int64_t j = 0; j < nr; ++j) {
          float* d = dst + j;
          const float* src = B + (j0 + j) * ldb;
          for (int64_t k = j < j16 ? k16 : 0; k < kc; ++k) d[k * NR] = src[k];
        }
      }
    }
  }

  // op(A) (mc, kc) -> panels of MR rows: panel i holds kc columns of MR floats (zero-padded).
  // Element (i, k) of op(A) is A[i * lda + k] (ta false) or A[k * lda + i] (ta true).
  static void pack_a(bool ta, int64_t mc, int64_t kc, const float* A, int64_t lda, float* out) {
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
  NN_AVX512 static inline void micro(int64_t kc, const float* Ap, const float* Bp, float* C, int64_t ldc,
                                     bool store) {
    __m512 c[MR][NV];
    blocked::clear_tile(c);
    for (int64_t k = 0; k < kc; ++k) {
      __m512 b[NV];
      for (int v = 0; v < NV; ++v) b[v] = _mm512_loadu_ps(Bp + k * NR + 16 * v);
      const float* a = Ap + k * MR;
      for (int i = 0; i < MR; ++i) {
        const __m512 ai = _mm512_set1_ps(a[i]);
        for (int v = 0; v < NV; ++v) c[i][v] = _mm512_fmadd_ps(ai, b[v], c[i][v]);
      }
    }
    blocked::add_tile(c, C, ldc, store);
  }
};

}  // namespace

NN_AVX512 void sgemm_avx512(bool ta, bool tb, int64_t M, int64_t N, int64_t K, const float* A, int64_t lda,
                            const float* B, int64_t ldb, float* C, int64_t ldc, bool overwrite) {
  if (M <= 0 || N <= 0 || K <= 0) return;
  blocked::gemm_packing_a<F32Kernel>(ta, tb, M, N, K, A, lda, B, ldb, C, ldc, overwrite);
}

int64_t sgemm_avx512_packed_a_floats(int64_t M, int64_t K) { return blocked::packed_a_size<F32Kernel>(M, K); }

void sgemm_avx512_pack_a(bool ta, int64_t M, int64_t K, const float* A, int64_t lda, float* out) {
  blocked::pack_a_whole<F32Kernel>(ta, M, K, A, lda, out);
}

NN_AVX512 void sgemm_avx512_prepacked(int64_t M, int64_t N, int64_t K, const float* Ap, bool tb, const float* B,
                                      int64_t ldb, float* C, int64_t ldc) {
  sgemm_avx512_prepacked_rows(M, 0, M, N, K, Ap, tb, B, ldb, C, ldc);
}

NN_AVX512 void sgemm_avx512_prepacked_rows(int64_t M, int64_t m0, int64_t mr, int64_t N, int64_t K, const float* Ap,
                                           bool tb, const float* B, int64_t ldb, float* C, int64_t ldc,
                                           bool overwrite) {
  if (mr <= 0 || N <= 0 || K <= 0) return;
  blocked::gemm_prepacked_rows<F32Kernel>(M, m0, mr, N, K, Ap, tb, B, ldb, C, ldc, overwrite);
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
