// The bf16 GEMM precision (Context::set_gemm_precision, libnn/src/sbgemm_avx512.cpp): operands rounded
// to bfloat16 as they are packed, float32 products and sums. Against a float64 reference of the
// rounded operands (a bound that cannot flake: the float32 sums' worst case), bit for bit between its
// own paths (pre-packed A, row blocks, 1 and 2 threads), and the refusal on a CPU without AVX512_BF16.
#include <catch2/catch.hpp>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "nn/gemm.h"
#include "nn/kernels.h"
#include "test_util.h"

using namespace nn;
using Catch::Matchers::Contains;

namespace {

float bf16_value(float x) {
  const uint32_t u = static_cast<uint32_t>(bf16_round(x)) << 16;
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

bool cpu_bf16() { return gemm_bf16_available(); }

// On a CPU without AVX512_BF16 the cases below have nothing to multiply; what holds there is the
// refusal (checked, and the case returns).
bool refused_here() {
  if (cpu_bf16()) return false;
  Context c(1, 1);
  CHECK_THROWS_WITH(c.set_gemm_precision(GemmPrecision::BF16), Contains("AVX512_BF16"));
  WARN("this CPU has no AVX512_BF16: only the refusal is checked");
  return true;
}

struct Case { int64_t M, N, K; float beta; };
// edges in M, N (48-column panels, 2400-column blocks) and K (pairs, 512-value blocks), odd K
const Case kCases[] = {{37, 300, 301, 0.f}, {8, 48, 512, 1.f}, {13, 2500, 9, 0.5f}, {64, 97, 1025, 0.f},
                       {1, 1, 1, 1.f}, {16, 64, 64, 0.f}};

// C = op(A) op(B) + beta C0 in bf16 precision, and its check against the rounded operands in float64.
void check_case(const Case& q, bool ta, bool tb, int threads) {
  Context c(threads, 5);
  c.set_gemm_precision(GemmPrecision::BF16);
  const int64_t ldc = q.N + 3;
  const Tensor A = c.uniform(ta ? Shape{q.K, q.M} : Shape{q.M, q.K}, -1, 1);
  const Tensor B = c.uniform(tb ? Shape{q.N, q.K} : Shape{q.K, q.N}, -1, 1);
  const Tensor C0 = c.uniform({q.M, ldc}, -1, 1);
  Tensor C = C0.clone();
  gemm<float>(c, ta, tb, q.M, q.N, q.K, 1.f, A.data<float>(), A.size(1), B.data<float>(), B.size(1), q.beta,
              C.data<float>(), ldc);
  const float* pa = A.data<float>();
  const float* pb = B.data<float>();
  int over_bound = 0;
  double off_exact = 0;  // distance to the unrounded product: bf16 rounding must show
  for (int64_t m = 0; m < q.M; ++m)
    for (int64_t n = 0; n < ldc; ++n) {
      const double c0 = C0.data<float>()[m * ldc + n], got = C.data<float>()[m * ldc + n];
      if (n >= q.N) {  // columns past N are untouched
        over_bound += got != c0;
        continue;
      }
      double s = 0, abs_sum = std::abs(double(q.beta) * c0), exact = 0;
      for (int64_t k = 0; k < q.K; ++k) {
        const float a = ta ? pa[k * q.M + m] : pa[m * q.K + k], b = tb ? pb[n * q.K + k] : pb[k * q.N + n];
        const double p = double(bf16_value(a)) * bf16_value(b);  // exact in float32 as well
        s += p;
        abs_sum += std::abs(p);
        exact += double(a) * b;
      }
      // float32 sums of K + 2 terms (the products, C and the K blocks' partial sums): (K + 2) u
      const double bound = (q.K + 2) * std::ldexp(1.0, -24) * abs_sum;
      over_bound += std::abs(s + double(q.beta) * c0 - got) > bound;
      off_exact = std::max(off_exact, std::abs(exact + double(q.beta) * c0 - got));
    }
  INFO("M " << q.M << " N " << q.N << " K " << q.K << " beta " << q.beta << " ta " << ta << " tb " << tb
            << " threads " << threads);
  CHECK(over_bound == 0);
  // bfloat16 keeps 8 significant bits: a product of uniform(-1, 1) values is off by about 2^-9
  if (q.K >= 9) CHECK(off_exact > 1e-4);
}

}  // namespace

TEST_CASE("bf16 gemm matches float64 sums of the bf16-rounded operands within the float32 bound", "[gemm][bf16]") {
  if (refused_here()) return;
  for (const Case& q : kCases)
    for (int t = 0; t < 4; ++t)
      for (int threads : {1, 2}) check_case(q, t & 1, t & 2, threads);
}

// An identity A picks B's values, so C is exactly B rounded to bfloat16: the vector conversion of
// full panels (tb false: rows; tb true: the 32-value transposed blocks) and the scalar one of edges
// against bf16_round, on halfway cases, large and tiny values and signed zeros (no infinity or NaN:
// the zeros of A would multiply them into NaNs).
TEST_CASE("bf16 gemm rounds every operand path to nearest even as bf16_round does", "[gemm][bf16]") {
  if (refused_here()) return;
  std::vector<float> specials = {1.0f + std::ldexp(1.f, -8),           // halfway, even below: rounds down
                                 1.0f + 3 * std::ldexp(1.f, -8),       // halfway, odd below: rounds up
                                 1.0f + std::ldexp(1.f, -8) + std::ldexp(1.f, -20),  // above halfway
                                 -2.5f, 3.0e38f, -3.3e38f, 1e-30f, -3e-35f, 0.f, -0.f};
  for (bool tb : {false, true})
    for (int64_t N : {int64_t(96), int64_t(37)}) {
      const int64_t K = 64;  // a full 32-value block of pairs for the transposed path, and edges
      Context c(1, 3);
      c.set_gemm_precision(GemmPrecision::BF16);
      Tensor B = c.uniform({tb ? N : K, tb ? K : N}, -3, 3);
      float* pb = B.data<float>();
      for (int64_t n = 0; n < N; ++n)
        for (int64_t k = 0; k < K; ++k)
          if ((n + k) % 3 == 0) pb[tb ? n * K + k : k * N + n] = specials[(n * 7 + k) % specials.size()];
      for (int64_t k = 0; k < K; ++k) {  // row m = 0 of A picks row k of op(B)
        std::vector<float> a(static_cast<size_t>(8 * K), 0.f);
        a[static_cast<size_t>(k)] = 1.f;
        std::vector<float> C(static_cast<size_t>(8 * N), -1.f);
        gemm<float>(c, false, tb, 8, N, K, 1.f, a.data(), K, pb, tb ? K : N, 0.f, C.data(), N);
        for (int64_t n = 0; n < N; ++n) {
          const float want = bf16_value(tb ? pb[n * K + k] : pb[k * N + n]);
          INFO("tb " << tb << " N " << N << " k " << k << " n " << n << " value " << (tb ? pb[n * K + k] : pb[k * N + n]));
          CHECK(C[n] == want);
        }
      }
    }
}

TEST_CASE("bf16 gemm with a pre-packed A and in row blocks equals the unpacked product bit for bit", "[gemm][bf16]") {
  if (refused_here()) return;
  const Case cases[] = {{64, 96, 576, 0.f}, {40, 300, 1025, 1.f}, {16, 50, 9, 0.5f}};
  Context c(1, 11);
  c.set_gemm_precision(GemmPrecision::BF16);
  for (const Case& q : cases)
    for (int ta = 0; ta < 2; ++ta) {
      const int64_t ldc = q.N + 5, ldb = q.N + 2;
      const Tensor A = c.uniform(ta ? Shape{q.K, q.M} : Shape{q.M, q.K}, -1, 1);
      const Tensor Bm = c.uniform({q.K, ldb}, -1, 1);
      const Tensor C0 = c.uniform({q.M, ldc}, -1, 1);
      Tensor want = C0.clone(), got = C0.clone(), rows = C0.clone();
      gemm<float>(c, ta, false, q.M, q.N, q.K, 1.f, A.data<float>(), A.size(1), Bm.data<float>(), ldb, q.beta,
                  want.data<float>(), ldc);
      std::vector<float> storage(static_cast<size_t>(PackedGemmA::floats(q.M, q.K)), -7.f);
      const PackedGemmA pa(ta, q.M, q.K, A.data<float>(), A.size(1), storage.data(), GemmPrecision::BF16);
      gemm_serial_packed_a(pa, q.N, Bm.data<float>(), ldb, q.beta, got.data<float>(), ldc);
      for (int64_t m0 = 0; m0 < q.M; m0 += 8)
        gemm_serial_packed_a_rows(pa, m0, std::min<int64_t>(8, q.M - m0), q.N, Bm.data<float>(), ldb, q.beta,
                                  rows.data<float>(), ldc);
      INFO("M " << q.M << " N " << q.N << " K " << q.K << " ta " << ta);
      CHECK(std::memcmp(want.raw_data(), got.raw_data(), want.numel() * sizeof(float)) == 0);
      CHECK(std::memcmp(want.raw_data(), rows.raw_data(), want.numel() * sizeof(float)) == 0);
    }
}

// A conv's forward and backward in bf16 precision: the same values on 1 and 2 threads (bit for
// bit), within bfloat16's rounding of the float32 results, and not equal to them (bf16 ran).
TEST_CASE("conv2d forward and backward in bf16 precision are thread-count independent and near float32", "[conv2d][bf16]") {
  if (refused_here()) return;
  Context init(1, 21);
  const Tensor x = init.uniform({2, 16, 20, 20}, -1, 1), w = init.uniform({32, 16, 3, 3}, -0.2, 0.2);
  const Tensor gy = init.uniform({2, 32, 20, 20}, -1, 1);
  Conv2dParams p;
  p.padding = {1, 1};
  auto run = [&](int threads, GemmPrecision prec) {
    Context c(threads, 1);
    c.set_gemm_precision(prec);
    std::vector<Tensor> out;
    out.push_back(kernels::conv2d(c, x, w, Tensor(), p));
    const kernels::Conv2dGrads g = kernels::conv2d_backward(c, x, w, gy, p, true, true, false);
    out.push_back(g.x);
    out.push_back(g.w);
    return out;
  };
  const auto one = run(1, GemmPrecision::BF16), two = run(2, GemmPrecision::BF16), f32 = run(2, GemmPrecision::F32);
  for (size_t i = 0; i < one.size(); ++i) {
    INFO("output " << i << " (0 y, 1 gx, 2 gw)");
    CHECK(std::memcmp(one[i].raw_data(), two[i].raw_data(), one[i].numel() * sizeof(float)) == 0);
    double worst = 0, scale = 0;
    for (int64_t j = 0; j < one[i].numel(); ++j) {
      worst = std::max(worst, std::abs(double(one[i].data<float>()[j]) - f32[i].data<float>()[j]));
      scale = std::max(scale, std::abs(double(f32[i].data<float>()[j])));
    }
    CHECK(worst < 2e-2 * scale);  // a few 2^-9 relative errors summed with random signs
    CHECK(worst > 1e-6 * scale);
  }
}

// The refusal: ctest runs this case once more with AEROLITE_CPU_NO_BF16=1 (a CPU without the
// instructions, as far as the library can tell).
TEST_CASE("bf16 precision is refused with the missing CPU feature named", "[gemm][bf16][refusal]") {
  const char* no = std::getenv("AEROLITE_CPU_NO_BF16");
  Context c(1, 1);
  if (no && std::string(no) == "1") {
    CHECK_FALSE(gemm_bf16_available());
    CHECK_THROWS_WITH(c.set_gemm_precision(GemmPrecision::BF16), Contains("AVX512_BF16") && Contains("precision=fp32"));
    CHECK(c.gemm_precision() == GemmPrecision::F32);
  } else if (!cpu_bf16()) {
    CHECK_THROWS_WITH(c.set_gemm_precision(GemmPrecision::BF16), Contains("AVX512_BF16"));
  } else {
    c.set_gemm_precision(GemmPrecision::BF16);
    CHECK(c.gemm_precision() == GemmPrecision::BF16);
  }
}
