// Tensor layout, context, GEMM and forward values of the simple ops against direct formulas.
#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <limits>
#include <mutex>
#include <thread>
#include <vector>

#include "nn/gemm.h"
#include "nn/ops.h"
#include "test_util.h"

using namespace nn;
using Catch::Matchers::Contains;

TEST_CASE("views share storage and index correctly", "[tensor]") {
  Tensor t = Tensor::from_data({2, 3}, std::vector<float>{0, 1, 2, 3, 4, 5});
  Tensor tt = t.transpose(0, 1);
  CHECK(tt.shape() == Shape{3, 2});
  CHECK_FALSE(tt.is_contiguous());
  CHECK(tt.at({2, 1}) == 5);
  CHECK(tt.at({1, 0}) == 1);
  Tensor c = tt.contiguous();
  CHECK(c.is_contiguous());
  CHECK(c.to_vector() == std::vector<double>{0, 3, 1, 4, 2, 5});
  Tensor s = t.slice(1, 0, 3, 2);
  CHECK(s.shape() == Shape{2, 2});
  CHECK(s.to_vector() == std::vector<double>{0, 2, 3, 5});
  s.fill(9);  // writes through the view
  CHECK(t.to_vector() == std::vector<double>{9, 1, 9, 9, 4, 9});
  Tensor e = Tensor::from_data({3, 1}, std::vector<float>{1, 2, 3}).expand({2, 3, 4});
  CHECK(e.strides() == Shape{0, 1, 0});
  CHECK(e.at({1, 2, 3}) == 3);
  CHECK(t.view({3, 2}).at({2, 1}) == 9);
  CHECK(t.view({-1}).shape() == Shape{6});
}

TEST_CASE("shape errors name the op and the shapes", "[tensor]") {
  Tensor t = Tensor::zeros({2, 3});
  REQUIRE_THROWS_WITH(t.transpose(0, 1).view({6}), Contains("not contiguous"));
  REQUIRE_THROWS_WITH(t.view({4, 2}), Contains("[2,3]") && Contains("[4,2]"));
  REQUIRE_THROWS_WITH(broadcast_shapes({2, 3}, {4}, "add"), Contains("add") && Contains("[2,3]"));
  Context ctx;
  REQUIRE_THROWS_WITH(kernels::conv2d(ctx, Tensor::zeros({1, 3, 5, 5}), Tensor::zeros({4, 2, 3, 3}), Tensor(), {}),
                      Contains("conv2d") && Contains("[4,2,3,3]"));
  REQUIRE_THROWS_WITH(t.data<double>(), Contains("F32"));
}

TEST_CASE("arena reuses memory and keeps pointers valid", "[context]") {
  Context ctx;
  Arena& a = ctx.scratch();
  {
    ScratchScope s(a);
    float* p = s.alloc<float>(1000);
    p[999] = 1.5f;
    float* q = s.alloc<float>(1 << 20);  // forces a second block
    q[0] = 2.5f;
    CHECK(p[999] == 1.5f);
  }
  const size_t cap = a.capacity();
  {
    ScratchScope s(a);
    s.alloc<float>(1000);
    s.alloc<float>(1 << 20);
  }
  CHECK(a.capacity() == cap);  // second pass needs no growth
}

TEST_CASE("gemm matches a naive product for all transposes and is deterministic across calls", "[gemm]") {
  Context c1(1, 7), c2(2, 7);
  for (int ta = 0; ta < 2; ++ta)
    for (int tb = 0; tb < 2; ++tb) {
      const int64_t M = 37, N = 300, K = 19;
      Tensor A = c1.randn(ta ? Shape{K, M} : Shape{M, K}, DType::F64);
      Tensor B = c1.randn(tb ? Shape{N, K} : Shape{K, N}, DType::F64);
      Tensor C1 = Tensor::zeros({M, N}, DType::F64), C2 = Tensor::zeros({M, N}, DType::F64);
      gemm<double>(c1, ta, tb, M, N, K, 1.0, A.data<double>(), A.size(1), B.data<double>(), B.size(1), 0.0,
                   C1.data<double>(), N);
      gemm<double>(c2, ta, tb, M, N, K, 1.0, A.data<double>(), A.size(1), B.data<double>(), B.size(1), 0.0,
                   C2.data<double>(), N);
      double maxerr = 0;
      for (int64_t m = 0; m < M; ++m)
        for (int64_t n = 0; n < N; ++n) {
          double s = 0;
          for (int64_t k = 0; k < K; ++k) s += (ta ? A.at({k, m}) : A.at({m, k})) * (tb ? B.at({n, k}) : B.at({k, n}));
          maxerr = std::max(maxerr, std::abs(s - C1.at({m, n})));
          maxerr = std::max(maxerr, std::abs(s - C2.at({m, n})));
        }
      CHECK(maxerr < 1e-12);
    }
}

// Float products run on the packed AVX-512 kernel where the CPU has it (libnn/src/sgemm_avx512.cpp:
// 8 x 48 tiles, K blocks of 256, N blocks of 2400, transposes absorbed by packing): edges in M, N
// and K, several blocks, beta, a leading dimension wider than N, all transposes, 1 and 2 threads.
TEST_CASE("float gemm matches a naive product across the packed kernel's edges and blocks", "[gemm]") {
  struct Case { int64_t M, N, K; float beta; };
  const Case cases[] = {{37, 300, 300, 0.f}, {8, 48, 256, 1.f}, {13, 2500, 9, 0.5f}, {64, 97, 513, 0.f}, {1, 1, 1, 1.f}};
  for (const Case& q : cases)
    for (int t = 0; t < 4; ++t)
      for (int threads : {1, 2}) {
        const bool ta = t & 1, tb = t & 2;
        Context c(threads, 5);
        const int64_t ldc = q.N + 3;
        const Tensor A = c.uniform(ta ? Shape{q.K, q.M} : Shape{q.M, q.K}, -1, 1);
        const Tensor B = c.uniform(tb ? Shape{q.N, q.K} : Shape{q.K, q.N}, -1, 1);
        const Tensor C0 = c.uniform({q.M, ldc}, -1, 1);
        Tensor C = C0.clone();
        gemm<float>(c, ta, tb, q.M, q.N, q.K, 1.f, A.data<float>(), A.size(1), B.data<float>(), B.size(1), q.beta,
                    C.data<float>(), ldc);
        const float* pa = A.data<float>();
        const float* pb = B.data<float>();
        double worst = 0;
        for (int64_t m = 0; m < q.M; ++m)
          for (int64_t n = 0; n < ldc; ++n) {
            const double c0 = C0.data<float>()[m * ldc + n];
            double want = c0;  // columns past N are untouched
            if (n < q.N) {
              double s = 0;
              for (int64_t k = 0; k < q.K; ++k)
                s += double(ta ? pa[k * q.M + m] : pa[m * q.K + k]) * (tb ? pb[n * q.K + k] : pb[k * q.N + n]);
              want = s + double(q.beta) * c0;
            }
            worst = std::max(worst, std::abs(want - C.data<float>()[m * ldc + n]));
          }
        INFO("M " << q.M << " N " << q.N << " K " << q.K << " beta " << q.beta << " ta " << ta << " tb " << tb
                  << ", threads " << threads);
        CHECK(worst < 8e-6 * std::sqrt(double(q.K)));
      }
}

