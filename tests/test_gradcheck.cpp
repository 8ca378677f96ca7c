// Float64 numerical gradient checks for every op in nn/ops.def.
//
// For each case: y = f(inputs), L = sum(y * R) with a fixed random R; the analytic gradient of L
// (tape backward seeded with R) must match central differences (L(x+eps) - L(x-eps)) / 2eps for
// every element of every input that requires grad.
#include <catch2/catch.hpp>
#include <cmath>
#include <set>

#include "gradcheck.h"
#include "nn/dispatch.h"

using namespace nn;

namespace gradcheck {

std::vector<Case>& registry() {
  static std::vector<Case> r;
  return r;
}

double* element(const Tensor& t, int64_t flat) {
  int64_t off = 0;
  for (int64_t d = t.dim() - 1; d >= 0; --d) {
    const int64_t i = flat % t.size(d);
    flat /= t.size(d);
    off += i * t.stride(d);
  }
  return t.data<double>() + off;
}

}  // namespace gradcheck

namespace {

using gradcheck::Case;

// Uniform float64 input in [lo, hi].
Var U(Context& c, const Shape& s, double lo = -1, double hi = 1, bool grad = true) {
  return Var(c.uniform(s, lo, hi, DType::F64), grad);
}
// Same, but stored transposed (last two axes swapped): a non-contiguous view.
Var UT(Context& c, const Shape& s, double lo = -1, double hi = 1) {
  Shape t = s;
  std::swap(t[t.size() - 1], t[t.size() - 2]);
  return Var(c.uniform(t, lo, hi, DType::F64).transpose(-1, -2), true);
}
// Values spread away from each other (no ties for max / max_pool): a shuffled ramp plus noise.
Var Distinct(Context& c, const Shape& s) {
  Tensor t = Tensor::empty(s, DType::F64);
  std::vector<double> v(t.numel());
  for (size_t i = 0; i < v.size(); ++i) v[i] = 0.01 * static_cast<double>(i);
  std::shuffle(v.begin(), v.end(), c.rng());
  for (size_t i = 0; i < v.size(); ++i) t.data<double>()[i] = v[i] - 0.005 * v.size();
  return Var(t, true);
}
Var Const(const Tensor& t) { return Var(t, false); }

Conv2dParams conv(int64_t s, int64_t p, int64_t d, int64_t g) {
  Conv2dParams c;
  c.stride = {s, s};
  c.padding = {p, p};
  c.dilation = {d, d};
  c.groups = g;
  return c;
}

using Ins = std::vector<Var>;
#define IN(body) [](Context & c) -> Ins { return body; }
#define FW(body) [](Context & c, const Ins& x) -> Var { return body; }

// ---- elementwise ----
GRADCHECK("add", "broadcast (3,1,5)+(4,5)", IN((Ins{U(c, {3, 1, 5}), U(c, {4, 5})})), FW(add(c, x[0], x[1])));
GRADCHECK("add", "non-contiguous + same shape", IN((Ins{UT(c, {3, 4}), U(c, {3, 4})})), FW(add(c, x[0], x[1])));
GRADCHECK("sub", "broadcast (2,3,4)-(3,1)", IN((Ins{U(c, {2, 3, 4}), U(c, {3, 1})})), FW(sub(c, x[0], x[1])));
GRADCHECK("mul", "broadcast (2,1,4)*(3,4) non-contiguous", IN((Ins{U(c, {2, 1, 4}), UT(c, {3, 4})})),
          FW(mul(c, x[0], x[1])));
GRADCHECK("mul", "channel attention scale (2,3,4,5)*(2,3,1,1)", IN((Ins{U(c, {2, 3, 4, 5}), U(c, {2, 3, 1, 1})})),
          FW(mul(c, x[0], x[1])));
GRADCHECK("mul", "spatial attention map (2,1,4,5)*(2,3,4,5)", IN((Ins{U(c, {2, 1, 4, 5}), U(c, {2, 3, 4, 5})})),
          FW(mul(c, x[0], x[1])));
GRADCHECK("mul", "same input twice", IN((Ins{U(c, {5, 3})})), FW(mul(c, x[0], x[0])));
GRADCHECK("div", "broadcast, divisor away from 0", IN((Ins{U(c, {2, 3, 4}), U(c, {4}, 0.5, 2.0)})), FW(div(c, x[0], x[1])));
GRADCHECK("neg", "3-d", IN((Ins{U(c, {2, 3, 4})})), FW(neg(c, x[0])));
GRADCHECK("exp", "non-contiguous", IN((Ins{UT(c, {3, 5})})), FW(exp(c, x[0])));
GRADCHECK("log", "positive inputs", IN((Ins{U(c, {4, 3}, 0.2, 3.0)})), FW(log(c, x[0])));
GRADCHECK("pow", "p = 2.5 on positive base", IN((Ins{U(c, {3, 4}, 0.3, 2.0)})), FW(pow(c, x[0], 2.5)));
GRADCHECK("pow", "p = 2 on signed base", IN((Ins{U(c, {3, 4})})), FW(pow(c, x[0], 2.0)));
GRADCHECK("clamp", "bounds inside the range", IN((Ins{Distinct(c, {4, 6})})), FW(clamp(c, x[0], -0.055, 0.065)));
GRADCHECK("atan", "wide range", IN((Ins{U(c, {3, 4}, -3, 3)})), FW(atan(c, x[0])));
GRADCHECK("affine", "scale and shift", IN((Ins{UT(c, {3, 4})})), FW(affine(c, x[0], -1.7, 0.3)));
GRADCHECK("sigmoid", "wide range", IN((Ins{U(c, {2, 3, 4}, -6, 6)})), FW(sigmoid(c, x[0])));
GRADCHECK("silu", "wide range non-contiguous", IN((Ins{UT(c, {4, 5})})), FW(silu(c, x[0])));
GRADCHECK("relu", "values away from 0", IN((Ins{Distinct(c, {3, 7})})), FW(relu(c, affine(c, x[0], 1.0, 0.0025))));

// ---- reductions ----
GRADCHECK("sum", "all axes", IN((Ins{U(c, {2, 3, 4})})), FW(sum(c, x[0])));
GRADCHECK("sum", "axes {0,2} keepdim, non-contiguous", IN((Ins{UT(c, {2, 3, 4})})), FW(sum(c, x[0], {0, 2}, true)));
GRADCHECK("mean", "axis -1", IN((Ins{U(c, {3, 5})})), FW(mean(c, x[0], {-1})));
GRADCHECK("mean", "spatial (2,3) keepdim (GAP)", IN((Ins{U(c, {2, 3, 4, 5})})), FW(mean(c, x[0], {2, 3}, true)));
GRADCHECK("mean", "over channels keepdim (spatial attention)", IN((Ins{U(c, {2, 3, 4, 5})})), FW(mean(c, x[0], {1}, true)));
GRADCHECK("max", "over channels keepdim (spatial attention)", IN((Ins{Distinct(c, {2, 4, 3, 3})})),
          FW(max(c, x[0], {1}, true)));
GRADCHECK("max", "all axes", IN((Ins{Distinct(c, {3, 4})})), FW(max(c, x[0])));
GRADCHECK("softmax", "axis 1", IN((Ins{U(c, {2, 4, 3}, -2, 2)})), FW(softmax(c, x[0], 1)));
GRADCHECK("log_softmax", "axis -1 non-contiguous", IN((Ins{UT(c, {3, 5})})), FW(log_softmax(c, x[0], -1)));

// ---- shape ----
GRADCHECK("reshape", "non-contiguous input", IN((Ins{UT(c, {3, 4})})), FW(reshape(c, x[0], {2, -1})));
GRADCHECK("permute", "(0,2,3,1)", IN((Ins{U(c, {2, 3, 4, 2})})), FW(permute(c, x[0], {0, 2, 3, 1})));
GRADCHECK("slice", "step 2 on axis 1", IN((Ins{U(c, {2, 7, 3})})), FW(slice(c, x[0], 1, 1, 6, 2)));
GRADCHECK("slice", "negative start", IN((Ins{U(c, {4, 5})})), FW(slice(c, x[0], -1, -3, 5)));
GRADCHECK("concat", "three inputs on channels", IN((Ins{U(c, {2, 1, 3}), UT(c, {2, 3, 3}), U(c, {2, 2, 3})})),
          FW(concat(c, {x[0], x[1], x[2]}, 1)));
GRADCHECK("index_select", "repeated rows, non-contiguous input", IN((Ins{UT(c, {5, 3})})),
          FW(index_select(c, x[0], {4, 0, 2, 0, 4, 4})));
GRADCHECK("upsample_nearest", "x2", IN((Ins{U(c, {2, 3, 3, 4})})), FW(upsample_nearest(c, x[0], 2)));
GRADCHECK("upsample_nearest", "x3", IN((Ins{U(c, {1, 2, 2, 3})})), FW(upsample_nearest(c, x[0], 3)));

// ---- layers ----
GRADCHECK("max_pool2d", "k5 s1 p2 (SPPF)", IN((Ins{Distinct(c, {2, 2, 6, 7})})),
          FW(max_pool2d(c, x[0], Pool2dParams{{5, 5}, {1, 1}, {2, 2}})));
GRADCHECK("max_pool2d", "k3 s2 p1 odd size", IN((Ins{Distinct(c, {1, 3, 7, 5})})),
          FW(max_pool2d(c, x[0], Pool2dParams{{3, 3}, {2, 2}, {1, 1}})));
GRADCHECK("conv2d", "3x3 s1 p1 bias", IN((Ins{U(c, {2, 3, 5, 6}), U(c, {4, 3, 3, 3}), U(c, {4})})),
          FW(conv2d(c, x[0], x[1], x[2], conv(1, 1, 1, 1))));
GRADCHECK("conv2d", "3x3 s1 p0 groups 2 (input gradient as a convolution)",
          IN((Ins{U(c, {2, 4, 6, 5}), U(c, {6, 2, 3, 3}), U(c, {6})})), FW(conv2d(c, x[0], x[1], x[2], conv(1, 0, 1, 2))));
GRADCHECK("conv2d", "5x3 s1 padding 2x0", IN((Ins{U(c, {1, 3, 7, 6}), U(c, {2, 3, 5, 3})})),
          FW(conv2d(c, x[0], x[1], Var(), (Conv2dParams{{1, 1}, {2, 0}, {1, 1}, 1}))));
GRADCHECK("conv2d", "3x3 s2 p2 dilation 2 groups 2", IN((Ins{U(c, {2, 4, 7, 6}), U(c, {6, 2, 3, 3}), U(c, {6})})),
          FW(conv2d(c, x[0], x[1], x[2], conv(2, 2, 2, 2))));
GRADCHECK("conv2d", "1x1 direct path, no bias, non-contiguous input", IN((Ins{UT(c, {2, 5, 3, 4}), U(c, {3, 5, 1, 1})})),
          FW(conv2d(c, x[0], x[1], Var(), conv(1, 0, 1, 1))));
GRADCHECK("conv2d", "k6 s2 p2 (stem)", IN((Ins{U(c, {1, 3, 8, 8}), U(c, {2, 3, 6, 6})})),
          FW(conv2d(c, x[0], x[1], Var(), conv(2, 2, 1, 1))));
GRADCHECK("conv2d", "asymmetric kernel, stride and padding", IN((Ins{U(c, {1, 2, 6, 7}), U(c, {3, 2, 3, 2}), U(c, {3})})),
          FW(conv2d(c, x[0], x[1], x[2], (Conv2dParams{{2, 1}, {1, 0}, {1, 2}, 1}))));
GRADCHECK("deform_conv2d", "modulated 3x3 s1 p1",
          IN((Ins{U(c, {2, 2, 5, 6}), U(c, {2, 18, 5, 6}, -1.7, 1.7), U(c, {2, 9, 5, 6}, 0.1, 0.9), U(c, {3, 2, 3, 3}),
                  U(c, {3})})),
          FW(deform_conv2d(c, x[0], x[1], x[2], x[3], x[4], (DeformConv2dParams{{1, 1}, {1, 1}, {1, 1}}))));
GRADCHECK("deform_conv2d", "unmodulated (DCNv1) no bias",
          IN((Ins{U(c, {1, 3, 5, 5}), U(c, {1, 18, 5, 5}, -2, 2), U(c, {2, 3, 3, 3})})),
          FW(deform_conv2d(c, x[0], x[1], Var(), x[2], Var(), (DeformConv2dParams{{1, 1}, {1, 1}, {1, 1}}))));
GRADCHECK("deform_conv2d", "modulated s2 (DCNv2 downsampling), dilation 2",
          IN((Ins{U(c, {1, 2, 7, 8}), U(c, {1, 18, 4, 4}, -1.5, 1.5), U(c, {1, 9, 4, 4}, 0.1, 0.9), U(c, {2, 2, 3, 3}),
                  U(c, {2})})),
          FW(deform_conv2d(c, x[0], x[1], x[2], x[3], x[4], (DeformConv2dParams{{2, 2}, {2, 2}, {2, 2}}))));
GRADCHECK("batch_norm2d", "training statistics",
          IN((Ins{U(c, {3, 2, 3, 4}), U(c, {2}, 0.5, 1.5), U(c, {2}), Const(Tensor::zeros({2}, DType::F64)),
                  Const(Tensor::full({2}, 1.0, DType::F64))})),
          FW(batch_norm2d(c, x[0], x[1], x[2], x[3].mutable_value(), x[4].mutable_value(), BatchNormParams{}, true)));
GRADCHECK("batch_norm2d", "eval with running statistics",
          IN((Ins{U(c, {2, 3, 2, 3}), U(c, {3}, 0.5, 1.5), U(c, {3}), Const(c.uniform({3}, -0.5, 0.5, DType::F64)),
                  Const(c.uniform({3}, 0.5, 2.0, DType::F64))})),
          FW(batch_norm2d(c, x[0], x[1], x[2], x[3].mutable_value(), x[4].mutable_value(), BatchNormParams{}, false)));
GRADCHECK("batch_norm2d_silu", "training statistics, wide range",
          IN((Ins{U(c, {3, 2, 3, 4}, -3, 3), U(c, {2}, 0.5, 1.5), U(c, {2}), Const(Tensor::zeros({2}, DType::F64)),
                  Const(Tensor::full({2}, 1.0, DType::F64))})),
          FW(batch_norm2d_silu(c, x[0], x[1], x[2], x[3].mutable_value(), x[4].mutable_value(), BatchNormParams{})));
GRADCHECK("linear", "with bias", IN((Ins{U(c, {3, 5}), U(c, {4, 5}), U(c, {4})})), FW(linear(c, x[0], x[1], x[2])));
GRADCHECK("linear", "non-contiguous input, no bias", IN((Ins{UT(c, {3, 5}), U(c, {2, 5})})), FW(linear(c, x[0], x[1], Var())));
GRADCHECK("matmul", "2-d", IN((Ins{U(c, {3, 4}), UT(c, {4, 5})})), FW(matmul(c, x[0], x[1])));
GRADCHECK("matmul", "batched 3-d", IN((Ins{U(c, {2, 3, 4}), U(c, {2, 4, 2})})), FW(matmul(c, x[0], x[1])));

// ---- losses ----
GRADCHECK("bce_with_logits", "weight and pos_weight, mean",
          IN((Ins{U(c, {2, 3, 4}, -3, 3), Const(c.uniform({2, 3, 4}, 0, 1, DType::F64)),
                  Const(c.uniform({2, 3, 4}, 0.5, 2, DType::F64)), Const(c.uniform({3, 1}, 0.5, 3, DType::F64))})),
          FW(bce_with_logits(c, x[0], x[1].value(), x[2].value(), x[3].value(), Reduction::Mean)));
GRADCHECK("bce_with_logits", "no weights, no reduction", IN((Ins{U(c, {5, 3}, -4, 4), Const(c.uniform({5, 3}, 0, 1, DType::F64))})),
          FW(bce_with_logits(c, x[0], x[1].value(), Tensor(), Tensor(), Reduction::None)));
GRADCHECK("focal_bce", "gamma 1.5 alpha 0.25 mean", IN((Ins{U(c, {4, 5}, -4, 4), Const(c.uniform({4, 5}, 0, 1, DType::F64))})),
          FW(focal_bce(c, x[0], x[1].value(), 1.5, 0.25, Reduction::Mean)));
GRADCHECK("focal_bce", "gamma 2 sum, hard targets",
          IN((Ins{U(c, {3, 4}, -4, 4), Const(Tensor::from_data({3, 4}, std::vector<double>{0, 1, 1, 0, 0, 0, 1, 1, 0, 1, 0, 1}))})),
          FW(focal_bce(c, x[0], x[1].value(), 2.0, 0.25, Reduction::Sum)));
GRADCHECK("focal_bce", "gamma 0.7 alpha 0.5 mean (the general pow path)",
          IN((Ins{U(c, {4, 5}, -4, 4), Const(c.uniform({4, 5}, 0, 1, DType::F64))})),
          FW(focal_bce(c, x[0], x[1].value(), 0.7, 0.5, Reduction::Mean)));
GRADCHECK("ciou", "full alpha gradient, both boxes",
          IN((Ins{Var(Tensor::from_data({4, 4}, std::vector<double>{0.5, 0.5, 1.0, 1.2, 2.0, 1.0, 0.8, 0.6, 0.0, 0.0, 0.5, 0.5,
                                                                     3.0, 3.0, 1.0, 2.0}),
                      true),
                  Var(Tensor::from_data({4, 4}, std::vector<double>{0.6, 0.4, 1.1, 0.9, 2.9, 1.3, 0.7, 0.5, 0.1, 0.05, 2.0, 1.5,
                                                                     3.25, 2.7, 1.4, 1.7}),
                      true)})),
          FW(ciou(c, x[0], x[1], /*detach_alpha=*/false)));
GRADCHECK("dice_loss", "3 classes, one excluded",
          IN((Ins{Var(Tensor::from_data({1, 3, 2, 3}, std::vector<double>{0.3, -1.2, 2.0, 0.1, -0.4, 1.1,   //
                                                                           -0.2, 0.7, -1.5, 0.9, 0.4, -0.8,  //
                                                                           -2.0, -3.0, -1.5, -2.5, -1.2, -4.0}),
                      true),
                  Const(Tensor::from_data({1, 3, 2, 3}, std::vector<double>{1, 0, 1, 1, 0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0}))})),
          FW(dice_loss(c, x[0], x[1].value())));

double loss_of(Context& c, const Case& cs, const Ins& in, const Tensor& R) {
  NoGradGuard ng(c);
  Var y = cs.forward(c, in);
  Tensor yv = y.value().to(DType::F64).contiguous();
  double s = 0;
  for (int64_t i = 0; i < yv.numel(); ++i) s += yv.data<double>()[i] * R.data<double>()[i];
  return s;
}

}  // namespace

