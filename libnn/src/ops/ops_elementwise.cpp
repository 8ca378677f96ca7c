// Elementwise ops: forward kernel + recorded backward.
#include "nn/ops.h"
#include "record_inl.h"

namespace nn {

namespace {
Var unary_op(Context& ctx, const Var& x, OpId id, UnaryOp op, UnaryArgs args = {}) {
  Tensor y = kernels::unary(ctx, x.value(), op, args);
  // Only exp and sigmoid read the output in backward; the others read the input.
  const bool keep_y = op == UnaryOp::Exp || op == UnaryOp::Sigmoid;
  Tensor ys = keep_y ? y : Tensor();
  return record_op(ctx, id, y, {&x}, [&ctx, x, ys, op, args](const Tensor& gy) mutable {
    acc_owned(x, kernels::unary_backward(ctx, x.value(), ys.defined() ? ys : x.value(), gy, op, args));
  });
}
}  // namespace

Var neg(Context& ctx, const Var& x) { return unary_op(ctx, x, OpId::neg, UnaryOp::Neg); }
Var exp(Context& ctx, const Var& x) { return unary_op(ctx, x, OpId::exp, UnaryOp::Exp); }
Var log(Context& ctx, const Var& x) { return unary_op(ctx, x, OpId::log, UnaryOp::Log); }
Var pow(Context& ctx, const Var& x, double p) { return unary_op(ctx, x, OpId::pow, UnaryOp::Pow, {p, 0}); }
Var clamp(Context& ctx, const Var& x, double lo, double hi) { return unary_op(ctx, x, OpId::clamp, UnaryOp::Clamp, {lo, hi}); }
Var atan(Context& ctx, const Var& x) { return unary_op(ctx, x, OpId::atan, UnaryOp::Atan); }
Var affine(Context& ctx, const Var& x, double a, double b) { return unary_op(ctx, x, OpId::affine, UnaryOp::Affine, {a, b}); }
Var sigmoid(Context& ctx, const Var& x) { return unary_op(ctx, x, OpId::sigmoid, UnaryOp::Sigmoid); }
Var silu(Context& ctx, const Var& x) { return unary_op(ctx, x, OpId::silu, UnaryOp::SiLU); }
Var relu(Context& ctx, const Var& x) { return unary_op(ctx, x, OpId::relu, UnaryOp::ReLU); }

Var add(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Add);
  return record_op(ctx, OpId::add, y, {&a, &b}, [a, b](const Tensor& gy) mutable {
    acc(a, reduce_to_shape(gy, a.shape()));
    acc(b, reduce_to_shape(gy, b.shape()));
  });
}

Var sub(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Sub);
  return record_op(ctx, OpId::sub, y, {&a, &b}, [&ctx, a, b](const Tensor& gy) mutable {
    acc(a, reduce_to_shape(gy, a.shape()));
    if (b.requires_grad()) acc_owned(b, reduce_to_shape(kernels::unary(ctx, gy, UnaryOp::Neg), b.shape()));
  });
}

Var mul(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Mul);
  return record_op(ctx, OpId::mul, y, {&a, &b}, [&ctx, a, b](const Tensor& gy) mutable {
    // d a = sum over a's broadcast dims of gy * b; an attention scale's sum in one pass (mul_sum_to)
    auto grad_of = [&](const Var& self, const Var& other) {
      if (self.shape() != gy.shape()) {
        const Tensor other_full = other.value().shape() == gy.shape() ? other.value().contiguous() : Tensor();
        if (other_full.defined()) {
          Tensor g = kernels::mul_sum_to(ctx, gy.contiguous(), other_full, self.shape());
          if (g.defined()) return g;
        }
      }
      return reduce_to_shape(kernels::binary(ctx, gy, other.value(), BinaryOp::Mul), self.shape());
    };
    if (a.requires_grad()) acc_owned(a, grad_of(a, b));
    if (b.requires_grad()) acc_owned(b, grad_of(b, a));
  });
}

Var div(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Div);
  return record_op(ctx, OpId::div, y, {&a, &b}, [&ctx, a, b, y](const Tensor& gy) mutable {
    Tensor ga = kernels::binary(ctx, gy, b.value(), BinaryOp::Div);  // gy / b
    if (b.requires_grad()) {
      // d(a/b)/db = -(a/b)/b = -y/b
      Tensor gb = kernels::unary(ctx, kernels::binary(ctx, ga, y, BinaryOp::Mul), UnaryOp::Neg);
      acc_owned(b, reduce_to_shape(gb, b.shape()));
    }
    if (a.requires_grad()) acc_owned(a, reduce_to_shape(ga, a.shape()));
  });
}

}  // namespace nn