// Weights packed once (PackedGemmA, the conv tiles' path) give the very products of gemm_serial:
// same kernel, same order of sums; on CPUs without the packed kernel both are Eigen's.
TEST_CASE("gemm with a pre-packed A equals gemm_serial bit for bit", "[gemm]") {
  struct Case { int64_t M, N, K; float beta; };
  const Case cases[] = {{64, 96, 576, 0.f}, {37, 300, 300, 1.f}, {13, 50, 9, 0.5f}, {136, 97, 513, 0.f}, {1, 1, 1, 1.f}};
  Context c(1, 11);
  for (const Case& q : cases)
    for (int ta = 0; ta < 2; ++ta) {
      const int64_t ldc = q.N + 5, ldb = q.N + 2;
      const Tensor A = c.uniform(ta ? Shape{q.K, q.M} : Shape{q.M, q.K}, -1, 1);
      const Tensor Bm = c.uniform({q.K, ldb}, -1, 1);
      const Tensor C0 = c.uniform({q.M, ldc}, -1, 1);
      Tensor want = C0.clone(), got = C0.clone();
      gemm_serial<float>(ta, false, q.M, q.N, q.K, 1.f, A.data<float>(), A.size(1), Bm.data<float>(), ldb, q.beta,
                         want.data<float>(), ldc);
      std::vector<float> storage(static_cast<size_t>(std::max<int64_t>(1, PackedGemmA::floats(q.M, q.K))), -7.f);
      const PackedGemmA pa(ta, q.M, q.K, A.data<float>(), A.size(1), storage.data());
      gemm_serial_packed_a(pa, q.N, Bm.data<float>(), ldb, q.beta, got.data<float>(), ldc);
      INFO("M " << q.M << " N " << q.N << " K " << q.K << " ta " << ta << " packed floats " << PackedGemmA::floats(q.M, q.K));
      CHECK(std::memcmp(want.raw_data(), got.raw_data(), want.numel() * sizeof(float)) == 0);
      double worst = 0;  // and both are the product (guards against two equally wrong results)
      const float* a = A.data<float>();
      const float* b = Bm.data<float>();
      for (int64_t m = 0; m < q.M; ++m)
        for (int64_t n = 0; n < q.N; ++n) {
          double s = double(q.beta) * C0.data<float>()[m * ldc + n];
          for (int64_t k = 0; k < q.K; ++k) s += double(ta ? a[k * q.M + m] : a[m * q.K + k]) * b[k * ldb + n];
          worst = std::max(worst, std::abs(s - got.data<float>()[m * ldc + n]));
        }
      CHECK(worst < 8e-6 * std::sqrt(double(q.K)));
    }
}

TEST_CASE("conv2d is bitwise deterministic for a given thread count", "[conv2d][determinism]") {
  Context c(2, 3);
  Tensor x = c.randn({2, 16, 20, 20}), w = c.randn({32, 16, 3, 3});
  Conv2dParams p;
  p.padding = {1, 1};
  Tensor y1 = kernels::conv2d(c, x, w, Tensor(), p);
  Tensor y2 = kernels::conv2d(c, x, w, Tensor(), p);
  REQUIRE(std::memcmp(y1.raw_data(), y2.raw_data(), y1.numel() * 4) == 0);
  Context c1(1, 3);
  Tensor y3 = kernels::conv2d(c1, x, w, Tensor(), p);
  double maxerr = 0;
  for (int64_t i = 0; i < y1.numel(); ++i) maxerr = std::max<double>(maxerr, std::abs(y1.data<float>()[i] - y3.data<float>()[i]));
  CHECK(maxerr < 1e-4);  // different thread counts: same math, float32 rounding may differ
}

// conv2d's tiled path (im2col of one tile of output positions + a serial GEMM per tile, tiles
// split over threads) against a naive float64 convolution: tiles that start mid-row, strides,
// paddings wider than the kernel reach, dilation, groups, bias, 1 and 2 threads.
TEST_CASE("conv2d matches a naive convolution on tiled and whole-matrix paths", "[conv2d]") {
  struct Case { int64_t B, C, H, W, OC, KH, KW, s, pad, dil, groups; };
  const Case cases[] = {{1, 3, 70, 61, 8, 6, 6, 2, 2, 1, 1},    // the stem's 6x6 s2 (2 tiles of 576 columns)
                        {2, 5, 67, 43, 7, 3, 3, 1, 1, 1, 1},    // N = 2881: 3 tiles, mid-row starts, a 1-column last tile
                        {1, 4, 50, 50, 6, 3, 3, 2, 3, 2, 2},    // pad > reach, dilation, groups
                        {1, 64, 9, 9, 16, 3, 3, 1, 1, 1, 1},    // K = 576, N = 81: the whole-matrix path
                        {1, 64, 20, 20, 16, 3, 3, 1, 1, 1, 1},  // K = 576: 5 tiles of 96
                        {1, 8, 41, 97, 16, 3, 3, 2, 1, 1, 1},   // stride 2, rows of 49
                        {1, 3, 64, 130, 8, 6, 6, 2, 2, 1, 1},   // the stem's 6x6 s2 with rows of 65
                        {1, 32, 40, 40, 32, 3, 3, 1, 1, 1, 1},  // 9 tiles over 2 threads (above the parallel threshold)
                        {1, 16, 70, 70, 24, 1, 1, 1, 0, 1, 1},  // 1x1: tiled with the input as columns (ldb = N), 2 tiles
                        {1, 16, 100, 100, 32, 1, 1, 1, 0, 1, 2},  // grouped 1x1, 2 tiles per group, parallel
                        {1, 64, 20, 20, 72, 3, 3, 1, 1, 1, 1},    // 5 tiles on 2 threads: row blocks of 40 + 32
                        {1, 256, 20, 20, 64, 1, 1, 1, 0, 1, 1}};  // 1x1, 2 tiles of 240: row blocks of 32
  for (const Case& q : cases)
    for (int threads : {1, 2}) {
      Context c(threads, 11);
      const Tensor x = c.randn({q.B, q.C, q.H, q.W}), w = c.randn({q.OC, q.C / q.groups, q.KH, q.KW}),
                   bias = c.randn({q.OC});
      Conv2dParams p;
      p.stride = {q.s, q.s};
      p.padding = {q.pad, q.pad};
      p.dilation = {q.dil, q.dil};
      p.groups = q.groups;
      const Tensor y = kernels::conv2d(c, x, w, bias, p);
      const int64_t OH = y.size(2), OW = y.size(3), Cg = q.C / q.groups, OCg = q.OC / q.groups;
      REQUIRE(OH == (q.H + 2 * q.pad - q.dil * (q.KH - 1) - 1) / q.s + 1);
      double worst = 0;
      for (int64_t b = 0; b < q.B; ++b)
        for (int64_t o = 0; o < q.OC; ++o)
          for (int64_t oh = 0; oh < OH; ++oh)
            for (int64_t ow = 0; ow < OW; ++ow) {
              double acc = bias.data<float>()[o];
              const int64_t g = o / OCg;
              for (int64_t ci = 0; ci < Cg; ++ci)
                for (int64_t kh = 0; kh < q.KH; ++kh)
                  for (int64_t kw = 0; kw < q.KW; ++kw) {
                    const int64_t ih = oh * q.s - q.pad + kh * q.dil, iw = ow * q.s - q.pad + kw * q.dil;
                    if (ih < 0 || ih >= q.H || iw < 0 || iw >= q.W) continue;
                    acc += double(x.data<float>()[((b * q.C + g * Cg + ci) * q.H + ih) * q.W + iw]) *
                           w.data<float>()[((o * Cg + ci) * q.KH + kh) * q.KW + kw];
                  }
              worst = std::max(worst, std::abs(acc - y.data<float>()[((b * q.OC + o) * OH + oh) * OW + ow]));
            }
      INFO("case C " << q.C << " H " << q.H << " W " << q.W << " k " << q.KH << " s " << q.s << ", threads " << threads);
      CHECK(worst < 1e-4 * std::sqrt(double(Cg * q.KH * q.KW)));
    }
}