TEST_CASE("every op in ops.def has a gradient check", "[gradcheck][registry]") {
  std::set<std::string> covered;
  for (const auto& c : gradcheck::registry()) covered.insert(c.op);
  for (const auto& op : op_registry()) {
    INFO("op " << op.name << " (" << op.description << ") has no GRADCHECK case in tests/test_gradcheck.cpp");
    CHECK(covered.count(op.name) == 1);
  }
  // And no case names an op that does not exist.
  std::set<std::string> known;
  for (const auto& op : op_registry()) known.insert(op.name);
  for (const auto& c : gradcheck::registry()) {
    INFO("GRADCHECK case names unknown op " << c.op);
    CHECK(known.count(c.op) == 1);
  }
}

TEST_CASE("float64 central-difference gradient checks", "[gradcheck]") {
  for (const auto& cs : gradcheck::registry()) {
    DYNAMIC_SECTION(cs.op << ": " << cs.variant) {
      GradContext c(1, 1234);
      Ins in = cs.inputs(c);
      Var y = cs.forward(c, in);
      REQUIRE(y.requires_grad());
      Tensor R = c.uniform(y.shape(), -1, 1, DType::F64);
      c.backward(y, R);
      int checked = 0;
      for (size_t k = 0; k < in.size(); ++k) {
        if (!in[k].requires_grad()) continue;
        const Tensor& v = in[k].value();
        REQUIRE(in[k].grad().defined());
        const Tensor g = in[k].grad().contiguous();
        REQUIRE(g.shape() == v.shape());
        for (int64_t i = 0; i < v.numel(); ++i) {
          double* p = gradcheck::element(v, i);
          const double orig = *p;
          *p = orig + cs.eps;
          const double lp = loss_of(c, cs, in, R);
          *p = orig - cs.eps;
          const double lm = loss_of(c, cs, in, R);
          *p = orig;
          const double num = (lp - lm) / (2 * cs.eps);
          const double ana = g.data<double>()[i];
          INFO("input " << k << " " << v.str() << " element " << i << ": analytic " << ana << " numeric " << num);
          REQUIRE(std::abs(ana - num) <= cs.atol + cs.rtol * std::abs(num));
          ++checked;
        }
      }
      CHECK(checked > 0);
    }
  }
}
