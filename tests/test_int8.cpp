// The int8 inference path: every int8 GEMM kernel against the reference bit for bit, the int8 conv
// against the float conv of the same quantized values, quantization of activations and weights.
#include <catch2/catch.hpp>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <random>
#include <set>
#include <string>
#include <unistd.h>
#include <vector>

#include "aerolite/calibrate.h"
#include "aerolite/infer_model.h"
#include "aerolite/quant.h"
#include "model_util.h"
#include "nn/gemm_int8.h"
#include "nn/kernels.h"
#include "nn/safetensors.h"
#include "test_util.h"

using namespace nn;

namespace {

std::vector<Int8Kernel> available_kernels() {
  std::vector<Int8Kernel> ks;
  for (Int8Kernel k : {Int8Kernel::Vnni, Int8Kernel::Avx2, Int8Kernel::Portable})
    if (int8_kernel_available(k)) ks.push_back(k);
  return ks;
}

struct GemmCase {
  int64_t M, N, K;
};

// A (M,K) s8 and B (K,N) u8 with leading dimensions larger than the rows (lda K+3, ldb N+5).
struct GemmData {
  int64_t M, N, K, lda, ldb;
  std::vector<int8_t> A;
  std::vector<uint8_t> B;
};

GemmData random_gemm(const GemmCase& c, std::mt19937& rng, int a_lo = -128, int a_hi = 127, int b_lo = 0,
                     int b_hi = 255) {
  GemmData d{c.M, c.N, c.K, c.K + 3, c.N + 5, {}, {}};
  std::uniform_int_distribution<int> da(a_lo, a_hi), db(b_lo, b_hi);
  d.A.resize(static_cast<size_t>(d.M * d.lda));
  d.B.resize(static_cast<size_t>(d.K * d.ldb));
  for (auto& v : d.A) v = static_cast<int8_t>(da(rng));
  for (auto& v : d.B) v = static_cast<uint8_t>(db(rng));
  return d;
}

std::vector<int32_t> reference(const GemmData& d) {
  std::vector<int32_t> C(static_cast<size_t>(d.M * d.N));
  gemm_s8u8_reference(d.M, d.N, d.K, d.A.data(), d.lda, d.B.data(), d.ldb, C.data(), d.N);
  return C;
}

// C (M, N + 2): the packed product into a wider C, with the two extra columns checked untouched.
std::vector<int32_t> packed(const GemmData& d, Int8Kernel k, int64_t m0 = 0, int64_t mr = -1) {
  if (mr < 0) mr = d.M - m0;
  const PackedS8A A(d.M, d.K, d.A.data(), d.lda, k);
  const int64_t ldc = d.N + 2;
  std::vector<int32_t> C(static_cast<size_t>(d.M * ldc), -7);
  gemm_s8u8_packed_rows(A, m0, mr, d.N, d.B.data(), d.ldb, C.data() + m0 * ldc, ldc);
  std::vector<int32_t> out;
  for (int64_t m = m0; m < m0 + mr; ++m) {
    for (int64_t n = 0; n < d.N; ++n) out.push_back(C[static_cast<size_t>(m * ldc + n)]);
    for (int64_t n = d.N; n < ldc; ++n) REQUIRE(C[static_cast<size_t>(m * ldc + n)] == -7);
  }
  return out;
}

std::vector<int32_t> rows_of(const std::vector<int32_t>& C, int64_t N, int64_t m0, int64_t mr) {
  return std::vector<int32_t>(C.begin() + m0 * N, C.begin() + (m0 + mr) * N);
}

}  // namespace

TEST_CASE("int8 GEMM: every kernel equals the reference bit for bit on odd shapes", "[int8][gemm]") {
  std::mt19937 rng(20);
  // edge tiles (M, N not multiples of 8 and 48), K not a multiple of 4, K past one packed block
  // (1024) and N past one (960)
  const std::vector<GemmCase> cases = {{1, 1, 1},     {7, 5, 3},      {8, 48, 4},    {9, 49, 5},
                                       {17, 47, 13},  {32, 100, 27},  {33, 97, 108}, {64, 961, 37},
                                       {24, 50, 1025}, {40, 96, 2051}, {3, 2, 4099}};
  INFO("kernels on this CPU: " << available_kernels().size());
  for (const GemmCase& c : cases) {
    const GemmData d = random_gemm(c, rng);
    const std::vector<int32_t> ref = reference(d);
    for (Int8Kernel k : available_kernels()) {
      INFO(int8_kernel_name(k) << " M " << c.M << " N " << c.N << " K " << c.K);
      CHECK(packed(d, k) == ref);
    }
  }
}