// deform_conv2d's tiled path (sampling tables + columns of one tile of positions + a GEMM with the
// weights packed once, tiles split over threads) and its whole-matrix path against a naive float64
// deformable convolution written here from the definition (torchvision semantics: bilinear, zero
// outside, times the mask): offsets up to +-3 px so that samples leave the image, with and
// without mask, bias, the fused SiLU, 1 and 2 threads.
TEST_CASE("deform_conv2d matches a naive deformable convolution on tiled and whole-matrix paths", "[deform_conv2d]") {
  struct Case { int64_t B, C, H, W, OC, s; bool mask, silu; };
  const Case cases[] = {{2, 32, 41, 37, 8, 1, true, false},   // K 288: tiles of 192 positions, mid-row starts
                        {1, 18, 40, 40, 8, 1, true, true},    // C 18: the gather's 4-channel blocks and 2 left over
                        {1, 16, 60, 60, 16, 2, false, true},  // stride 2, no mask, SiLU epilogue
                        {1, 16, 30, 30, 8, 2, true, true},    // one tile: the whole-matrix path
                        {1, 64, 40, 40, 128, 2, true, true}};  // 5 tiles on 2 threads: two row blocks of 64
  auto bilinear = [](const float* plane, int64_t H, int64_t W, double y, double x) {
    if (y <= -1 || y >= H || x <= -1 || x >= W) return 0.0;
    const int64_t y0 = int64_t(std::floor(y)), x0 = int64_t(std::floor(x));
    double v = 0;
    for (int dy = 0; dy < 2; ++dy)
      for (int dx = 0; dx < 2; ++dx) {
        const int64_t yy = y0 + dy, xx = x0 + dx;
        if (yy < 0 || yy >= H || xx < 0 || xx >= W) continue;
        v += (dy ? y - y0 : 1 - (y - y0)) * (dx ? x - x0 : 1 - (x - x0)) * plane[yy * W + xx];
      }
    return v;
  };
  for (const Case& q : cases)
    for (int threads : {1, 2}) {
      Context c(threads, 21);
      const int64_t OH = (q.H + 2 - 3) / q.s + 1, OW = (q.W + 2 - 3) / q.s + 1;
      const Tensor x = c.randn({q.B, q.C, q.H, q.W}), w = c.randn({q.OC, q.C, 3, 3}), bias = c.randn({q.OC});
      const Tensor off = c.uniform({q.B, 18, OH, OW}, -3, 3);
      const Tensor mask = q.mask ? c.uniform({q.B, 9, OH, OW}, 0, 1) : Tensor();
      DeformConv2dParams p;
      p.stride = {q.s, q.s};
      p.padding = {1, 1};
      const Tensor y = kernels::deform_conv2d(c, x, off, mask, w, bias, p,
                                              q.silu ? kernels::ConvEpilogue::SiLU : kernels::ConvEpilogue::None);
      REQUIRE(y.shape() == Shape{q.B, q.OC, OH, OW});
      double worst = 0;
      for (int64_t b = 0; b < q.B; ++b)
        for (int64_t oh = 0; oh < OH; ++oh)
          for (int64_t ow = 0; ow < OW; ++ow) {
            std::vector<double> cols(static_cast<size_t>(q.C * 9));
            for (int64_t k = 0; k < 9; ++k) {
              const int64_t pos = oh * OW + ow, N = OH * OW;
              const double py = oh * q.s - 1 + k / 3 + off.data<float>()[(b * 18 + 2 * k) * N + pos];
              const double px = ow * q.s - 1 + k % 3 + off.data<float>()[(b * 18 + 2 * k + 1) * N + pos];
              const double m = q.mask ? mask.data<float>()[(b * 9 + k) * N + pos] : 1.0;
              for (int64_t ci = 0; ci < q.C; ++ci)
                cols[ci * 9 + k] = m * bilinear(x.data<float>() + (b * q.C + ci) * q.H * q.W, q.H, q.W, py, px);
            }
            for (int64_t o = 0; o < q.OC; ++o) {
              double acc = bias.data<float>()[o];
              for (int64_t r = 0; r < q.C * 9; ++r) acc += cols[r] * w.data<float>()[o * q.C * 9 + r];
              if (q.silu) acc = acc / (1 + std::exp(-acc));
              worst = std::max(worst, std::abs(acc - y.data<float>()[((b * q.OC + o) * OH + oh) * OW + ow]));
            }
          }
      INFO("case C " << q.C << " H " << q.H << " W " << q.W << " s " << q.s << ", threads " << threads);
      CHECK(worst < 1e-4 * std::sqrt(double(q.C * 9)));
    }
}

// Binary ops with a per-plane value (B,C,1,1) or a per-image plane (B,1,H,W) take a threaded
// plane-by-plane path; the values must equal the generic strided path's (reached here with a
// non-contiguous copy of the same operand), for every op and either operand order.
TEST_CASE("binary ops broadcasting attention scales equal the generic strided path", "[ops][forward]") {
  for (int threads : {1, 2})
    for (int64_t H : {5, 64}) {  // 5: one thread's loop; 64: 2 x 6 planes of 64 x 67 = 51,456 > 32,768, threaded
      Context c(threads, 61);
      const Tensor x = c.randn({2, 6, H, H + 3});
      const Tensor wide_s = c.uniform({2, 12, 1, 1}, 0.5, 2), wide_a = c.uniform({2, 1, H, 2 * (H + 3)}, 0.5, 2);
      const Tensor s_nc = wide_s.slice(1, 0, 12, 2), a_nc = wide_a.slice(3, 0, 2 * (H + 3), 2);
      REQUIRE_FALSE(s_nc.is_contiguous());
      REQUIRE_FALSE(a_nc.is_contiguous());
      for (const Tensor* nc : {&s_nc, &a_nc}) {
        const Tensor cont = nc->contiguous();
        for (BinaryOp op : {BinaryOp::Add, BinaryOp::Sub, BinaryOp::Mul, BinaryOp::Div}) {
          INFO("threads " << threads << " H " << H << " operand " << cont.str() << " op " << int(op));
          const Tensor want1 = kernels::binary(c, x, *nc, op), got1 = kernels::binary(c, x, cont, op);
          const Tensor want2 = kernels::binary(c, *nc, x, op), got2 = kernels::binary(c, cont, x, op);
          REQUIRE(got1.shape() == x.shape());
          CHECK(std::memcmp(want1.raw_data(), got1.raw_data(), x.numel() * 4) == 0);
          CHECK(std::memcmp(want2.raw_data(), got2.raw_data(), x.numel() * 4) == 0);
        }
      }
    }
}

// The conv epilogue's SiLU (an AVX-512 kernel with a reciprocal estimate where the CPU has it, the
// scalar loop elsewhere) against the float64 formula, over the whole float range that matters:
// an identity 1x1 conv passes x through exactly, so y must be silu(x). Rows of 4080 and a 7-element
// tail (the masked remainder), inputs from -95 to 95 (beyond the clamps of the exp), -88.7 and 0.
// The bound is the exp polynomial's 2 ulp: measured 2.3e-7 (AVX-512 kernel), 1.7e-7 (scalar loop).
TEST_CASE("the conv epilogue's SiLU is within 3e-7 of the float64 formula", "[conv2d]") {
  Context c(2, 71);
  const int64_t C = 16, H = 61, W = 67, n = C * H * W;
  std::vector<float> xs(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) xs[i] = -95.0f + 190.0f * float(i) / float(n - 1);
  xs[5] = -88.7f, xs[6] = -88.69f, xs[7] = 0.0f, xs[8] = -1e-30f, xs[n - 1] = 30.0f;
  const Tensor x = Tensor::from_data({1, C, H, W}, xs);
  std::vector<float> eye(static_cast<size_t>(C * C), 0.0f);
  for (int64_t i = 0; i < C; ++i) eye[i * C + i] = 1.0f;
  const Tensor w = Tensor::from_data({C, C, 1, 1}, eye);
  const Tensor y = kernels::conv2d(c, x, w, Tensor(), Conv2dParams{}, kernels::ConvEpilogue::SiLU);
  double worst_rel = 0, worst_abs_small = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double v = xs[i], want = v / (1.0 + std::exp(-v)), got = y.data<float>()[i];
    if (std::abs(want) > 1e-30) worst_rel = std::max(worst_rel, std::abs(got - want) / std::abs(want));
    else worst_abs_small = std::max(worst_abs_small, std::abs(got - want));
  }
  CHECK(worst_rel < 3e-7);
  CHECK(worst_abs_small < 1e-35);
  CHECK(y.data<float>()[7] == 0.0f);
  CHECK(y.data<float>()[n - 1] == Approx(30.0).epsilon(1e-7));
}

// Work items of (tile, block of output channels) when there are few tiles for the threads: with
// the packed float kernel (every sum's order depends on K only) the values are those of one thread
// working whole tiles, bit for bit; with Eigen (no AVX-512) within float rounding.
TEST_CASE("conv2d and deform_conv2d row blocks give the values of whole tiles", "[conv2d][deform_conv2d]") {
  const bool packed_kernel = PackedGemmA::floats(8, 8) > 0;
  Context c1(1, 81), c2(2, 81);
  const Tensor x = c1.randn({1, 64, 20, 20}), w = c1.randn({72, 64, 3, 3}), b = c1.randn({72});
  Conv2dParams p;
  p.padding = {1, 1};
  const Tensor y1 = kernels::conv2d(c1, x, w, b, p, kernels::ConvEpilogue::SiLU);
  const Tensor y2 = kernels::conv2d(c2, x, w, b, p, kernels::ConvEpilogue::SiLU);
  const Tensor xd = c1.randn({1, 64, 40, 40}), wd = c1.randn({128, 64, 3, 3});
  const Tensor off = c1.uniform({1, 18, 20, 20}, -2, 2), mask = c1.uniform({1, 9, 20, 20}, 0, 1);
  DeformConv2dParams dp;
  dp.stride = {2, 2};
  dp.padding = {1, 1};
  const Tensor d1 = kernels::deform_conv2d(c1, xd, off, mask, wd, Tensor(), dp);
  const Tensor d2 = kernels::deform_conv2d(c2, xd, off, mask, wd, Tensor(), dp);
  if (packed_kernel) {
    CHECK(std::memcmp(y1.raw_data(), y2.raw_data(), y1.numel() * 4) == 0);
    CHECK(std::memcmp(d1.raw_data(), d2.raw_data(), d1.numel() * 4) == 0);
  } else {
    CHECK(testutil::rel_error(y2, y1) < 1e-5);
    CHECK(testutil::rel_error(d2, d1) < 1e-5);
  }
}

