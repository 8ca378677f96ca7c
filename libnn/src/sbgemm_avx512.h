// Packed GEMM with bfloat16 products and float32 sums (AVX512_BF16 `vdpbf16ps`), the kernel of the
// bf16 training mode (Context::set_gemm_precision; internal header of gemm.cpp).
//   C (M,N) += op(A) (M,K) x op(B) (K,N), A, B and C float32 in memory: A and B are rounded to
// bfloat16 (round to nearest even) as they are packed, each product of two bfloat16 values is exact
// in float32 and the sums are float32, two K values per instruction (twice the multiply-adds of an
// FMA). The same blocked loop as the float32 kernel (gemm_blocked_inl.h), so the order of the sums of
// an element of C depends on K only, never on how callers split M or N over threads.
#pragma once

#include <cstdint>

#include "nn/gemm.h"  // bf16_round

namespace nn::detail {

// True on an x86-64 CPU with AVX-512F and AVX512_BF16 (checked once).
bool sbgemm_avx512_available();

// As sgemm_avx512 (alpha 1; overwrite: C = product without reading C), in bf16 products.
void sbgemm_avx512(bool trans_a, bool trans_b, int64_t M, int64_t N, int64_t K, const float* A, int64_t lda,
                   const float* B, int64_t ldb, float* C, int64_t ldc, bool overwrite = false);

// op(A) packed beforehand: sbgemm_avx512_packed_a_words(M, K) 32-bit words (at most
// sgemm_avx512_packed_a_floats(M, K), so a float32 packing buffer holds it).
int64_t sbgemm_avx512_packed_a_words(int64_t M, int64_t K);
void sbgemm_avx512_pack_a(bool trans_a, int64_t M, int64_t K, const float* A, int64_t lda, uint32_t* Ap);
// Rows [m0, m0 + mr) of op(A) (M rows packed at Ap; m0 a multiple of 8) times op(B): C (mr, N).
void sbgemm_avx512_prepacked_rows(int64_t M, int64_t m0, int64_t mr, int64_t N, int64_t K, const uint32_t* Ap,
                                  bool trans_b, const float* B, int64_t ldb, float* C, int64_t ldc,
                                  bool overwrite = false);

}  // namespace nn::detail