TEST_CASE("int8 GEMM: extreme values do not saturate in any kernel", "[int8][gemm]") {
  // 255 x -128 and 255 x 127 in every product: vpmaddubsw's int16 pair sums would saturate here
  std::mt19937 rng(21);
  for (int a : {-128, 127}) {
    const GemmData d = random_gemm({16, 53, 4611}, rng, a, a, 255, 255);
    const std::vector<int32_t> ref = reference(d);
    REQUIRE(ref[0] == a * 255 * 4611);
    for (Int8Kernel k : available_kernels()) {
      INFO(int8_kernel_name(k) << " a " << a);
      CHECK(packed(d, k) == ref);
    }
  }
  // mixed signs of the extremes next to each other (the pairs vpmaddubsw would add)
  const GemmData d = random_gemm({9, 50, 1031}, rng, -128, 127, 254, 255);
  for (Int8Kernel k : available_kernels()) CHECK(packed(d, k) == reference(d));
}

TEST_CASE("int8 GEMM: row blocks equal the rows of the whole product", "[int8][gemm]") {
  std::mt19937 rng(22);
  const GemmData d = random_gemm({37, 61, 75}, rng);
  const std::vector<int32_t> ref = reference(d);
  for (Int8Kernel k : available_kernels())
    for (int64_t m0 : {0, 8, 16, 32}) {
      const int64_t mr = std::min<int64_t>(13, d.M - m0);
      INFO(int8_kernel_name(k) << " rows " << m0 << " + " << mr);
      CHECK(packed(d, k, m0, mr) == rows_of(ref, d.N, m0, mr));
    }
}

TEST_CASE("int8 GEMM: row sums and the checks name the shape", "[int8][gemm]") {
  std::mt19937 rng(23);
  const GemmData d = random_gemm({5, 1, 9}, rng);
  const PackedS8A A(d.M, d.K, d.A.data(), d.lda, Int8Kernel::Portable);
  for (int64_t m = 0; m < d.M; ++m) {
    int32_t s = 0;
    for (int64_t k = 0; k < d.K; ++k) s += d.A[static_cast<size_t>(m * d.lda + k)];
    CHECK(A.row_sums()[static_cast<size_t>(m)] == s);
  }
  std::vector<int32_t> C(5);
  CHECK_THROWS_WITH(gemm_s8u8_packed_rows(A, 3, 2, 1, d.B.data(), d.ldb, C.data(), 1),
                    Catch::Matchers::Contains("rows [3, 5) of 5"));
  std::vector<int8_t> big(static_cast<size_t>(kInt8GemmMaxK + 1));
  CHECK_THROWS_WITH(PackedS8A(1, kInt8GemmMaxK + 1, big.data(), kInt8GemmMaxK + 1),
                    Catch::Matchers::Contains("(1, 65537) weights"));
}

namespace {

Tensor random_tensor(const Shape& s, std::mt19937& rng, double lo, double hi) {
  std::uniform_real_distribution<double> d(lo, hi);
  std::vector<double> v(static_cast<size_t>(shape_numel(s)));
  for (auto& x : v) x = d(rng);
  return Tensor::from_data(s, v).to(DType::F32);
}

double silu(double v) { return v / (1 + std::exp(-v)); }

struct ConvCase {
  Shape x, w;
  int64_t stride, pad;
};

// The exact result of the int8 conv before rounding: per output, S = sum (qx - zero) * qw in int64
// over the quantized values (zero padding is qx = zero) and v = S * s + bias, with s the float
// scale x_scale * w_scale[o] the kernel uses; also |S * s| for the rounding bound.
struct ExactConv {
  std::vector<double> v, mag;
};
ExactConv exact_int8_conv(const Tensor& x, const std::vector<uint8_t>& qx, const Tensor& q, const std::vector<float>& ws,
                          const Tensor& bias, kernels::Int8Quant xq, const ConvCase& c, const Shape& ys) {
  const int64_t B = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3), OC = ys[1], OH = ys[2], OW = ys[3];
  const int64_t KH = c.w[2], KW = c.w[3];
  const std::vector<double> qw = q.to_vector(), bv = bias.to_vector();
  ExactConv e;
  for (int64_t b = 0; b < B; ++b)
    for (int64_t o = 0; o < OC; ++o)
      for (int64_t oh = 0; oh < OH; ++oh)
        for (int64_t ow = 0; ow < OW; ++ow) {
          int64_t S = 0;
          for (int64_t ci = 0; ci < C; ++ci)
            for (int64_t kh = 0; kh < KH; ++kh)
              for (int64_t kw = 0; kw < KW; ++kw) {
                const int64_t ih = oh * c.stride - c.pad + kh, iw = ow * c.stride - c.pad + kw;
                const int64_t qv = ih >= 0 && ih < H && iw >= 0 && iw < W
                                       ? qx[static_cast<size_t>(((b * C + ci) * H + ih) * W + iw)]
                                       : xq.zero;
                S += (qv - xq.zero) * static_cast<int64_t>(qw[static_cast<size_t>(((o * C + ci) * KH + kh) * KW + kw)]);
              }
          const double s = static_cast<double>(xq.scale * ws[static_cast<size_t>(o)]);
          e.v.push_back(static_cast<double>(S) * s + bv[static_cast<size_t>(o)]);
          e.mag.push_back(std::abs(static_cast<double>(S) * s));
        }
  return e;
}

}  // namespace