// Small outputs with a batch (the deep layers at training sizes) run several whole images per GEMM
// tile (forward) or per GEMM (backward). Each image's forward values must be those of the image run
// alone (with the packed float kernel every sum's order depends on K only: bit for bit; with Eigen
// within rounding), with the SiLU epilogue and a fused residual; backward, the input gradients too,
// and the weight gradient equals the per-image sum (another order of the same sums: 1e-5).
// The weight gradient runs per work item of images (libnn/src/kernels/conv2d_backward.cpp,
// weight_grad): big images chunk by chunk (here 96x96 outputs: two column chunks), small ones side
// by side (an odd batch: items of 2, 2 and 1 images), 1x1 on the input itself, strided; against
// the naive sum in float64, and in float32 the same bits on 1 and 2 threads.
TEST_CASE("conv2d weight gradient over chunks and image groups matches the naive sum", "[conv2d][backward]") {
  struct Case { int64_t B, C, H, OC, k, s; };
  const Case cases[] = {{3, 4, 96, 8, 3, 1}, {2, 8, 40, 16, 1, 1}, {5, 16, 10, 32, 3, 1}, {3, 4, 50, 8, 3, 2}};
  for (const Case& q : cases) {
    INFO("B " << q.B << " C " << q.C << " H " << q.H << " OC " << q.OC << " k " << q.k << " s " << q.s);
    Conv2dParams p;
    p.stride = {q.s, q.s};
    p.padding = {q.k / 2, q.k / 2};
    Context c(2, 17);
    const Tensor x = c.randn({q.B, q.C, q.H, q.H}, DType::F64), w = c.randn({q.OC, q.C, q.k, q.k}, DType::F64);
    const int64_t OH = (q.H + 2 * (q.k / 2) - q.k) / q.s + 1;
    const Tensor gy = c.randn({q.B, q.OC, OH, OH}, DType::F64);
    const Tensor gw = kernels::conv2d_backward(c, x, w, gy, p, false, true, false).w;
    const double* px = x.data<double>();
    const double* pg = gy.data<double>();
    double worst = 0;
    for (int64_t o = 0; o < q.OC; ++o)
      for (int64_t ci = 0; ci < q.C; ++ci)
        for (int64_t kh = 0; kh < q.k; ++kh)
          for (int64_t kw = 0; kw < q.k; ++kw) {
            double s = 0;
            for (int64_t b = 0; b < q.B; ++b)
              for (int64_t oh = 0; oh < OH; ++oh)
                for (int64_t ow = 0; ow < OH; ++ow) {
                  const int64_t ih = oh * q.s - q.k / 2 + kh, iw = ow * q.s - q.k / 2 + kw;
                  if (ih < 0 || iw < 0 || ih >= q.H || iw >= q.H) continue;
                  s += pg[((b * q.OC + o) * OH + oh) * OH + ow] * px[((b * q.C + ci) * q.H + ih) * q.H + iw];
                }
            worst = std::max(worst, std::abs(s - gw.data<double>()[((o * q.C + ci) * q.k + kh) * q.k + kw]));
          }
    CHECK(worst < 1e-9);
    Tensor gw32[2];
    for (int threads : {1, 2}) {
      Context ct(threads, 1);
      gw32[threads - 1] = kernels::conv2d_backward(ct, x.to(DType::F32), w.to(DType::F32), gy.to(DType::F32), p, false,
                                                   true, false).w;
    }
    CHECK(std::memcmp(gw32[0].raw_data(), gw32[1].raw_data(), gw32[0].numel() * sizeof(float)) == 0);
  }
}

TEST_CASE("batched small-output convs give each image's values", "[conv2d][deform_conv2d]") {
  const bool packed_kernel = PackedGemmA::floats(8, 8) > 0;
  auto image = [](const Tensor& t, int64_t b) { return t.slice(0, b, b + 1).contiguous(); };
  auto check_equal = [&](const Tensor& got, const Tensor& want) {
    REQUIRE(got.shape() == want.shape());
    if (packed_kernel) CHECK(std::memcmp(got.raw_data(), want.raw_data(), got.numel() * 4) == 0);
    else CHECK(testutil::rel_error(got, want) < 1e-5);
  };
  // (OC >= 64 everywhere: two row blocks, so 2 threads take the multi-image path, not the
  // whole-matrix one; the last case's partial weight-gradient group is for backward)
  struct Case { int64_t B, C, H, OC, k, s, groups; };
  const Case cases[] = {{8, 64, 4, 64, 3, 1, 1},      // 16 positions, K 576: one block of 8 images
                        {7, 128, 8, 64, 3, 1, 1},     // 64 positions, K 1152: blocks of 3, 2, 2 images
                        {5, 32, 6, 64, 1, 1, 1},      // 1x1: the input rows copied side by side
                        {3, 16, 9, 64, 3, 2, 2},      // stride 2, grouped
                        {5, 256, 20, 64, 3, 1, 1}};   // 400 positions (one image per tile); backward: 4 + 1 images per GEMM
  for (const Case& q : cases)
    for (int threads : {1, 2}) {
      Context c(threads, 91);
      const Tensor x = c.randn({q.B, q.C, q.H, q.H}), w = c.randn({q.OC, q.C / q.groups, q.k, q.k}), b = c.randn({q.OC});
      Conv2dParams p;
      p.stride = {q.s, q.s};
      p.padding = {q.k / 2, q.k / 2};
      p.groups = q.groups;
      const Tensor y = kernels::conv2d(c, x, w, b, p, kernels::ConvEpilogue::SiLU);
      const Tensor r = c.randn(y.shape()), gy = c.randn(y.shape());
      kernels::ConvFusion f;
      f.residual = &r;
      const Tensor yr = kernels::conv2d(c, x, w, b, p, kernels::ConvEpilogue::SiLU, f);
      const kernels::Conv2dGrads g = kernels::conv2d_backward(c, x, w, gy, p, true, true, true);
      Tensor gw_sum = Tensor::zeros(w.shape(), DType::F64);
      INFO("B " << q.B << " C " << q.C << " H " << q.H << " k " << q.k << " s " << q.s << ", threads " << threads);
      for (int64_t i = 0; i < q.B; ++i) {
        check_equal(image(y, i), kernels::conv2d(c, image(x, i), w, b, p, kernels::ConvEpilogue::SiLU));
        const Tensor ri = image(r, i);
        kernels::ConvFusion fi;
        fi.residual = &ri;
        check_equal(image(yr, i), kernels::conv2d(c, image(x, i), w, b, p, kernels::ConvEpilogue::SiLU, fi));
        const kernels::Conv2dGrads gi = kernels::conv2d_backward(c, image(x, i), w, image(gy, i), p, true, true, false);
        check_equal(image(g.x, i), gi.x);
        gw_sum.add_(gi.w.to(DType::F64));
      }
      CHECK(testutil::rel_error(g.w.to(DType::F64), gw_sum) < 1e-5);
    }
  for (int threads : {1, 2}) {  // deformable: down4's 3x3 s2 at 128 px (4x4 outputs), modulated
    Context c(threads, 92);
    const int64_t B = 6, C = 32, H = 8, OC = 128, OH = 4;  // OC 128: two row blocks of 64 on 2 threads
    const Tensor x = c.randn({B, C, H, H}), w = c.randn({OC, C, 3, 3}), b = c.randn({OC});
    const Tensor off = c.uniform({B, 18, OH, OH}, -2, 2), mask = c.uniform({B, 9, OH, OH}, 0, 1);
    DeformConv2dParams dp;
    dp.stride = {2, 2};
    dp.padding = {1, 1};
    const Tensor y = kernels::deform_conv2d(c, x, off, mask, w, b, dp, kernels::ConvEpilogue::SiLU);
    const Tensor gy = c.randn(y.shape());
    const kernels::DeformConv2dGrads g = kernels::deform_conv2d_backward(c, x, off, mask, w, gy, dp, true);
    Tensor gw_sum = Tensor::zeros(w.shape(), DType::F64);
    INFO("deform, threads " << threads);
    for (int64_t i = 0; i < B; ++i) {
      check_equal(image(y, i), kernels::deform_conv2d(c, image(x, i), image(off, i), image(mask, i), w, b, dp,
                                                      kernels::ConvEpilogue::SiLU));
      const kernels::DeformConv2dGrads gi =
          kernels::deform_conv2d_backward(c, image(x, i), image(off, i), image(mask, i), w, image(gy, i), dp, false);
      check_equal(image(g.x, i), gi.x);
      check_equal(image(g.offset, i), gi.offset);
      check_equal(image(g.mask, i), gi.mask);
      gw_sum.add_(gi.w.to(DType::F64));
    }
    CHECK(testutil::rel_error(g.w.to(DType::F64), gw_sum) < 1e-5);
  }
}

