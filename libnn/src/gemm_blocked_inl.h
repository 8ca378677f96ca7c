// The blocked loop shared by the packed GEMM kernels (internal header of sgemm_avx512.cpp and
// sbgemm_avx512.cpp), BLIS-style: C is cut into KC x NC x MC blocks; B's block is packed into panels
// of NR = 48 columns, A's into panels of MR = 8 rows (the model's channel counts are multiples of 8,
// so M has no edge); a micro-kernel multiplies one MR x NR tile of C. Edge tiles run on zero-padded
// panels and are added to C through a buffer. What a kernel packs (float32, or bfloat16 pairs) and
// how it multiplies is its Kernel policy:
//   using Packed;                                 element of the packed panels
//   static constexpr int64_t KC;                  K values per block (even)
//   static int64_t rows(int64_t kc);              packed rows of a panel holding kc K values
//   static void pack_b(tb, kc, nc, B, ldb, out);  op(B) (kc, nc) -> NR-column panels
//   static void micro(kc, Ap, Bp, C, ldc, store); C tile (MR, NR) (+)= Ap x Bp
// The order of the sums of an element of C depends on K only (the K blocks, then the kernel's order
// within a block), never on M, N or how callers split them.
#pragma once

#include "avx512_target.h"

#ifdef NN_HAVE_AVX512_TARGET
#include <algorithm>
#include <cstdint>
#include <vector>

#include "sgemm_avx512.h"