TEST_CASE("int8 conv: equals the exact integer conv to float rounding on odd shapes", "[int8][conv]") {
  std::mt19937 rng(24);
  // 3x3 s2 p1 with edge tiles, 1x1 direct, the stem's 6x6 s2 p2 on 3 channels, K past a GEMM block;
  // wide stride-2 rows (the 16-byte strided im2col copies and their tails: 40 and 35 outputs per row)
  const std::vector<ConvCase> cases = {{{2, 5, 11, 9}, {7, 5, 3, 3}, 2, 1},
                                       {{1, 13, 10, 10}, {17, 13, 1, 1}, 1, 0},
                                       {{1, 3, 20, 18}, {9, 3, 6, 6}, 2, 2},
                                       {{1, 130, 6, 7}, {12, 130, 3, 3}, 1, 1},
                                       {{1, 3, 12, 80}, {5, 3, 6, 6}, 2, 2},
                                       {{1, 4, 9, 70}, {6, 4, 3, 3}, 2, 1}};
  Context ctx(2);
  for (const ConvCase& c : cases) {
    const Tensor x = random_tensor(c.x, rng, -0.279, 2.0), wf = random_tensor(c.w, rng, -0.5, 0.5);
    const Tensor bias = random_tensor({c.w[0]}, rng, -1, 1);
    Tensor q, ws;
    kernels::Int8ConvWeights::quantize(wf, &q, &ws);
    const kernels::Int8ConvWeights w(q, ws);
    const kernels::Int8Quant xq = kernels::int8_quant_of_range(-0.279, 2.0);
    std::vector<uint8_t> qx(static_cast<size_t>(x.numel()));
    kernels::quantize_u8(ctx, x.data<float>(), x.numel(), xq, qx.data());
    Conv2dParams p;
    p.stride = {c.stride, c.stride}, p.padding = {c.pad, c.pad};
    for (kernels::ConvEpilogue ep : {kernels::ConvEpilogue::None, kernels::ConvEpilogue::SiLU}) {
      const Tensor y = kernels::conv2d_int8(ctx, x, w, bias, xq, p, ep);
      const ExactConv e = exact_int8_conv(x, qx, q, w.scales(), bias, xq, c, y.shape());
      const std::vector<double> yv = y.to_vector();
      REQUIRE(yv.size() == e.v.size());
      int bad = 0;
      for (size_t i = 0; i < yv.size(); ++i) {
        // float(S), the multiply and the add each round once (2^-24 relative: 2 |S s| + |v|, fused or
        // not); SiLU's float kernel adds 2.4e-7 relative
        const bool act = ep == kernels::ConvEpilogue::SiLU;
        const double want = act ? silu(e.v[i]) : e.v[i];
        const double bound = 1.1 * std::ldexp(2 * e.mag[i] + std::abs(e.v[i]), -24) * (act ? 1.1 : 1.0) +
                             (act ? 2.5e-7 * std::abs(want) : 0.0);
        bad += std::abs(yv[i] - want) > bound;
      }
      INFO("x " << shape_str(c.x) << " w " << shape_str(c.w) << " silu " << (ep == kernels::ConvEpilogue::SiLU));
      CHECK(bad == 0);
    }
  }
}