// ConvFusion (inference): weights packed at load time and a residual added in the epilogue give the
// values of the unfused calls (conv, SiLU, then binary add) bit for bit, on the tiled path (3x3, 1x1,
// grouped, several tiles, 1 and 2 threads) and the whole-matrix path; deform_conv2d likewise. A
// packed weight built from another tensor, or a residual of the wrong shape, is refused by name.
TEST_CASE("conv2d and deform_conv2d fusions equal the unfused calls bit for bit", "[conv2d][deform_conv2d]") {
  struct Case { int64_t C, H, OC, k, s, groups; };
  const Case cases[] = {{32, 40, 32, 3, 1, 1}, {16, 70, 24, 1, 1, 1}, {16, 100, 32, 1, 1, 2}, {64, 9, 16, 3, 1, 1},
                        {8, 41, 16, 3, 2, 1}, {64, 20, 72, 3, 1, 1}};  // the last: row blocks of 40 + 32 on 2 threads
  auto same = [](const Tensor& a, const Tensor& b) {
    return a.shape() == b.shape() && std::memcmp(a.raw_data(), b.raw_data(), a.numel() * 4) == 0;
  };
  for (const Case& q : cases)
    for (int threads : {1, 2}) {
      Context c(threads, 51);
      const Tensor x = c.randn({2, q.C, q.H, q.H}), w = c.randn({q.OC, q.C / q.groups, q.k, q.k}), b = c.randn({q.OC});
      Conv2dParams p;
      p.stride = {q.s, q.s};
      p.padding = {q.k / 2, q.k / 2};
      p.groups = q.groups;
      const Tensor plain = kernels::conv2d(c, x, w, b, p, kernels::ConvEpilogue::SiLU);
      const Tensor r = c.randn(plain.shape());
      const Tensor want = kernels::binary(c, plain, r, BinaryOp::Add);
      const kernels::PackedConvWeights packed(w, q.groups);
      kernels::ConvFusion f;
      f.packed = &packed;
      INFO("C " << q.C << " H " << q.H << " k " << q.k << " s " << q.s << " groups " << q.groups << ", threads " << threads);
      CHECK(same(kernels::conv2d(c, x, w, b, p, kernels::ConvEpilogue::SiLU, f), plain));
      f.residual = &r;
      CHECK(same(kernels::conv2d(c, x, w, b, p, kernels::ConvEpilogue::SiLU, f), want));
      f.packed = nullptr;
      CHECK(same(kernels::conv2d(c, x, w, b, p, kernels::ConvEpilogue::SiLU, f), want));
      // the residual must really be added: with it the output differs from the plain conv
      CHECK_FALSE(same(want, plain));
    }
  struct DCase { int64_t C, H, OC; };  // tiled (17 tiles), tiled with row blocks (5 tiles, OC 128), whole-matrix
  for (const DCase& d : {DCase{64, 80, 32}, DCase{64, 40, 128}, DCase{16, 12, 24}})
    for (int threads : {1, 2}) {
      Context c(threads, 52);
      const int64_t H = d.H;
      const Tensor x = c.randn({2, d.C, H, H}), w = c.randn({d.OC, d.C, 3, 3}), b = c.randn({d.OC});
      const int64_t OH = (H - 1) / 2 + 1;
      const Tensor off = c.uniform({2, 18, OH, OH}, -2, 2), mask = c.uniform({2, 9, OH, OH}, 0, 1);
      DeformConv2dParams p;
      p.stride = {2, 2};
      p.padding = {1, 1};
      const Tensor plain = kernels::deform_conv2d(c, x, off, mask, w, b, p, kernels::ConvEpilogue::SiLU);
      const Tensor r = c.randn(plain.shape());
      const kernels::PackedConvWeights packed(w, 1);
      kernels::ConvFusion f;
      f.packed = &packed;
      f.residual = &r;
      INFO("deform C " << d.C << " H " << H << " OC " << d.OC << ", threads " << threads);
      CHECK(same(kernels::deform_conv2d(c, x, off, mask, w, b, p, kernels::ConvEpilogue::SiLU, f),
                 kernels::binary(c, plain, r, BinaryOp::Add)));
    }
  Context c(1, 53);
  const Tensor x = c.randn({1, 8, 20, 20}), w = c.randn({8, 8, 3, 3}), w2 = c.randn({8, 8, 3, 3});
  Conv2dParams p;
  p.padding = {1, 1};
  const kernels::PackedConvWeights other(w2, 1);
  kernels::ConvFusion f;
  f.packed = &other;
  REQUIRE_THROWS_WITH(kernels::conv2d(c, x, w, Tensor(), p, kernels::ConvEpilogue::None, f),
                      Contains("conv2d") && Contains("packed weights") && Contains("[8,8,3,3]"));
  const Tensor bad = c.randn({1, 8, 10, 10});
  kernels::ConvFusion fr;
  fr.residual = &bad;
  REQUIRE_THROWS_WITH(kernels::conv2d(c, x, w, Tensor(), p, kernels::ConvEpilogue::None, fr),
                      Contains("residual") && Contains("[1,8,20,20]"));
  REQUIRE_THROWS_WITH(kernels::PackedConvWeights(w.to(DType::F64), 1), Contains("PackedConvWeights") && Contains("float32"));
}

// The inference variants with a Context (threads split the work) give the very values of the
// plain kernels the autograd ops use: concat, nearest upsampling, channel mean + max in one pass,
// and the spatial mean of channel attention.
TEST_CASE("threaded concat, upsample (and its backward), channel_mean_max and spatial_mean equal the plain kernels bit for bit", "[ops][forward]") {
  for (int threads : {1, 2}) {
    Context c(threads, 31);
    const Tensor a = c.randn({2, 24, 50, 50}), b = c.randn({2, 40, 50, 50}), d = c.randn({2, 3, 50, 50});
    for (int64_t axis : {1, 0, 3}) {
      const Tensor bb = axis == 1 ? b : axis == 0 ? c.randn({5, 24, 50, 50}) : c.randn({2, 24, 50, 7});
      const Tensor want = kernels::concat({a, bb}, axis), got = kernels::concat(c, {a, bb}, axis);
      REQUIRE(want.shape() == got.shape());
      CHECK(std::memcmp(want.raw_data(), got.raw_data(), want.numel() * 4) == 0);
    }
    const Tensor nc = kernels::concat({a, b.slice(1, 3, 20), d}, 1);  // a non-contiguous input
    const Tensor ncg = kernels::concat(c, {a, b.slice(1, 3, 20), d}, 1);
    CHECK(std::memcmp(nc.raw_data(), ncg.raw_data(), nc.numel() * 4) == 0);
    for (int64_t s : {2, 3}) {
      const Tensor u1 = kernels::upsample_nearest(a, s), u2 = kernels::upsample_nearest(c, a, s);
      REQUIRE(u1.shape() == u2.shape());
      CHECK(std::memcmp(u1.raw_data(), u2.raw_data(), u1.numel() * 4) == 0);
    }
    // 2 x 37 x 66 x 70 = 341,880 values: above tiling::kCopyParallelMin (262,144), so split over threads
    constexpr int64_t H = 66, W = 70;
    Tensor x = c.randn({2, 37, H, W});
    x.data<float>()[5] = std::nanf("");  // NaN propagates into the max as in max()
    for (int64_t ch = 0; ch < 37; ++ch) x.data<float>()[(37 + ch) * H * W + 7] = -0.0f;  // image 1, position 7: mean +0
    const Tensor want = kernels::concat({kernels::mean(x, {1}, true), kernels::max(x, {1}, true)}, 1);
    const Tensor got = kernels::channel_mean_max(c, x);
    REQUIRE(got.shape() == Shape{2, 2, H, W});
    CHECK(std::memcmp(want.raw_data(), got.raw_data(), want.numel() * 4) == 0);
    const Tensor sm = kernels::spatial_mean(c, x), sm_want = kernels::mean(x, {2, 3}, false);
    REQUIRE(sm.shape() == Shape{2, 37});
    CHECK(std::memcmp(sm.raw_data(), sm_want.raw_data(), sm.numel() * 4) == 0);
    CHECK(std::isnan(got.data<float>()[H * W + 5]));  // image 0, max channel, position 5
    // the training op's backward of nearest upsampling: planes over threads, the same sums
    for (int64_t sc : {2, 3}) {
      const Tensor gy = c.randn({2, 40, 30 * sc, 31 * sc});  // 2 x 40 planes: above the threaded size
      const Tensor b1 = kernels::upsample_nearest_backward(gy, sc), b2 = kernels::upsample_nearest_backward(c, gy, sc);
      REQUIRE(b2.shape() == Shape{2, 40, 30, 31});
      CHECK(std::memcmp(b1.raw_data(), b2.raw_data(), b1.numel() * 4) == 0);
    }
  }
}