namespace nn::detail::blocked {

constexpr int64_t MR = 8, NR = kSgemmPanelN, NV = NR / 16;
constexpr int64_t MC = 128, NC = 2400;

inline int64_t padded_m(int64_t M) { return (M + MR - 1) / MR * MR; }

// dst[i * ldd + j] = src[j * lds + i] for a 16 x 16 block of 32-bit values (four rounds of
// in-register shuffles: data movement only, so any 32-bit pattern passes unchanged).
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

// The micro-kernels' MR x NR float32 accumulator tile: cleared before the K loop, then added to C
// (or, with store, written as 0 + the tile, C not read).
NN_AVX512 inline void clear_tile(__m512 (&c)[MR][NV]) {
  for (int i = 0; i < MR; ++i)
    for (int v = 0; v < NV; ++v) c[i][v] = _mm512_setzero_ps();
}
NN_AVX512 inline void add_tile(const __m512 (&c)[MR][NV], float* C, int64_t ldc, bool store) {
  const __m512 zero = _mm512_setzero_ps();
  for (int i = 0; i < MR; ++i) {
    float* row = C + i * ldc;
    for (int v = 0; v < NV; ++v)
      _mm512_storeu_ps(row + 16 * v, _mm512_add_ps(store ? zero : _mm512_loadu_ps(row + 16 * v), c[i][v]));
  }
}

// Per-thread B packing buffer of a kernel, kept between calls (no allocation in the hot loop).
template <class Kernel>
std::vector<typename Kernel::Packed>& packing_buffer_b() {
  thread_local std::vector<typename Kernel::Packed> buf(
      static_cast<size_t>(((NC + NR - 1) / NR) * NR * Kernel::rows(Kernel::KC)));
  return buf;
}

// The blocked loop over C. a_block(k0, kc, i0, mc) returns the packed MR-row panels of rows
// [i0, i0+mc) and columns [k0, k0+kc) of op(A) (panel ir at offset ir * Kernel::rows(kc)).
template <class Kernel, class ABlock>
NN_AVX512 inline void gemm_blocked(int64_t M, int64_t N, int64_t K, ABlock&& a_block, bool tb, const float* B,
                                   int64_t ldb, float* C, int64_t ldc, bool overwrite) {
  using P = typename Kernel::Packed;
  std::vector<P>& bufB = packing_buffer_b<Kernel>();
  alignas(64) float edge[MR * NR];
  for (int64_t j0 = 0; j0 < N; j0 += NC) {
    const int64_t nc = std::min(NC, N - j0);
    for (int64_t k0 = 0; k0 < K; k0 += Kernel::KC) {
      const int64_t kc = std::min(Kernel::KC, K - k0), rows = Kernel::rows(kc);
      Kernel::pack_b(tb, kc, nc, tb ? B + j0 * ldb + k0 : B + k0 * ldb + j0, ldb, bufB.data());
      for (int64_t i0 = 0; i0 < M; i0 += MC) {
        const int64_t mc = std::min(MC, M - i0);
        const P* Apanels = a_block(k0, kc, i0, mc);
        for (int64_t jr = 0; jr < nc; jr += NR) {
          const int64_t nr = std::min(NR, nc - jr);
          const P* Bp = bufB.data() + jr * rows;
          const bool store = overwrite && k0 == 0;  // the first K block writes C, the others add
          for (int64_t ir = 0; ir < mc; ir += MR) {
            const int64_t mr = std::min(MR, mc - ir);
            const P* Ap = Apanels + ir * rows;
            float* Ct = C + (i0 + ir) * ldc + j0 + jr;
            if (mr == MR && nr == NR) {
              Kernel::micro(kc, Ap, Bp, Ct, ldc, store);
            } else {
              Kernel::micro(kc, Ap, Bp, edge, NR, /*store=*/true);
              for (int64_t i = 0; i < mr; ++i)
                for (int64_t j = 0; j < nr; ++j) Ct[i * ldc + j] = (store ? 0.0f : Ct[i * ldc + j]) + edge[i * NR + j];
            }
          }
        }
      }
    }
  }
}

// The product with op(A) packed per block on the fly, and with op(A) packed beforehand: block k0
// (KC columns) of a pre-packed op(A) starts at padded_m(M) * rows(k0) and holds the MR-row panels of
// all M rows, panel i at offset i * rows(kc), the layout pack_a writes for one block, so both give
// the same products bit for bit.
template <class Kernel>
NN_AVX512 inline void gemm_packing_a(bool ta, bool tb, int64_t M, int64_t N, int64_t K, const float* A, int64_t lda,
                                     const float* B, int64_t ldb, float* C, int64_t ldc, bool overwrite) {
  thread_local std::vector<typename Kernel::Packed> bufA;
  bufA.resize(static_cast<size_t>(padded_m(MC) * Kernel::rows(Kernel::KC)));
  gemm_blocked<Kernel>(
      M, N, K,
      [&](int64_t k0, int64_t kc, int64_t i0, int64_t mc) {
        Kernel::pack_a(ta, mc, kc, ta ? A + k0 * lda + i0 : A + i0 * lda + k0, lda, bufA.data());
        return static_cast<const typename Kernel::Packed*>(bufA.data());
      },
      tb, B, ldb, C, ldc, overwrite);
}

template <class Kernel>
int64_t packed_a_size(int64_t M, int64_t K) {
  return padded_m(M) * ((K / Kernel::KC) * Kernel::rows(Kernel::KC) + Kernel::rows(K % Kernel::KC));
}

template <class Kernel>
void pack_a_whole(bool ta, int64_t M, int64_t K, const float* A, int64_t lda, typename Kernel::Packed* out) {
  for (int64_t k0 = 0; k0 < K; k0 += Kernel::KC) {
    const int64_t kc = std::min(Kernel::KC, K - k0);
    Kernel::pack_a(ta, M, kc, ta ? A + k0 * lda : A + k0, lda, out + padded_m(M) * Kernel::rows(k0));
  }
}

template <class Kernel>
NN_AVX512 inline void gemm_prepacked_rows(int64_t M, int64_t m0, int64_t mr, int64_t N, int64_t K,
                                          const typename Kernel::Packed* Ap, bool tb, const float* B, int64_t ldb,
                                          float* C, int64_t ldc, bool overwrite) {
  const int64_t Mp = padded_m(M);
  // block k0 holds all Mp rows' panels (panel i at i * rows(kc)): rows m0.. start at panel m0 / MR
  gemm_blocked<Kernel>(
      mr, N, K,
      [&](int64_t k0, int64_t kc, int64_t i0, int64_t) {
        return Ap + Mp * Kernel::rows(k0) + (m0 + i0) * Kernel::rows(kc);
      },
      tb, B, ldb, C, ldc, overwrite);
}

}  // namespace nn::detail::blocked

#endif