// deform_conv2d's int8 GEMM (aerolite-quantize --int8-deform): with whole-pixel offsets and
// power-of-two masks every bilinear sample is exactly mask * pixel (or 0 off the image), so the
// quantized columns, and with them the int32 sums, are known exactly. Channel counts that leave a
// partial group of the four-channel sampling (5, 13), several column tiles (a 100 x 100 input: 2,500
// positions against tiles of 528, and enough work to split over threads), several small images in
// one block, no mask (DCNv1), 1 and 2 threads. The samples are quantized by kernels::quantize_u8,
// the library's own rounding.
TEST_CASE("int8 deformable conv: the quantized samples times the int8 weights, to float rounding", "[int8][conv]") {
  struct DCase {
    Shape x;
    int64_t OC;
    bool masked;
  };
  const std::vector<DCase> cases = {{{1, 5, 50, 50}, 7, true},
                                    {{1, 13, 100, 100}, 32, true},
                                    {{3, 13, 9, 9}, 17, true},
                                    {{2, 13, 21, 17}, 9, false}};
  std::mt19937 rng(26);
  for (const DCase& c : cases)
    for (int threads : {1, 2}) {
      Context ctx(threads);
      const int64_t B = c.x[0], C = c.x[1], H = c.x[2], W = c.x[3], OH = (H - 1) / 2 + 1, OW = (W - 1) / 2 + 1;
      const Tensor x = random_tensor(c.x, rng, -0.279, 2.0), wf = random_tensor({c.OC, C, 3, 3}, rng, -0.5, 0.5);
      const Tensor bias = random_tensor({c.OC}, rng, -1, 1);
      std::vector<double> offv(static_cast<size_t>(B * 18 * OH * OW)), maskv(static_cast<size_t>(B * 9 * OH * OW));
      std::uniform_int_distribution<int> doff(-3, 3), dmask(0, 3);
      for (auto& v : offv) v = doff(rng);
      for (auto& v : maskv) v = std::ldexp(1.0, -dmask(rng));  // 1, 1/2, 1/4, 1/8
      const Tensor off = Tensor::from_data({B, 18, OH, OW}, offv).to(DType::F32);
      const Tensor mask = c.masked ? Tensor::from_data({B, 9, OH, OW}, maskv).to(DType::F32) : Tensor();
      Tensor q, ws;
      kernels::Int8ConvWeights::quantize(wf, &q, &ws);
      const kernels::Int8ConvWeights w(q, ws);
      const kernels::Int8Quant xq = kernels::int8_quant_of_range(-0.279, 2.0);
      kernels::ConvFusion f;
      f.int8 = &w, f.int8_input = xq;
      DeformConv2dParams p;
      p.stride = {2, 2}, p.padding = {1, 1};
      const std::vector<double> y =
          kernels::deform_conv2d(ctx, x, off, mask, w.dequantized(), bias, p, kernels::ConvEpilogue::SiLU, f).to_vector();
      // the reference: the samples (B, C, 9, N), exact, quantized by the library's quantize_u8
      const int64_t N = OH * OW;
      const std::vector<double> xv = x.to_vector(), qw = q.to_vector(), bv = bias.to_vector();
      std::vector<float> samples(static_cast<size_t>(B * C * 9 * N));
      for (int64_t b = 0; b < B; ++b)
        for (int64_t ci = 0; ci < C; ++ci)
          for (int64_t k = 0; k < 9; ++k)
            for (int64_t pos = 0; pos < N; ++pos) {
              const int64_t oh = pos / OW, ow = pos % OW;
              const int64_t iy = oh * 2 - 1 + k / 3 + static_cast<int64_t>(offv[static_cast<size_t>((b * 18 + 2 * k) * N + pos)]);
              const int64_t ix = ow * 2 - 1 + k % 3 + static_cast<int64_t>(offv[static_cast<size_t>((b * 18 + 2 * k + 1) * N + pos)]);
              const float m = c.masked ? static_cast<float>(maskv[static_cast<size_t>((b * 9 + k) * N + pos)]) : 1.f;
              samples[static_cast<size_t>(((b * C + ci) * 9 + k) * N + pos)] =
                  iy >= 0 && iy < H && ix >= 0 && ix < W
                      ? m * static_cast<float>(xv[static_cast<size_t>(((b * C + ci) * H + iy) * W + ix)])
                      : 0.f;
            }
      std::vector<uint8_t> qs(samples.size());
      kernels::quantize_u8(ctx, samples.data(), static_cast<int64_t>(samples.size()), xq, qs.data());
      int bad = 0;
      for (int64_t b = 0; b < B; ++b)
        for (int64_t o = 0; o < c.OC; ++o)
          for (int64_t oh = 0; oh < OH; ++oh)
            for (int64_t ow = 0; ow < OW; ++ow) {
              int64_t S = 0;
              const int64_t pos = oh * OW + ow;
              for (int64_t ci = 0; ci < C; ++ci)
                for (int64_t k = 0; k < 9; ++k)
                  S += (static_cast<int64_t>(qs[static_cast<size_t>(((b * C + ci) * 9 + k) * N + pos)]) - xq.zero) *
                       static_cast<int64_t>(qw[static_cast<size_t>((o * C + ci) * 9 + k)]);
              const double sc = static_cast<double>(xq.scale * w.scales()[static_cast<size_t>(o)]);
              const double v = static_cast<double>(S) * sc + bv[static_cast<size_t>(o)], want = silu(v);
              const double bound = 1.1 * std::ldexp(2 * std::abs(S * sc) + std::abs(v), -24) * 1.1 + 2.5e-7 * std::abs(want);
              bad += std::abs(y[static_cast<size_t>(((b * c.OC + o) * OH + oh) * OW + ow)] - want) > bound;
            }
      INFO("x " << shape_str(c.x) << " OC " << c.OC << (c.masked ? "" : " no mask") << ", threads " << threads);
      CHECK(bad == 0);
    }
}

