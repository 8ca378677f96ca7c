// Elementwise ops: forward kernel + recorded backward.
#include "nn/ops.h"
#include "record_inl.h"

namespace nn {

namespace {
Var unary_op(Context& ctx, const Var& x, UnaryOp op, UnaryArgs args = {}) {
  Tensor y = kernels::unary(ctx, x.value(), op, args);
  // Only exp and sigmoid read the output in backward; the others read the input.
  const bool keep_y = op == UnaryOp::Exp || op == UnaryOp::Sigmoid;
  Tensor ys = keep_y ? y : Tensor();
  return record_op(ctx, y, {&x}, [&ctx, x, ys, op, args](const Tensor& gy) mutable {
    acc_owned(x, kernels::unary_backward(ctx, x.value(), ys.defined() ? ys : x.value(), gy, op, args));
  });
}
}  // namespace

Var neg(Context& ctx, const Var& x) { return unary_op(ctx, x, UnaryOp::Neg); }
Var exp(Context& ctx, const Var& x) { return unary_op(ctx, x, UnaryOp::Exp); }
Var log(Context& ctx, const Var& x) { return unary_op(ctx, x, UnaryOp::Log); }
Var pow(Context& ctx, const Var& x, double p) { return unary_op(ctx, x, UnaryOp::Pow, {p, 0}); }
Var clamp(Context& ctx, const Var& x, double lo, double hi) { return unary_op(ctx, x, UnaryOp::Clamp, {lo, hi}); }
Var atan(Context& ctx, const Var& x) { return unary_op(ctx, x, UnaryOp::Atan); }
Var affine(Context& ctx, const Var& x, double a, double b) { return unary_op(ctx, x, UnaryOp::Affine, {a, b}); }
Var sigmoid(Context& ctx, const Var& x) { return unary_op(ctx, x, UnaryOp::Sigmoid); }
Var silu(Context& ctx, const Var& x) { return unary_op(ctx, x, UnaryOp::SiLU); }
Var relu(Context& ctx, const Var& x) { return unary_op(ctx, x, UnaryOp::ReLU); }

Var add(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Add);
  return record_op(ctx, y, {&a, &b}, [a, b](const Tensor& gy) mutable {
    acc(a, reduce_to_shape(gy, a.shape()));
    acc(b, reduce_to_shape(gy, b.shape()));
  });
}

Var sub(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Sub);
  return record_op(ctx, y, {&a, &b}, [&ctx, a, b](const Tensor& gy) mutable {
    acc(a, reduce_to_shape(gy, a.shape()));
    if (b.requires_grad()) acc_owned(b, reduce_to_shape(kernels::unary(ctx, gy, UnaryOp::Neg), b.shape()));
  });
}

Var mul(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Mul);
  return record_op(ctx, y, {&a, &b}, [&ctx, a, b](const Tensor& gy) mutable {
    if (a.requires_grad()) acc_owned(a, reduce_to_shape(kernels::binary(ctx, gy, b.value(), BinaryOp::Mul), a.shape()));
    if (b.requires_grad()) acc_owned(b, reduce_to_shape(kernels::binary(ctx, gy, a.value(), BinaryOp::Mul), b.shape()));
  });
}

Var div(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::binary(ctx, a.value(), b.value(), BinaryOp::Div);
  return record_op(ctx, y, {&a, &b}, [&ctx, a, b, y](const Tensor& gy) mutable {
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
