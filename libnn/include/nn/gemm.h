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

template <class T>
void gemm(Context& ctx, bool trans_a, bool trans_b, int64_t M, int64_t N, int64_t K, T alpha, const T* A,
          int64_t lda, const T* B, int64_t ldb, T beta, T* C, int64_t ldc);

// The same product on the calling thread only (for callers that parallelise over tiles themselves).
template <class T>
void gemm_serial(bool trans_a, bool trans_b, int64_t M, int64_t N, int64_t K, T alpha, const T* A, int64_t lda,
                 const T* B, int64_t ldb, T beta, T* C, int64_t ldc);

}  // namespace nn