TEST_CASE("int8 conv: every kernel and thread count gives the same output bit for bit", "[int8][conv]") {
  std::mt19937 rng(25);
  const Tensor x = random_tensor({2, 19, 13, 15}, rng, -0.279, 3.0), wf = random_tensor({21, 19, 3, 3}, rng, -1, 1);
  const Tensor bias = random_tensor({21}, rng, -1, 1), res = random_tensor({2, 21, 13, 15}, rng, -1, 1);
  Tensor q, ws;
  kernels::Int8ConvWeights::quantize(wf, &q, &ws);
  const kernels::Int8Quant xq = kernels::int8_quant_of_range(-0.279, 3.0);
  Conv2dParams p;
  p.padding = {1, 1};
  const kernels::Int8ConvWeights w0(q, ws, Int8Kernel::Portable);
  Context one(1);
  const std::vector<double> ref = kernels::conv2d_int8(one, x, w0, bias, xq, p, kernels::ConvEpilogue::SiLU, &res).to_vector();
  for (Int8Kernel k : available_kernels())
    for (int threads : {1, 2}) {
      const kernels::Int8ConvWeights w(q, ws, k);
      Context ctx(threads);
      INFO(int8_kernel_name(k) << " threads " << threads);
      CHECK(kernels::conv2d_int8(ctx, x, w, bias, xq, p, kernels::ConvEpilogue::SiLU, &res).to_vector() == ref);
    }
}

TEST_CASE("int8 quantization: zero is exact and the range ends map to 0 and 255", "[int8][quant]") {
  const kernels::Int8Quant q = kernels::int8_quant_of_range(-0.279, 6.0);
  CHECK(q.scale == Approx(6.279 / 255).epsilon(1e-6));
  CHECK(q.zero == 11);  // round(0.279 / (6.279 / 255))
  const std::vector<float> x = {0.f, -0.279f, 6.f, -5.f, 100.f, std::nanf(""), q.scale * 0.51f, q.scale * 0.49f};
  std::vector<uint8_t> out(x.size());
  Context ctx(1);
  kernels::quantize_u8(ctx, x.data(), static_cast<int64_t>(x.size()), q, out.data());
  CHECK(out == std::vector<uint8_t>{11, 0, 255, 0, 255, 0, 12, 11});
  const kernels::Int8Quant img = kernels::int8_quant_of_range(0.0, 1.0);  // images: u8 / 255 exactly
  CHECK(img.zero == 0);
  CHECK(img.scale == Approx(1.0 / 255).epsilon(1e-7));
  // weights: per channel max |w| / 127, the largest maps to +-127
  Tensor q8, s8;
  kernels::Int8ConvWeights::quantize(Tensor::from_data({2, 1, 1, 2}, std::vector<float>{0.5f, -1.27f, 0.f, 0.f}), &q8, &s8);
  CHECK(q8.to_vector() == std::vector<double>{50, -127, 0, 0});
  CHECK(s8.to_vector()[1] == 1.0);  // an all-zero channel keeps scale 1
  CHECK_THROWS_WITH(kernels::Int8ConvWeights(Tensor::from_data({1, 1, 1, 1}, std::vector<float>{0.5f}), s8.slice(0, 0, 1)),
                    Catch::Matchers::Contains("is not an integer in [-127, 127]"));
}

TEST_CASE("int8 safetensors: I8 tensors round trip and other values are refused by name", "[int8][safetensors]") {
  const std::string path = "/tmp/aerolite-test-int8-" + std::to_string(::getpid()) + ".safetensors";
  const Tensor q = Tensor::from_data({2, 3}, std::vector<float>{-128, -1, 0, 1, 64, 127});
  const Tensor s = Tensor::from_data({2}, std::vector<float>{0.25f, 0.125f});
  save_safetensors(path, {{"a.q", q}, {"a.scale", s}}, {}, StoreType::F32, {{"a.q", StoreType::I8}});
  const TensorFile f = load_safetensors(path);
  CHECK(f.get("a.q").to_vector() == q.to_vector());
  CHECK(f.get("a.scale").to_vector() == s.to_vector());
  std::ifstream raw(path, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(raw)), std::istreambuf_iterator<char>());
  CHECK(bytes.find("\"a.q\":{\"dtype\":\"I8\"") != std::string::npos);  // one byte per value in the file
  CHECK(bytes.size() % 8 == (6 + 8) % 8);  // 8-byte length, padded header, 6 bytes of I8 and 8 of F32 data
  const Tensor bad = Tensor::from_data({2}, std::vector<float>{3, 0.5f});
  CHECK_THROWS_WITH(save_safetensors(path, {{"b.q", bad}}, {}, StoreType::I8),
                    Catch::Matchers::Contains("tensor 'b.q' stored as I8 holds 0.5") && Catch::Matchers::Contains(path));
  std::filesystem::remove(path);
}

