// Int8 GEMM of the int8 inference path: C (M,N) int32 = A (M,K) s8 x B (K,N) u8, row-major.
//
// A holds a conv's weights (per-output-channel symmetric int8), B its im2col columns as unsigned
// 8-bit activations with a zero point (the conv epilogue subtracts zero_point * row_sum(A)): the
// operand order of VNNI's vpdpbusd (u8 x s8 -> s32, four products per 32-bit lane). A is packed
// once (PackedS8A, at load time for a model's convs); B is packed per call. Every kernel sums the
// same exact integer products, so all of them give the reference's int32 results bit for bit:
//   Vnni      AVX512-VNNI micro-kernel (vpdpbusd), 8 x 48 tiles
//   Avx2      AVX2 without vpmaddubsw (whose int16 pair sums saturate at 255*127*2 > 32767): bytes
//             widened to int16, vpmaddwd into int32 pair sums, pairs added at the end
//   Portable  plain C++ (the embedded aarch64 build, any CPU)
// Exact as long as no int32 sum overflows: K <= kInt8GemmMaxK (checked).
#pragma once

#include <cstdint>
#include <vector>

namespace nn {

enum class Int8Kernel : uint8_t { Auto, Vnni, Avx2, Portable };
const char* int8_kernel_name(Int8Kernel k);
// Whether this CPU runs kernel k (Auto and Portable: always).
bool int8_kernel_available(Int8Kernel k);
// The kernel Auto stands for here: Vnni, else Avx2, else Portable.
Int8Kernel int8_kernel_best();

// 255 * 128 * K < 2^31.
constexpr int64_t kInt8GemmMaxK = 65536;

// The oracle: C = A x B by three loops.
void gemm_s8u8_reference(int64_t M, int64_t N, int64_t K, const int8_t* A, int64_t lda, const uint8_t* B, int64_t ldb,
                         int32_t* C, int64_t ldc);

// A (M,K) packed for one kernel: panels of 8 rows, K padded to a multiple of 4 with zeros; plus
// the row sums sum_k A[m][k] (for the zero-point correction). Owns its storage.
class PackedS8A {
 public:
  PackedS8A(int64_t M, int64_t K, const int8_t* A, int64_t lda, Int8Kernel kernel = Int8Kernel::Auto);
  int64_t rows() const { return M_; }
  int64_t depth() const { return K_; }
  Int8Kernel kernel() const { return kernel_; }
  const std::vector<int32_t>& row_sums() const { return row_sums_; }
  const int8_t* panel(int64_t p) const { return data_.data() + p * 8 * K4_; }  // rows [8p, 8p + 8)
  int64_t padded_depth() const { return K4_; }

 private:
  int64_t M_, K_, K4_;
  Int8Kernel kernel_;
  std::vector<int8_t> data_;
  std::vector<int32_t> row_sums_;
};

// Rows [m0, m0 + mr) of C = A x B on the calling thread, with A's kernel: C (mr, N) points at row
// m0 (m0 a multiple of 8, kGemmRowBlock). B (K,N) u8 with leading dimension ldb; C written, not
// added to.
void gemm_s8u8_packed_rows(const PackedS8A& A, int64_t m0, int64_t mr, int64_t N, const uint8_t* B, int64_t ldb,
                           int32_t* C, int64_t ldc);

}  // namespace nn