// max_pool2d without argmax at stride 1 (inference, SPPF) takes the separable two-pass path; its
// values must be those of the windowed loop the training path (with argmax) runs.
TEST_CASE("max_pool2d separable inference path equals the windowed loop", "[ops][forward]") {
  struct Case { int64_t k, pad, H, W; };
  const Case cases[] = {{5, 2, 20, 20}, {5, 2, 7, 3}, {3, 1, 9, 12}, {3, 0, 6, 5}, {1, 0, 4, 4}};
  for (const Case& q : cases)
    for (int threads : {1, 2}) {
      Context c(threads, 41);
      const Tensor x = c.randn({2, 5, q.H, q.W});
      const Pool2dParams p{{q.k, q.k}, {1, 1}, {q.pad, q.pad}};
      std::vector<int64_t> am;
      const Tensor want = kernels::max_pool2d(c, x, p, &am), got = kernels::max_pool2d(c, x, p);
      REQUIRE(want.shape() == got.shape());
      INFO("k " << q.k << " pad " << q.pad << " " << q.H << "x" << q.W << ", threads " << threads);
      CHECK(std::memcmp(want.raw_data(), got.raw_data(), want.numel() * 4) == 0);
    }
}

// A NaN sampling offset (a diverged training run) samples nothing: zero, never an index made from
// floor(NaN). Tiled path (1 and 2 threads) and whole-matrix path.
TEST_CASE("deform_conv2d with NaN offsets reads no memory outside the input", "[deform_conv2d]") {
  for (int64_t H : {40, 10})
    for (int threads : {1, 2}) {
      Context c(threads, 5);
      const Tensor x = c.randn({1, 8, H, H}), w = c.randn({4, 8, 3, 3}), bias = c.randn({4});
      Tensor off = c.uniform({1, 18, H, H}, -1, 1);
      for (int64_t i = 0; i < off.numel(); ++i) off.data<float>()[i] = std::nanf("");
      DeformConv2dParams p;
      p.padding = {1, 1};
      const Tensor y = kernels::deform_conv2d(c, x, off, Tensor(), w, bias, p);
      bool all_bias = true;
      for (int64_t o = 0; o < 4; ++o)
        for (int64_t i = 0; i < H * H; ++i) all_bias = all_bias && y.data<float>()[o * H * H + i] == bias.data<float>()[o];
      CHECK(all_bias);
    }
}

TEST_CASE("elementwise forward values match the formulas", "[ops][forward]") {
  Context c;
  Tensor x = Tensor::from_data({5}, std::vector<double>{-3.0, -0.5, 0.0, 0.7, 40.0});
  auto check = [&](UnaryOp op, UnaryArgs a, auto f) {
    Tensor y = kernels::unary(c, x, op, a);
    for (int64_t i = 0; i < 5; ++i) CHECK(y.at({i}) == Approx(f(x.at({i}))).margin(1e-15));
  };
  check(UnaryOp::Neg, {}, [](double v) { return -v; });
  check(UnaryOp::Exp, {}, [](double v) { return std::exp(v); });
  check(UnaryOp::Sigmoid, {}, [](double v) { return 1 / (1 + std::exp(-v)); });
  check(UnaryOp::SiLU, {}, [](double v) { return v / (1 + std::exp(-v)); });
  check(UnaryOp::ReLU, {}, [](double v) { return v > 0 ? v : 0; });
  check(UnaryOp::Atan, {}, [](double v) { return std::atan(v); });
  check(UnaryOp::Pow, {2, 0}, [](double v) { return v * v; });
  check(UnaryOp::Clamp, {-1, 1}, [](double v) { return std::min(1.0, std::max(-1.0, v)); });
  check(UnaryOp::Affine, {2, 1}, [](double v) { return 2 * v + 1; });
  // Sigmoid stays finite far out.
  Tensor big = kernels::unary(c, Tensor::from_data({2}, std::vector<float>{-1000, 1000}), UnaryOp::Sigmoid);
  CHECK(big.at({0}) == 0.0);
  CHECK(big.at({1}) == 1.0);
  Tensor a = Tensor::from_data({2, 1}, std::vector<double>{1, 2}), b = Tensor::from_data({3}, std::vector<double>{10, 20, 30});
  CHECK(kernels::binary(c, a, b, BinaryOp::Add).to_vector() == std::vector<double>{11, 21, 31, 12, 22, 32});
  CHECK(kernels::binary(c, a, b, BinaryOp::Sub).to_vector() == std::vector<double>{-9, -19, -29, -8, -18, -28});
  CHECK(kernels::binary(c, b, a, BinaryOp::Div).to_vector() == std::vector<double>{10, 20, 30, 5, 10, 15});
}

// The float32 sigmoid / SiLU (forward and SiLU backward) use their own vectorisable exp
// (libnn/src/kernels/math_inl.h); float64 keeps std::exp. Dense sweep against float64.
TEST_CASE("float32 sigmoid and SiLU match float64 within 1e-6 over the whole range", "[ops][forward]") {
  Context c;
  std::vector<float> v;
  for (double t = -120; t <= 120; t += 0.00731) v.push_back(static_cast<float>(t));
  for (float e : {-88.75f, -88.7f, -87.3f, -1e-8f, 0.f, 1e-8f, 87.3f, 88.7f, 89.f, 1e4f, -1e4f}) v.push_back(e);
  const int64_t n = static_cast<int64_t>(v.size());
  const Tensor x = Tensor::from_data({n}, v);
  const Tensor sg = kernels::unary(c, x, UnaryOp::Sigmoid), si = kernels::unary(c, x, UnaryOp::SiLU);
  const Tensor gy = Tensor::from_data({n}, std::vector<float>(v.size(), 1.0f));
  const Tensor dsi = kernels::unary_backward(c, x, si, gy, UnaryOp::SiLU);
  double worst_sg = 0, worst_si = 0, worst_dsi = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double xd = v[i], s = 1 / (1 + std::exp(-xd));
    const double ref_sg = s, ref_si = xd * s, ref_dsi = s * (1 + xd * (1 - s));
    // relative error; below 1e-30 (x < -67: activations no network produces) absolute
    auto rel = [](double got, double want) { return std::abs(got - want) / std::max(std::abs(want), 1e-30); };
    worst_sg = std::max(worst_sg, rel(sg.data<float>()[i], ref_sg));
    worst_si = std::max(worst_si, rel(si.data<float>()[i], ref_si));
    // SiLU' crosses zero at x = -1.28 where 1 + x(1-s) cancels in float: absolute there (|SiLU'| < 1)
    worst_dsi = std::max(worst_dsi, std::abs(dsi.data<float>()[i] - ref_dsi) / std::max(std::abs(ref_dsi), 1.0));
  }
  INFO("worst relative error: sigmoid " << worst_sg << ", SiLU " << worst_si << ", SiLU' " << worst_dsi);
  CHECK(worst_sg < 1e-6);
  CHECK(worst_si < 1e-6);
  CHECK(worst_dsi < 1e-6);
}

// A NaN logit stays NaN through the float32 exp (the trainer's non-finite-loss check depends on it), and the
// NaN never reaches exp's float-to-int conversion (undefined behaviour; the sanitizer build caught it there).
TEST_CASE("float32 sigmoid and focal BCE keep a NaN input NaN", "[ops][forward]") {
  Context c;
  const float qnan = std::numeric_limits<float>::quiet_NaN();
  const Tensor x = Tensor::from_data({4}, std::vector<float>{qnan, 0.0f, -qnan, 3.0f});
  const Tensor sg = kernels::unary(c, x, UnaryOp::Sigmoid);
  CHECK(std::isnan(sg.data<float>()[0]));
  CHECK(sg.data<float>()[1] == 0.5f);
  CHECK(std::isnan(sg.data<float>()[2]));
  CHECK(std::abs(sg.data<float>()[3] - 1 / (1 + std::exp(-3.0))) < 1e-6);
  const Tensor l = kernels::focal_bce(c, x, Tensor::full({4}, 1.0f, DType::F32), /*gamma=*/1.5, /*alpha=*/0.25);
  CHECK(std::isnan(l.data<float>()[0]));
  CHECK(std::isfinite(l.data<float>()[1]));
  CHECK(std::isnan(l.data<float>()[2]));
}