// ---- the int8 model ------------------------------------------------------------------------------

namespace {

aerolite::ModelConfig int8_test_config() {
  aerolite::ModelConfig c;
  c.width_multiple = 0.25;  // 16-256 channels: real per-channel and per-tensor ranges, still fast
  c.imgsz = 64;
  return c;
}

// Smooth random images (a few random gradients and blobs), closer to photographs than noise.
Tensor smooth_image(std::mt19937& rng, int64_t S) {
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<double> v(static_cast<size_t>(3 * S * S));
  for (int c = 0; c < 3; ++c) {
    const double a = u(rng), b = u(rng), cx = u(rng) * S, cy = u(rng) * S, r = (0.1 + 0.3 * u(rng)) * S;
    for (int64_t y = 0; y < S; ++y)
      for (int64_t x = 0; x < S; ++x) {
        const double blob = std::exp(-((x - cx) * (x - cx) + (y - cy) * (y - cy)) / (2 * r * r));
        v[static_cast<size_t>((c * S + y) * S + x)] =
            std::min(1.0, std::max(0.0, 0.3 * a + 0.3 * b * x / S + 0.4 * blob + 0.05 * (u(rng) - 0.5)));
      }
  }
  return Tensor::from_data({1, 3, S, S}, v).to(DType::F32);
}

// ||a - b|| / ||b - the channel means of b|| over a (B,C,H,W) output: the error relative to the
// output's variation over the image (the detection biases alone, constant per channel, would
// otherwise make any error look small).
double relative_rms(const Tensor& a, const Tensor& b) {
  const std::vector<double> x = a.to_vector(), y = b.to_vector();
  const int64_t B = b.size(0), C = b.size(1), P = b.size(2) * b.size(3);
  double num = 0, den = 0;
  for (int64_t c = 0; c < C; ++c) {
    double mean = 0;
    for (int64_t n = 0; n < B; ++n)
      for (int64_t i = 0; i < P; ++i) mean += y[static_cast<size_t>((n * C + c) * P + i)];
    mean /= static_cast<double>(B * P);
    for (int64_t n = 0; n < B; ++n)
      for (int64_t i = 0; i < P; ++i) {
        const size_t at = static_cast<size_t>((n * C + c) * P + i);
        num += (x[at] - y[at]) * (x[at] - y[at]), den += (y[at] - mean) * (y[at] - mean);
      }
  }
  return std::sqrt(num / den);
}

struct Int8Fixture {
  aerolite::Graph g = aerolite::build_graph(int8_test_config());
  nn::Context ctx{2};
  aerolite::Weights w;
  std::shared_ptr<const aerolite::QuantTable> table;
  std::vector<Tensor> calib;
  explicit Int8Fixture(bool shipped = false) {
    nn::Context init(1, 31);
    if (shipped) {
      const aerolite::ModelFile mf =
          aerolite::load_model_file(std::string(AEROLITE_SOURCE_DIR) + "/models/weights/aerolite-mdnet-synth192.fp16.safetensors");
      g = mf.graph, w = mf.weights;
    } else {
      w = testutil::lively_weights(g, init);
    }
    std::mt19937 rng(32);
    for (int i = 0; i < 6; ++i) calib.push_back(smooth_image(rng, 64));
    const aerolite::InferModel fm(g, w);
    aerolite::CalibOptions co;
    co.method = aerolite::CalibMethod::MinMax;
    co.int8_deform = true;  // the deformable convs' int8 GEMMs and offset convs too (aerolite-quantize --int8-deform)
    table = std::make_shared<const aerolite::QuantTable>(
        aerolite::calibrate(fm, [&](int i) { return calib[static_cast<size_t>(i)]; }, 6, co, 2));
  }
  aerolite::InferModel int8_model(Int8Kernel k = Int8Kernel::Auto) const {
    aerolite::InferOptions o;
    o.int8 = table;
    o.int8_kernel = k;
    return aerolite::InferModel(g, w, o);
  }
};

}  // namespace

