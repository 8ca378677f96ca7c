// Row-major GEMM used by conv, deformable conv and linear layers.
//   C (M,N) = alpha * op(A) (M,K) * op(B) (K,N) + beta * C
// op(X) is X or X^T as stored row-major with leading dimension ldX. The product runs on Eigen's
// single-threaded kernels; the Context's thread count splits C into column (or row) panels, one per
// thread, so every element of C is computed by exactly one thread in a fixed order: results are
// deterministic for a given thread count.
#pragma once

#include <cstdint>

#include "nn/context.h"

namespace nn {

// True when GemmPrecision::BF16 can run here (AVX-512F and AVX512_BF16). The environment variable
// AEROLITE_CPU_NO_BF16=1 makes it false, so the refusal can be tested on any CPU.
bool gemm_bf16_available();

// The rounding of float32 to bfloat16 (round to nearest even; the bits of the bfloat16; a NaN stays
// a quiet NaN) that the bf16 GEMM applies to its operands, for tests and reference kernels.
uint16_t bf16_round(float x);

// ctx.gemm_precision() chooses the arithmetic of a float product (GemmPrecision); doubles are
// always double.
template <class T>
void gemm(Context& ctx, bool trans_a, bool trans_b, int64_t M, int64_t N, int64_t K, T alpha, const T* A,
          int64_t lda, const T* B, int64_t ldb, T beta, T* C, int64_t ldc);

// The same product on the calling thread only (for callers that parallelise over tiles themselves),
// in the given precision (a float product; the caller passes its context's).
template <class T>
void gemm_serial(bool trans_a, bool trans_b, int64_t M, int64_t N, int64_t K, T alpha, const T* A, int64_t lda,
                 const T* B, int64_t ldb, T beta, T* C, int64_t ldc, GemmPrecision prec = GemmPrecision::F32);

// op(A) packed once for many serial float products with it (a conv's weights times each of its
// column tiles: packing per tile costs as much as a sixth of a 3x3 conv). Empty (floats() == 0)
// where the packed kernel does not run (no AVX-512); gemm_serial_packed_a then uses A as stored.
class PackedGemmA {
 public:
  // Holds a pointer to A: A must outlive this object and stay unchanged. storage: floats(M, K)
  // floats, or nullptr (nothing packed: the products use A as stored). prec BF16: packed as
  // bfloat16 pairs for the bf16 kernel (which fits in the same storage).
  PackedGemmA(bool trans_a, int64_t M, int64_t K, const float* A, int64_t lda, float* storage,
              GemmPrecision prec = GemmPrecision::F32);
  static int64_t floats(int64_t M, int64_t K);  // storage needed; 0: nothing is packed
  int64_t rows() const { return M_; }

 private:
  friend void gemm_serial_packed_a_rows(const PackedGemmA&, int64_t, int64_t, int64_t, const float*, int64_t, float,
                                        float*, int64_t);
  bool ta_, bf16_ = false;
  int64_t M_, K_, lda_;
  const float* A_;
  const float* packed_;
};

// C (M,N) = op(A) (M,K) x B (K,N) + beta * C on the calling thread; equal bit for bit to
// gemm_serial<float> with the same A.
void gemm_serial_packed_a(const PackedGemmA& A, int64_t N, const float* B, int64_t ldb, float beta, float* C,
                          int64_t ldc);

// Rows [m0, m0 + mr) of that product (C still points at row 0), for callers that split M over
// threads: m0 a multiple of kGemmRowBlock. With the packed kernel every element's sum depends on K
// only, so the rows equal the whole product's bit for bit.
constexpr int64_t kGemmRowBlock = 8;
void gemm_serial_packed_a_rows(const PackedGemmA& A, int64_t m0, int64_t mr, int64_t N, const float* B, int64_t ldb,
                               float beta, float* C, int64_t ldc);

}  // namespace nn
