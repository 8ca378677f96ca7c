// Int8 GEMM (nn/gemm_int8.h): the reference, A's packing, the blocked loop over C and the choice
// of micro-kernel. C is cut into KC x NC blocks of B, packed into panels of 48 columns x groups of
// 4 k values (zero-padded); each 8 x 48 tile of C runs on the packed A panel and B panel, the first
// K block storing and the others adding; edge tiles go through a buffer.
#include "nn/gemm_int8.h"

#include <algorithm>
#include <cstring>
#include <string>
#ifdef __SSE2__
#include <emmintrin.h>
#endif

#include "nn/gemm.h"
#include "nn/tensor.h"
#include "qgemm_kernels.h"

namespace nn {

namespace {
using detail::kQgemmKG;
using detail::kQgemmMR;
using detail::kQgemmNR;
constexpr int64_t MR = kQgemmMR, NR = kQgemmNR, KG = kQgemmKG;
constexpr int64_t KC = 1024, NC = 960;  // K and N of one packed B block (about 1 MB)
static_assert(KC % KG == 0 && NC % NR == 0, "B blocks are whole groups and panels");
static_assert(kGemmRowBlock == MR, "callers split rows in kGemmRowBlock steps: one A panel each");

int64_t round_up(int64_t x, int64_t m) { return (x + m - 1) / m * m; }

detail::QgemmTile tile_fn(Int8Kernel k) {
  switch (k) {
    case Int8Kernel::Vnni: return detail::qgemm_tile_vnni;
    case Int8Kernel::Avx2: return detail::qgemm_tile_avx2;
    case Int8Kernel::Portable:
    case Int8Kernel::Auto: break;
  }
  return detail::qgemm_tile_portable;
}

// dst[4 j + t] = row t of B at column j, for j < n (the 4 rows of one k group interleaved).
void interleave4(const uint8_t* r0, const uint8_t* r1, const uint8_t* r2, const uint8_t* r3, int64_t n, uint8_t* dst) {
  int64_t j = 0;
#ifdef __SSE2__
  // 16 columns at a time: bytes of rows 0/1 and 2/3 paired, then the pairs paired (baseline x86-64)
  for (; j + 16 <= n; j += 16) {
    const __m128i a = _mm_loadu_si128(reinterpret_cast<const __m128i*>(r0 + j));
    const __m128i b = _mm_loadu_si128(reinterpret_cast<const __m128i*>(r1 + j));
    const __m128i c = _mm_loadu_si128(reinterpret_cast<const __m128i*>(r2 + j));
    const __m128i d = _mm_loadu_si128(reinterpret_cast<const __m128i*>(r3 + j));
    const __m128i ab_lo = _mm_unpacklo_epi8(a, b), ab_hi = _mm_unpackhi_epi8(a, b);
    const __m128i cd_lo = _mm_unpacklo_epi8(c, d), cd_hi = _mm_unpackhi_epi8(c, d);
    __m128i* out = reinterpret_cast<__m128i*>(dst + 4 * j);
    _mm_storeu_si128(out, _mm_unpacklo_epi16(ab_lo, cd_lo));
    _mm_storeu_si128(out + 1, _mm_unpackhi_epi16(ab_lo, cd_lo));
    _mm_storeu_si128(out + 2, _mm_unpacklo_epi16(ab_hi, cd_hi));
    _mm_storeu_si128(out + 3, _mm_unpackhi_epi16(ab_hi, cd_hi));
  }
#endif
  for (; j < n; ++j) dst[4 * j] = r0[j], dst[4 * j + 1] = r1[j], dst[4 * j + 2] = r2[j], dst[4 * j + 3] = r3[j];
}

// Rows [k0, k0 + kc) x columns [j0, j0 + nc) of B -> panels of NR columns: panel p holds kc/4
// groups of NR columns x 4 bytes (k values past K and columns past N are zero).
void pack_b(int64_t K, int64_t k0, int64_t kc, int64_t j0, int64_t nc, const uint8_t* B, int64_t ldb, uint8_t* out) {
  static const uint8_t zeros[NR] = {};
  const int64_t groups = round_up(kc, KG) / KG;
  for (int64_t p = 0; p < nc; p += NR) {
    uint8_t* panel = out + p * groups * KG;
    const int64_t nr = std::min(NR, nc - p);
    for (int64_t g = 0; g < groups; ++g) {
      uint8_t* dst = panel + g * NR * KG;
      const uint8_t* rows[KG];
      for (int64_t t = 0; t < KG; ++t) {
        const int64_t k = k0 + g * KG + t;
        rows[t] = k < K ? B + k * ldb + j0 + p : zeros;
      }
      interleave4(rows[0], rows[1], rows[2], rows[3], nr, dst);
      if (nr < NR) std::memset(dst + nr * KG, 0, static_cast<size_t>((NR - nr) * KG));
    }
  }
}

std::vector<uint8_t>& packing_buffer_b() {
  thread_local std::vector<uint8_t> buf(static_cast<size_t>(KC * NC));
  return buf;
}
}  // namespace

namespace detail {
void qgemm_tile_portable(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int32_t* C, int64_t ldc, bool store) {
  int32_t acc[MR][NR] = {};
  for (int64_t g = 0; g < gc; ++g) {
    const int8_t* a = Ap + g * MR * KG;
    const uint8_t* b = Bp + g * NR * KG;
    for (int64_t i = 0; i < MR; ++i)
      for (int64_t j = 0; j < NR; ++j) {
        int32_t s = 0;
        for (int64_t t = 0; t < KG; ++t) s += int32_t(a[i * KG + t]) * int32_t(b[j * KG + t]);
        acc[i][j] += s;
      }
  }
  for (int64_t i = 0; i < MR; ++i)
    for (int64_t j = 0; j < NR; ++j) C[i * ldc + j] = (store ? 0 : C[i * ldc + j]) + acc[i][j];
}
}  // namespace detail

const char* int8_kernel_name(Int8Kernel k) {
  switch (k) {
    case Int8Kernel::Auto: return "auto";
    case Int8Kernel::Vnni: return "avx512-vnni";
    case Int8Kernel::Avx2: return "avx2";
    case Int8Kernel::Portable: return "portable";
  }
  return "?";
}

bool int8_kernel_available(Int8Kernel k) {
  switch (k) {
    case Int8Kernel::Vnni: return detail::qgemm_vnni_available();
    case Int8Kernel::Avx2: return detail::qgemm_avx2_available();
    case Int8Kernel::Auto:
    case Int8Kernel::Portable: return true;
  }
  return false;
}

Int8Kernel int8_kernel_best() {
  if (int8_kernel_available(Int8Kernel::Vnni)) return Int8Kernel::Vnni;
  if (int8_kernel_available(Int8Kernel::Avx2)) return Int8Kernel::Avx2;
  return Int8Kernel::Portable;
}

void gemm_s8u8_reference(int64_t M, int64_t N, int64_t K, const int8_t* A, int64_t lda, const uint8_t* B, int64_t ldb,
                         int32_t* C, int64_t ldc) {
  for (int64_t m = 0; m < M; ++m)
    for (int64_t n = 0; n < N; ++n) {
      int64_t s = 0;
      for (int64_t k = 0; k < K; ++k) s += int64_t(A[m * lda + k]) * int64_t(B[k * ldb + n]);
      C[m * ldc + n] = static_cast<int32_t>(s);
    }
}

PackedS8A::PackedS8A(int64_t M, int64_t K, const int8_t* A, int64_t lda, Int8Kernel kernel)
    : M_(M), K_(K), K4_(round_up(K, KG)), kernel_(kernel == Int8Kernel::Auto ? int8_kernel_best() : kernel) {
  NN_CHECK(M >= 0 && K >= 0 && K <= kInt8GemmMaxK,
           "PackedS8A: (" + std::to_string(M) + ", " + std::to_string(K) + ") weights: K must be in [0, " +
               std::to_string(kInt8GemmMaxK) + "] (int32 sums)");
  NN_CHECK(int8_kernel_available(kernel_),
           std::string("PackedS8A: this CPU does not run the ") + int8_kernel_name(kernel_) + " int8 kernel");
  const int64_t panels = round_up(M, MR) / MR;
  data_.assign(static_cast<size_t>(panels * MR * K4_), 0);
  row_sums_.assign(static_cast<size_t>(M), 0);
  for (int64_t m = 0; m < M; ++m) {
    int8_t* panel = data_.data() + (m / MR) * MR * K4_;
    for (int64_t k = 0; k < K; ++k) {
      const int8_t v = A[m * lda + k];
      panel[(k / KG) * MR * KG + (m % MR) * KG + k % KG] = v;
      row_sums_[static_cast<size_t>(m)] += v;
    }
  }
}

void gemm_s8u8_packed_rows(const PackedS8A& A, int64_t m0, int64_t mr, int64_t N, const uint8_t* B, int64_t ldb,
                           int32_t* C, int64_t ldc) {
  NN_CHECK(m0 >= 0 && mr >= 0 && m0 + mr <= A.rows() && m0 % MR == 0,
           "gemm_s8u8_packed_rows: rows [" + std::to_string(m0) + ", " + std::to_string(m0 + mr) + ") of " +
               std::to_string(A.rows()) + " (the first must be a multiple of " + std::to_string(MR) + ")");
  if (mr <= 0 || N <= 0) return;
  const int64_t K = A.depth();
  if (K == 0) {
    for (int64_t i = 0; i < mr; ++i) std::fill_n(C + i * ldc, N, 0);
    return;
  }
  const detail::QgemmTile tile = tile_fn(A.kernel());
  std::vector<uint8_t>& bufB = packing_buffer_b();
  alignas(64) int32_t edge[MR * NR];
  for (int64_t j0 = 0; j0 < N; j0 += NC) {
    const int64_t nc = std::min(NC, N - j0);
    for (int64_t k0 = 0; k0 < K; k0 += KC) {
      const int64_t kc = std::min(KC, K - k0), groups = round_up(kc, KG) / KG;
      pack_b(K, k0, kc, j0, nc, B, ldb, bufB.data());
      const bool store = k0 == 0;
      for (int64_t i0 = m0; i0 < m0 + mr; i0 += MR) {
        const int64_t rows = std::min(MR, m0 + mr - i0);
        const int8_t* Ap = A.panel(i0 / MR) + (k0 / KG) * MR * KG;
        for (int64_t jr = 0; jr < nc; jr += NR) {
          const int64_t cols = std::min(NR, nc - jr);
          const uint8_t* Bp = bufB.data() + jr * groups * KG;
          int32_t* Ct = C + (i0 - m0) * ldc + j0 + jr;
          if (rows == MR && cols == NR) {
            tile(groups, Ap, Bp, Ct, ldc, store);
            continue;
          }
          tile(groups, Ap, Bp, edge, NR, /*store=*/true);
          for (int64_t i = 0; i < rows; ++i)
            for (int64_t j = 0; j < cols; ++j) Ct[i * ldc + j] = (store ? 0 : Ct[i * ldc + j]) + edge[i * NR + j];
        }
      }
    }
  }
}

}  // namespace nn