// The shipped model (its trained weights and BatchNorms) at 64x64, min-max calibration on six smooth
// images, a seventh as input. The bound: each output's RMS error within 15 % of its variation over
// the image (relative_rms; measured 1.9-9.0 %) and its largest error within 8 % of its largest value
// (measured 0.7-4.1 %); the int8 path really ran (every candidate conv on it, the deformable convs'
// GEMMs and their offset convs included, outputs not float's).
TEST_CASE("int8 model: whole model within the stated bound of float32 of the same weights", "[int8][model]") {
  Int8Fixture f(true);
  const aerolite::InferModel fm(f.g, f.w), qm = f.int8_model();
  CHECK(qm.int8_convs() == static_cast<int>(fm.int8_candidates().size()));
  CHECK(qm.int8_convs() == 74);  // 66 convs + the 4 deformable convs of the default model and their offset convs
  CHECK(f.table->count("backbone.down1.offset.weight"));
  // without int8_deform (aerolite-quantize's default) the deformable convs stay float
  const aerolite::QuantTable plain = aerolite::calibrate(fm, [&](int i) { return f.calib[static_cast<size_t>(i)]; }, 1, {}, 2);
  CHECK(plain.size() == 66);
  CHECK_FALSE(plain.count("backbone.down1.weight"));
  CHECK_FALSE(plain.count("backbone.down1.offset.weight"));
  CHECK(f.table->count("backbone.down1.weight"));
  std::mt19937 rng(33);
  const Tensor x = smooth_image(rng, 64);  // not one of the calibration images
  const auto a = qm.run(f.ctx, x), b = fm.run(f.ctx, x);
  REQUIRE(a.size() == 4);
  for (size_t i = 0; i < a.size(); ++i) {
    const double rms = relative_rms(a[i], b[i]);
    INFO(f.g.output_names[i] << " relative rms " << rms << " max rel " << testutil::rel_error(a[i], b[i]));
    CHECK(rms < 0.15);
    CHECK(rms > 0);
    CHECK(testutil::rel_error(a[i], b[i]) < 0.08);
  }
}

TEST_CASE("int8 model: every int8 kernel and thread count gives the same outputs bit for bit", "[int8][model]") {
  Int8Fixture f;
  std::mt19937 rng(34);
  const Tensor x = smooth_image(rng, 64);
  nn::Context one(1);
  const auto ref = f.int8_model(Int8Kernel::Portable).run(one, x);
  for (Int8Kernel k : available_kernels())
    for (int threads : {1, 2}) {
      nn::Context ctx(threads);
      const auto out = f.int8_model(k).run(ctx, x);
      for (size_t i = 0; i < out.size(); ++i) {
        INFO(int8_kernel_name(k) << " threads " << threads << " " << f.g.output_names[i]);
        CHECK(out[i].to_vector() == ref[i].to_vector());
      }
    }
}

TEST_CASE("int8 model file: the saved model runs as the one in memory and errors name the tensor", "[int8][model]") {
  Int8Fixture f;
  const std::string path = "/tmp/aerolite-test-int8-model-" + std::to_string(::getpid()) + ".int8.safetensors";
  aerolite::save_int8_model(path, f.g, f.w, *f.table, "{\"method\":\"minmax\"}");
  const aerolite::ModelFile mf = aerolite::load_model_file(path);
  REQUIRE(mf.int8());
  CHECK(mf.quant_summary == "{\"method\":\"minmax\"}");
  CHECK(mf.quant->size() == f.table->size());
  std::mt19937 rng(35);
  const Tensor x = smooth_image(rng, 64);
  const auto a = aerolite::make_infer_model(mf).run(f.ctx, x), b = f.int8_model().run(f.ctx, x);
  for (size_t i = 0; i < a.size(); ++i) CHECK(a[i].to_vector() == b[i].to_vector());
  // the quantized convs' float weights and folded BatchNorms are not in the file, their int8 weights are
  TensorFile tf = load_safetensors(path);
  const std::string conv = f.table->begin()->first, first = "quant." + conv;
  CHECK_FALSE(tf.has(conv));
  CHECK(tf.has(first));
  const std::string fpath = path + ".f32.safetensors";
  aerolite::save_weights(fpath, f.g, f.w);
  CHECK(std::filesystem::file_size(path) < std::filesystem::file_size(fpath));
  // a missing table tensor is named
  tf.tensors.erase(first + ".input");
  save_safetensors(path, tf.tensors, tf.metadata, StoreType::F32);
  CHECK_THROWS_WITH(aerolite::load_model_file(path), Catch::Matchers::Contains(first + ".input\" is missing") &&
                                                         Catch::Matchers::Contains(path));
  std::filesystem::remove(path);
  std::filesystem::remove(fpath);
}

