// Packed FP32 GEMM with an AVX-512 micro-kernel (internal header of gemm.cpp).
//   C (M,N) += op(A) (M,K) x op(B) (K,N), row-major, op(X) = X or X^T: the conv forward (weights x
// im2col columns) and its backward (gy x col^T, W^T x gy); the transposes are absorbed by packing. Built into every x86-64 binary with per-function target attributes
// and chosen at run time when the CPU has AVX-512F; elsewhere, and for every other product, gemm.cpp
// uses Eigen, which also stays the oracle of the tests.
#pragma once

#include <cstdint>

namespace nn::detail {

// Column panel width of the micro-kernel: callers that choose N (conv tiles) use multiples of it.
constexpr int64_t kSgemmPanelN = 48;

// True on an x86-64 CPU with AVX-512F (checked once).
bool sgemm_avx512_available();

// C += op(A) x op(B) (alpha 1; the caller has applied beta to C), or with overwrite C = op(A) x
// op(B) without reading C (beta 0 without zeroing C first; an exact-zero product is then +0 as
// 0 + x would give, bit for bit). Single-threaded; only call it when sgemm_avx512_available().
// Deterministic: the order of the sums of an element of C depends on K only, not on M, N or how
// callers split them.
void sgemm_avx512(bool trans_a, bool trans_b, int64_t M, int64_t N, int64_t K, const float* A, int64_t lda,
                  const float* B, int64_t ldb, float* C, int64_t ldc, bool overwrite = false);

// The same product with op(A) packed beforehand, for callers that multiply one A by many B (a
// conv's weights by its column tiles): sgemm_avx512_packed_a_floats(M, K) floats at `Ap`, written by
// sgemm_avx512_pack_a. Results equal sgemm_avx512's bit for bit. B is op(B) = B or B^T (tb).
int64_t sgemm_avx512_packed_a_floats(int64_t M, int64_t K);
void sgemm_avx512_pack_a(bool trans_a, int64_t M, int64_t K, const float* A, int64_t lda, float* Ap);
void sgemm_avx512_prepacked(int64_t M, int64_t N, int64_t K, const float* Ap, bool trans_b, const float* B,
                            int64_t ldb, float* C, int64_t ldc);
// Rows [m0, m0 + mr) of op(A) (M rows packed at Ap; m0 a multiple of 8) times op(B): C (mr, N).
void sgemm_avx512_prepacked_rows(int64_t M, int64_t m0, int64_t mr, int64_t N, int64_t K, const float* Ap,
                                 bool trans_b, const float* B, int64_t ldb, float* C, int64_t ldc,
                                 bool overwrite = false);

}  // namespace nn::detail