// The BCE losses' float path (log1p and exp without libm calls, so the loops vectorise) against
// float64 over the whole range of logits, both targets: every element within 1e-6 of its larger term
// (for t = 0 and x < 0 the two terms cancel in any float formula).
TEST_CASE("float32 BCE with logits matches float64 over the whole range", "[loss][forward]") {
  Context c;
  std::vector<float> v;
  for (double t = -100; t <= 100; t += 0.00913) v.push_back(static_cast<float>(t));
  for (float e : {-88.75f, -87.3f, -17.0f, -1e-8f, 0.f, 1e-8f, 17.0f, 87.3f, 88.7f, 1e4f, -1e4f}) v.push_back(e);
  const int64_t n = static_cast<int64_t>(v.size());
  const Tensor x = Tensor::from_data({n}, v);
  for (float target : {0.0f, 1.0f}) {
    const Tensor t = Tensor::full({n}, target, DType::F32);
    const Tensor l = kernels::bce_with_logits(c, x, t, Tensor(), Tensor());
    double worst = 0;
    for (int64_t i = 0; i < n; ++i) {
      const double xd = v[i];
      const double nls = std::log1p(std::exp(-std::abs(xd))) + std::max(-xd, 0.0);  // -log(sigmoid(x))
      const double want = (1 - target) * xd + nls;
      // relative to the larger term: (1 - t) x + nls cancels for t = 0, x < 0 in any float formula
      const double scale = std::max({std::abs(want), std::abs((1 - target) * xd), nls, 1e-30});
      worst = std::max(worst, std::abs(l.data<float>()[i] - want) / scale);
    }
    INFO("target " << target << ": worst relative error " << worst);
    CHECK(worst < 1e-6);
  }
}

TEST_CASE("reductions - softmax and concat forward values", "[ops][forward]") {
  Context c;
  Tensor x = Tensor::from_data({2, 3}, std::vector<double>{1, 5, 3, -2, 0, 4});
  CHECK(kernels::sum(x, {}, false).item() == 11);
  CHECK(kernels::sum(x, {0}, false).to_vector() == std::vector<double>{-1, 5, 7});
  CHECK(kernels::mean(x, {1}, true).shape() == Shape{2, 1});
  CHECK(kernels::mean(x, {1}, false).to_vector() == std::vector<double>{3, 2.0 / 3.0});
  std::vector<int64_t> am;
  CHECK(kernels::max(x, {1}, false, &am).to_vector() == std::vector<double>{5, 4});
  CHECK(am == std::vector<int64_t>{1, 5});
  CHECK(kernels::max(x.transpose(0, 1), {1}, false, &am).to_vector() == std::vector<double>{1, 5, 4});
  CHECK(am == std::vector<int64_t>{0, 2, 5});  // row-major flat indices over the view's shape
  Tensor sm = kernels::softmax(x, 1);
  CHECK(kernels::sum(sm, {1}, false).to_vector()[0] == Approx(1.0));
  CHECK(sm.at({0, 1}) == Approx(std::exp(5.0) / (std::exp(1.0) + std::exp(5.0) + std::exp(3.0))));
  Tensor ls = kernels::log_softmax(x, 0);
  CHECK(ls.at({1, 2}) == Approx(4 - std::log(std::exp(3.0) + std::exp(4.0))));
  Tensor cat = kernels::concat({x, x.slice(1, 0, 1)}, 1);
  CHECK(cat.to_vector() == std::vector<double>{1, 5, 3, 1, -2, 0, 4, -2});
  Tensor lin = kernels::linear(c, x, Tensor::from_data({1, 3}, std::vector<double>{1, 1, 1}),
                               Tensor::from_data({1}, std::vector<double>{0.5}));
  CHECK(lin.to_vector() == std::vector<double>{9.5, 2.5});
}

// mean / sum / max have a fast path for contiguous inputs whose reduced axes are adjacent
// ((B,C,H,W) over {1} or {2,3}); every path must give the naive result bit for bit, argmax included.
TEST_CASE("reductions over adjacent axes equal a naive loop exactly on both paths", "[ops][forward]") {
  Context c;
  const Tensor x = c.uniform({2, 5, 3, 4}, -2, 2);
  const float* px = x.data<float>();
  auto at = [&](int64_t b, int64_t ch, int64_t h, int64_t w) { return ((b * 5 + ch) * 3 + h) * 4 + w; };
  // over channels (spatial attention)
  std::vector<float> mean1, max1;
  std::vector<int64_t> arg1;
  for (int64_t b = 0; b < 2; ++b)
    for (int64_t h = 0; h < 3; ++h)
      for (int64_t w = 0; w < 4; ++w) {
        double acc = 0;
        float best = -INFINITY;
        int64_t bi = -1;
        for (int64_t ch = 0; ch < 5; ++ch) {
          const float v = px[at(b, ch, h, w)];
          acc += v;
          if (bi < 0 || v > best) best = v, bi = at(b, ch, h, w);
        }
        mean1.push_back(static_cast<float>(acc / 5));
        max1.push_back(best);
        arg1.push_back(bi);
      }
  // over H,W (channel attention)
  std::vector<float> mean23;
  for (int64_t bc = 0; bc < 10; ++bc) {
    double acc = 0;
    for (int64_t i = 0; i < 12; ++i) acc += px[bc * 12 + i];
    mean23.push_back(static_cast<float>(acc / 12));
  }
  auto floats = [](const Tensor& t) { return std::vector<float>(t.data<float>(), t.data<float>() + t.numel()); };
  // contiguous (fast path) and the same values through a non-contiguous view (generic path)
  const Tensor xv = x.permute({0, 1, 3, 2}).contiguous().permute({0, 1, 3, 2});
  REQUIRE(!xv.is_contiguous());
  for (const Tensor* in : {&x, &xv}) {
    std::vector<int64_t> am;
    CHECK(floats(kernels::mean(*in, {1}, true)) == mean1);
    CHECK(floats(kernels::max(*in, {1}, true, &am)) == max1);
    if (in == &x) CHECK(am == arg1);
    CHECK(floats(kernels::mean(*in, {2, 3}, false)) == mean23);
  }
  CHECK(kernels::mean(x, {1}, true).shape() == Shape{2, 1, 3, 4});
  CHECK(kernels::sum(x, {3}, false).shape() == Shape{2, 5, 3});
  CHECK(kernels::sum(x, {}, false).item() == Approx(kernels::sum(xv, {}, false).item()).epsilon(0));
}

TEST_CASE("tape frees intermediate gradients and keeps leaf gradients", "[autograd]") {
  GradContext c;
  Var a(Tensor::from_data({3}, std::vector<double>{1, 2, 3}), true);
  Var b = mul(c, a, a);  // a^2
  Var l = sum(c, b);
  c.backward(l);
  CHECK(a.grad().to_vector() == std::vector<double>{2, 4, 6});
  CHECK_FALSE(b.grad().defined());
  CHECK(c.tape()->size() == 0);
  // Without grad mode nothing is recorded.
  {
    NoGradGuard ng(c);
    Var d = mul(c, a, a);
    CHECK_FALSE(d.requires_grad());
  }
  CHECK(c.tape()->size() == 0);
  // Gradients accumulate across backward passes until zeroed (gradient accumulation).
  c.backward(sum(c, mul(c, a, a)));
  CHECK(a.grad().to_vector() == std::vector<double>{4, 8, 12});
  REQUIRE_THROWS_WITH(c.backward(mul(c, a, a)), Contains("not a scalar"));
}