TEST_CASE("int8 calibration: percentile ranges lie within the min-max ranges and hold zero", "[int8][quant]") {
  Int8Fixture f;  // its table: min-max over the calibration images
  const aerolite::InferModel fm(f.g, f.w);
  aerolite::CalibOptions co;
  co.method = aerolite::CalibMethod::Percentile;
  co.percentile = 99.9;
  co.int8_deform = true;
  const aerolite::QuantTable pct =
      aerolite::calibrate(fm, [&](int i) { return f.calib[static_cast<size_t>(i)]; }, 6, co, 2);
  REQUIRE(pct.size() == f.table->size());
  int narrower = 0;
  for (const auto& [name, q] : pct) {
    const kernels::Int8Quant mm = f.table->at(name).input;
    INFO(name);
    // the represented range [-zero * scale, (255 - zero) * scale], to a code of rounding
    CHECK(-q.input.zero * q.input.scale >= -mm.zero * mm.scale - 1.01 * mm.scale);
    CHECK((255 - q.input.zero) * q.input.scale <= (255 - mm.zero) * mm.scale + 1.01 * mm.scale);
    CHECK(q.input.zero >= 0);
    CHECK(q.input.zero <= 255);
    narrower += q.input.scale < mm.scale;
    CHECK(q.q.to_vector() == f.table->at(name).q.to_vector());  // the weights do not depend on the method
  }
  CHECK(narrower > 0);
  CHECK_THROWS_WITH(aerolite::calibrate(aerolite::InferModel(f.g, f.w), [&](int i) { return f.calib[static_cast<size_t>(i)]; },
                                        0, co, 1),
                    Catch::Matchers::Contains("at least one calibration image"));
}

TEST_CASE("int8 model: tables and options the int8 path cannot run are refused by name", "[int8][model]") {
  Int8Fixture f;
  aerolite::InferOptions o;
  o.int8 = f.table;
  o.fuse_bn = false;
  CHECK_THROWS_WITH(aerolite::InferModel(f.g, f.w, o), Catch::Matchers::Contains("an int8 model runs with BatchNorm folded"));
  // an entry that is no conv of the model
  auto bad = std::make_shared<aerolite::QuantTable>(*f.table);
  (*bad)["backbone.nothing.weight"] = f.table->begin()->second;
  o = aerolite::InferOptions{};
  o.int8 = bad;
  CHECK_THROWS_WITH(aerolite::InferModel(f.g, f.w, o),
                    Catch::Matchers::Contains("\"backbone.nothing.weight\" is not the weight of a conv"));
  // a conv without BatchNorm + SiLU that predicts no offsets (a detection output conv) cannot be int8
  const std::string head = "detect.0.weight";
  REQUIRE(f.w.count(head));
  auto off = std::make_shared<aerolite::QuantTable>(*f.table);
  aerolite::QuantConv qc;
  kernels::Int8ConvWeights::quantize(f.w.at(head), &qc.q, &qc.scale);
  qc.bias = Tensor::zeros({f.w.at(head).size(0)});
  (*off)[head] = qc;
  o.int8 = off;
  CHECK_THROWS_WITH(aerolite::InferModel(f.g, f.w, o),
                    Catch::Matchers::Contains("int8 conv " + head + " is not a conv + BatchNorm + SiLU nor a deformable "
                                              "conv's offset conv"));
}

// aerolite-quantize --keep-float: the sensitivity pass ranks every table entry, most sensitive
// first, and a backbone conv whose input range was made 16x too narrow (most of its input clipped)
// ranks first. The shipped model's weights: with random ones a backbone conv's error fades out
// before the outputs, and the convs next to the outputs always rank first.
TEST_CASE("int8 sensitivity: every conv ranked and a clipped conv first", "[int8][quant]") {
  Int8Fixture f(true);
  const std::string victim = "backbone.stage2.cv1.conv.weight";
  REQUIRE(f.table->count(victim));
  aerolite::QuantTable table;  // every 6th conv and the victim: a model is built per entry (0.4 s each)
  int seen = 0;
  for (const auto& [name, q] : *f.table)
    if (seen++ % 6 == 0 || name == victim) table[name] = q;
  table[victim].input.scale /= 16;
  const auto image = [&](int i) { return f.calib[static_cast<size_t>(i)]; };
  const std::vector<aerolite::LayerSensitivity> rank = aerolite::layer_sensitivity(f.g, f.w, table, image, 3, 2);
  REQUIRE(rank.size() == table.size());
  std::set<std::string> names;
  for (size_t i = 0; i < rank.size(); ++i) {
    INFO(rank[i].weight << " noise " << rank[i].noise);
    names.insert(rank[i].weight);
    CHECK(rank[i].noise > 0);  // every int8 conv changes the outputs a little
    if (i > 0) CHECK(rank[i].noise <= rank[i - 1].noise);
  }
  CHECK(names.size() == table.size());
  CHECK(rank[0].weight == victim);
  CHECK(rank[0].noise > 4 * rank[1].noise);
  CHECK_THROWS_WITH(aerolite::layer_sensitivity(f.g, f.w, table, image, 0, 1),
                    Catch::Matchers::Contains("at least one image"));
}
