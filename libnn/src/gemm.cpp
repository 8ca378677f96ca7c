#include "nn/gemm.h"

#if defined(__GNUC__) && !defined(__clang__)
// GCC 12 warns inside its own avx512fintrin.h when Eigen uses it (-march=native on AVX-512; GCC bug 105593).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#endif
#include <Eigen/Core>
#include <algorithm>
#include <cstdlib>
#include <string>
#include <type_traits>

#include "nn/tensor.h"
#include "sbgemm_avx512.h"
#include "sgemm_avx512.h"

namespace nn {

namespace {

template <class T>
using RowMat = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <class T>
using CMap = Eigen::Map<const RowMat<T>, 0, Eigen::OuterStride<>>;
template <class T>
using MMap = Eigen::Map<RowMat<T>, 0, Eigen::OuterStride<>>;

// One panel: rows [m0, m0+mm) and columns [n0, n0+nn) of C.
template <class T>
void gemm_panel(bool ta, bool tb, int64_t m0, int64_t mm, int64_t n0, int64_t nn, int64_t K, T alpha,
                const T* A, int64_t lda, const T* B, int64_t ldb, T beta, T* C, int64_t ldc,
                GemmPrecision prec = GemmPrecision::F32) {
  MMap<T> c(C + m0 * ldc + n0, mm, nn, Eigen::OuterStride<>(ldc));
  // Float products with alpha 1 (all the model's) on the packed AVX-512 kernel when the CPU has
  // it (beta 0: the kernel writes C instead of zeroing it first), or on the bf16 kernel; doubles,
  // other alphas and other CPUs on Eigen (also the tests' oracle).
  if constexpr (std::is_same_v<T, float>) {
    const bool bf16 = prec == GemmPrecision::BF16;
    NN_CHECK(!bf16 || alpha == T(1), "gemm: bf16 precision supports alpha 1 only (alpha " + std::to_string(alpha) + ")");
    if (alpha == T(1) && K > 0 && (bf16 || detail::sgemm_avx512_available())) {
      if (beta != T(0) && beta != T(1)) c *= beta;
      const T* a0 = ta ? A + m0 : A + m0 * lda;  // first row of the panel in op(A)
      const T* b0 = tb ? B + n0 * ldb : B + n0;  // first column of the panel in op(B)
      if (bf16) detail::sbgemm_avx512(ta, tb, mm, nn, K, a0, lda, b0, ldb, C + m0 * ldc + n0, ldc, beta == T(0));
      else detail::sgemm_avx512(ta, tb, mm, nn, K, a0, lda, b0, ldb, C + m0 * ldc + n0, ldc, beta == T(0));
      return;
    }
  }
  if (beta == T(0)) c.setZero();
  else if (beta != T(1)) c *= beta;
  if (K == 0) return;
  // A block: rows m0.. of op(A); B block: columns n0.. of op(B).
  if (!ta && !tb) {
    CMap<T> a(A + m0 * lda, mm, K, Eigen::OuterStride<>(lda));
    CMap<T> b(B + n0, K, nn, Eigen::OuterStride<>(ldb));
    c.noalias() += alpha * a * b;
  } else if (ta && !tb) {
    CMap<T> a(A + m0, K, mm, Eigen::OuterStride<>(lda));
    CMap<T> b(B + n0, K, nn, Eigen::OuterStride<>(ldb));
    c.noalias() += alpha * a.transpose() * b;
  } else if (!ta && tb) {
    CMap<T> a(A + m0 * lda, mm, K, Eigen::OuterStride<>(lda));
    CMap<T> b(B + n0 * ldb, nn, K, Eigen::OuterStride<>(ldb));
    c.noalias() += alpha * a * b.transpose();
  } else {
    CMap<T> a(A + m0, K, mm, Eigen::OuterStride<>(lda));
    CMap<T> b(B + n0 * ldb, nn, K, Eigen::OuterStride<>(ldb));
    c.noalias() += alpha * a.transpose() * b.transpose();
  }
}

}  // namespace

bool gemm_bf16_available() {
  static const bool ok = [] {
    const char* no = std::getenv("AEROLITE_CPU_NO_BF16");
    return detail::sbgemm_avx512_available() && !(no && std::string(no) == "1");
  }();
  return ok;
}

template <class T>
void gemm(Context& ctx, bool ta, bool tb, int64_t M, int64_t N, int64_t K, T alpha, const T* A, int64_t lda,
          const T* B, int64_t ldb, T beta, T* C, int64_t ldc) {
  if (M <= 0 || N <= 0) return;
  const int threads = ctx.threads();
  const GemmPrecision prec = ctx.gemm_precision();
  const double flops = 2.0 * M * N * K;
  if (threads <= 1 || flops < 2e5) {
    gemm_panel<T>(ta, tb, 0, M, 0, N, K, alpha, A, lda, B, ldb, beta, C, ldc, prec);
    return;
  }
  // Split the larger output dimension into `threads` panels (multiples of 16 keep SIMD widths whole).
  const bool split_n = N >= M;
  const int64_t D = split_n ? N : M;
  int64_t chunk = (D + threads - 1) / threads;
  chunk = std::max<int64_t>(16, (chunk + 15) / 16 * 16);
  const int64_t parts = (D + chunk - 1) / chunk;
#pragma omp parallel for num_threads(threads) schedule(static)
  for (int64_t p = 0; p < parts; ++p) {
    const int64_t s = p * chunk, len = std::min(chunk, D - s);
    if (split_n) gemm_panel<T>(ta, tb, 0, M, s, len, K, alpha, A, lda, B, ldb, beta, C, ldc, prec);
    else gemm_panel<T>(ta, tb, s, len, 0, N, K, alpha, A, lda, B, ldb, beta, C, ldc, prec);
  }
}

template <class T>
void gemm_serial(bool ta, bool tb, int64_t M, int64_t N, int64_t K, T alpha, const T* A, int64_t lda, const T* B,
                 int64_t ldb, T beta, T* C, int64_t ldc, GemmPrecision prec) {
  if (M <= 0 || N <= 0) return;
  gemm_panel<T>(ta, tb, 0, M, 0, N, K, alpha, A, lda, B, ldb, beta, C, ldc, prec);
}

PackedGemmA::PackedGemmA(bool ta, int64_t M, int64_t K, const float* A, int64_t lda, float* storage,
                         GemmPrecision prec)
    : ta_(ta), bf16_(prec == GemmPrecision::BF16), M_(M), K_(K), lda_(lda), A_(A), packed_(nullptr) {
  NN_CHECK(!bf16_ || storage, "PackedGemmA: bf16 precision needs packing storage");
  if (floats(M, K) > 0 && storage) {
    if (bf16_) detail::sbgemm_avx512_pack_a(ta, M, K, A, lda, reinterpret_cast<uint32_t*>(storage));
    else detail::sgemm_avx512_pack_a(ta, M, K, A, lda, storage);
    packed_ = storage;
  }
}

int64_t PackedGemmA::floats(int64_t M, int64_t K) {
  return detail::sgemm_avx512_available() ? detail::sgemm_avx512_packed_a_floats(M, K) : 0;
}

void gemm_serial_packed_a(const PackedGemmA& A, int64_t N, const float* B, int64_t ldb, float beta, float* C,
                          int64_t ldc) {
  gemm_serial_packed_a_rows(A, 0, A.rows(), N, B, ldb, beta, C, ldc);
}

void gemm_serial_packed_a_rows(const PackedGemmA& A, int64_t m0, int64_t mr, int64_t N, const float* B, int64_t ldb,
                               float beta, float* C, int64_t ldc) {
  NN_CHECK(m0 >= 0 && mr >= 0 && m0 + mr <= A.M_ && m0 % kGemmRowBlock == 0,
           "gemm_serial_packed_a_rows: rows [" + std::to_string(m0) + ", " + std::to_string(m0 + mr) + ") of " +
               std::to_string(A.M_) + " (the first must be a multiple of " + std::to_string(kGemmRowBlock) + ")");
  if (mr <= 0 || N <= 0) return;
  if (!A.packed_) {
    gemm_panel<float>(A.ta_, false, m0, mr, 0, N, A.K_, 1.f, A.A_, A.lda_, B, ldb, beta, C, ldc);
    return;
  }
  // beta as gemm_panel applies it (0: written by the kernel), then the packed product
  MMap<float> c(C + m0 * ldc, mr, N, Eigen::OuterStride<>(ldc));
  if (A.K_ == 0) {
    if (beta == 0.f) c.setZero();
    else if (beta != 1.f) c *= beta;
    return;
  }
  if (beta != 0.f && beta != 1.f) c *= beta;
  if (A.bf16_)
    detail::sbgemm_avx512_prepacked_rows(A.M_, m0, mr, N, A.K_, reinterpret_cast<const uint32_t*>(A.packed_), false, B,
                                         ldb, C + m0 * ldc, ldc, beta == 0.f);
  else
    detail::sgemm_avx512_prepacked_rows(A.M_, m0, mr, N, A.K_, A.packed_, false, B, ldb, C + m0 * ldc, ldc,
                                        beta == 0.f);
}

template void gemm_serial<float>(bool, bool, int64_t, int64_t, int64_t, float, const float*, int64_t, const float*,
                                 int64_t, float, float*, int64_t, GemmPrecision);
template void gemm_serial<double>(bool, bool, int64_t, int64_t, int64_t, double, const double*, int64_t,
                                  const double*, int64_t, double, double*, int64_t, GemmPrecision);
template void gemm<float>(Context&, bool, bool, int64_t, int64_t, int64_t, float, const float*, int64_t,
                          const float*, int64_t, float, float*, int64_t);
template void gemm<double>(Context&, bool, bool, int64_t, int64_t, int64_t, double, const double*, int64_t,
                           const double*, int64_t, double, double*, int64_t);

}  // namespace nn