// Every tape entry carries the OpId of the op that recorded it (the table generated from ops.def),
// and a profile set on the tape counts each op's backward closures.
TEST_CASE("the tape records each entry's op and profiles backward by op", "[autograd]") {
  GradContext c(1, 5);
  Var x(c.randn({1, 2, 5, 5}), true), w(c.randn({3, 2, 3, 3}), true);
  Var y = silu(c, conv2d(c, x, w, Var(), Conv2dParams{}));
  Var l = sum(c, mul(c, y, y));
  const std::vector<OpId> ops = c.tape()->ops();
  REQUIRE(ops.size() == 4);
  CHECK(std::string(op_name(ops[0])) == "conv2d");
  CHECK(std::string(op_name(ops[1])) == "silu");
  CHECK(std::string(op_name(ops[2])) == "mul");
  CHECK(std::string(op_name(ops[3])) == "sum");
  CHECK(std::string(op_name(OpId::count)) == "?");
  TapeProfile prof;
  c.tape()->set_profile(&prof);
  c.backward(l);
  CHECK(prof.calls[int(OpId::conv2d)] == 1);
  CHECK(prof.calls[int(OpId::silu)] == 1);
  CHECK(prof.calls[int(OpId::deform_conv2d)] == 0);
  CHECK(prof.ms[int(OpId::conv2d)] >= 0);
  // the registry's names are the table's, in the same order
  REQUIRE(op_registry().size() == size_t(kOpCount));
  for (int i = 0; i < kOpCount; ++i) CHECK(op_registry()[i].name == std::string(op_name(OpId(i))));
}

// The training executor's fused BN + SiLU (one op, the normalised values recomputed in backward)
// against the two ops it replaces, batch_norm2d (training) then silu: the same output, input,
// gamma and beta gradients and running statistics, bit for bit, on 1 and 2 threads (the float32
// path the model trains on; the float64 gradient check covers the formulas).
TEST_CASE("batch_norm2d_silu equals batch_norm2d then silu bit for bit", "[ops][batch_norm]") {
  auto same = [](const Tensor& a, const Tensor& b) {
    return a.shape() == b.shape() && a.dtype() == b.dtype() &&
           std::memcmp(a.raw_data(), b.raw_data(), a.numel() * dtype_size(a.dtype())) == 0;
  };
  for (int threads : {1, 2}) {
    GradContext c(threads, 101);
    const Tensor x0 = c.uniform({4, 6, 9, 11}, -4, 4), gy = c.randn({4, 6, 9, 11});
    const Tensor g0 = c.uniform({6}, 0.5, 1.5), b0 = c.randn({6});
    Tensor rm1 = c.randn({6}), rv1 = c.uniform({6}, 0.5, 2), rm2 = rm1.clone(), rv2 = rv1.clone();
    Var x1(x0.clone(), true), ga1(g0.clone(), true), be1(b0.clone(), true);
    Var x2(x0.clone(), true), ga2(g0.clone(), true), be2(b0.clone(), true);
    GradContext c1(threads, 1), c2(threads, 1);  // one tape each: a backward pass clears its tape
    const Var fused = batch_norm2d_silu(c1, x1, ga1, be1, rm1, rv1, BatchNormParams{});
    const Var plain = silu(c2, batch_norm2d(c2, x2, ga2, be2, rm2, rv2, BatchNormParams{}, true));
    INFO("threads " << threads);
    CHECK(same(fused.value(), plain.value()));
    CHECK(same(rm1, rm2));
    CHECK(same(rv1, rv2));
    c1.backward(sum(c1, mul(c1, fused, Var(gy))));
    c2.backward(sum(c2, mul(c2, plain, Var(gy))));
    REQUIRE(x1.grad().defined());
    REQUIRE(x2.grad().defined());
    CHECK(same(x1.grad(), x2.grad()));
    CHECK(same(ga1.grad(), ga2.grad()));
    CHECK(same(be1.grad(), be2.grad()));
    CHECK_FALSE(same(x1.grad(), gy));  // the gradient really went through the op
  }
}

namespace {
// Two threads standing for two processes of a data-parallel run: the Context stat reducer of each sums
// its values with the other's (a two-party allreduce), as the MPI Comm does across processes.
class TwoPartySum {
 public:
  void operator()(double* v, int64_t n) {
    std::unique_lock<std::mutex> lk(m_);
    cv_.wait(lk, [&] { return reading_ == 0; });  // the previous round has been read by both
    if (arrived_ == 0) acc_.assign(v, v + n);
    else for (int64_t i = 0; i < n; ++i) acc_[static_cast<size_t>(i)] += v[i];
    const int64_t round = round_;
    if (++arrived_ == 2) {
      arrived_ = 0, reading_ = 2, ++round_;
      cv_.notify_all();
    } else {
      cv_.wait(lk, [&] { return round_ != round; });
    }
    std::copy(acc_.begin(), acc_.end(), v);
    if (--reading_ == 0) cv_.notify_all();
  }

 private:
  std::mutex m_;
  std::condition_variable cv_;
  std::vector<double> acc_;
  int arrived_ = 0, reading_ = 0;
  int64_t round_ = 0;
};
}  // namespace

// Synchronized BN (Context::set_stat_reducer): two halves of a batch normalised with the statistics of
// the whole batch, in two contexts whose reducer sums over both, give what one context computes on the
// whole batch: outputs, running statistics and input gradients; gamma's and beta's gradients stay each
// half's own and add up to the whole batch's (the data-parallel gradient sum adds them). Float64, so the
// only difference, the order of the partial sums, stays at 1e-12.
TEST_CASE("synchronized batch_norm2d over two halves equals one batch", "[ops][batch_norm][distributed]") {
  auto close = [](const Tensor& a, const Tensor& b) {
    const auto x = a.to_vector(), y = b.to_vector();
    if (x.size() != y.size()) return false;
    double scale = 1e-300, d = 0;
    for (size_t i = 0; i < x.size(); ++i) scale = std::max(scale, std::abs(x[i])), d = std::max(d, std::abs(x[i] - y[i]));
    return d <= 1e-12 * scale;
  };
  for (bool fused : {false, true}) {
    INFO((fused ? "batch_norm2d_silu" : "batch_norm2d"));
    GradContext c(1, 7);
    const Tensor x0 = c.uniform({4, 3, 5, 6}, -3, 3, DType::F64), gy = c.randn({4, 3, 5, 6}, DType::F64);
    const Tensor g0 = c.uniform({3}, 0.5, 1.5, DType::F64), b0 = c.randn({3}, DType::F64);
    const Tensor rm0 = c.randn({3}, DType::F64), rv0 = c.uniform({3}, 0.5, 2, DType::F64);
    struct Part {
      Part(Tensor x_in, Tensor gy_in) : x(std::move(x_in)), gy(std::move(gy_in)) {}
      Tensor x, gy, rm, rv, y, gx, gg, gb;  // inputs; running statistics, output and gradients after the step
    };
    auto run = [&](Part& p, const Context::StatReducer& reduce) {
      GradContext ctx(1, 1);
      ctx.set_stat_reducer(reduce);
      Var x(p.x.clone(), true), ga(g0.clone(), true), be(b0.clone(), true);
      p.rm = rm0.clone(), p.rv = rv0.clone();
      const Var y = fused ? batch_norm2d_silu(ctx, x, ga, be, p.rm, p.rv, BatchNormParams{})
                          : batch_norm2d(ctx, x, ga, be, p.rm, p.rv, BatchNormParams{}, true);
      ctx.backward(sum(ctx, mul(ctx, y, Var(p.gy))));
      p.y = y.value(), p.gx = x.grad(), p.gg = ga.grad(), p.gb = be.grad();
    };
    Part whole(x0, gy);
    run(whole, nullptr);
    Part half[2] = {Part(x0.slice(0, 0, 2).clone(), gy.slice(0, 0, 2).clone()),
                    Part(x0.slice(0, 2, 4).clone(), gy.slice(0, 2, 4).clone())};
    TwoPartySum reducer;
    auto reduce = [&reducer](double* v, int64_t n) { reducer(v, n); };
    std::thread other([&] { run(half[1], reduce); });
    run(half[0], reduce);
    other.join();
    for (int h = 0; h < 2; ++h) {
      INFO("half " << h);
      CHECK(close(half[h].y, whole.y.slice(0, 2 * h, 2 * h + 2)));
      CHECK(close(half[h].gx, whole.gx.slice(0, 2 * h, 2 * h + 2)));
      CHECK(close(half[h].rm, whole.rm));
      CHECK(close(half[h].rv, whole.rv));
      CHECK_FALSE(close(half[h].gg, whole.gg));  // each half's own share ...
    }
    Tensor gg = half[0].gg.clone(), gb = half[0].gb.clone();
    gg.add_(half[1].gg), gb.add_(half[1].gb);
    CHECK(close(gg, whole.gg));  // ... adding up to the whole batch's
    CHECK(close(gb, whole.gb));
    // Without the reducer each half is normalised alone: a different result (the test can tell).
    Part alone(half[0].x, half[0].gy);
    run(alone, nullptr);
    CHECK_FALSE(close(alone.y, half[0].y));
  }
}
