// Reductions and softmax: forward kernel + recorded backward.
#include "nn/ops.h"
#include "nn/dispatch.h"
#include "record_inl.h"

namespace nn {

namespace {
// Shape of x with the reduced axes kept as size 1 (to broadcast a reduced gradient back).
Shape keepdim_shape(const Shape& s, const std::vector<int64_t>& axes) {
  Shape k = s;
  const int64_t nd = static_cast<int64_t>(s.size());
  if (axes.empty()) {
    for (auto& v : k) v = 1;
  } else {
    for (auto a : axes) k[wrap_axis(a, nd, "reduce")] = 1;
  }
  return k;
}
}  // namespace

Var sum(Context& ctx, const Var& x, std::vector<int64_t> axes, bool keepdim) {
  Tensor y = kernels::sum(x.value(), axes, keepdim);
  const Shape ks = keepdim_shape(x.shape(), axes);
  return record_op(ctx, OpId::sum, y, {&x}, [x, ks](const Tensor& gy) mutable {
    acc_owned(x, gy.reshape(ks).expand(x.shape()).clone());
  });
}

Var mean(Context& ctx, const Var& x, std::vector<int64_t> axes, bool keepdim) {
  Tensor y = kernels::mean(x.value(), axes, keepdim);
  const Shape ks = keepdim_shape(x.shape(), axes);
  const double n = static_cast<double>(x.value().numel()) / std::max<int64_t>(1, y.numel());
  return record_op(ctx, OpId::mean, y, {&x}, [&ctx, x, ks, n](const Tensor& gy) mutable {
    // gy / n at every position it averaged: attention's spatial and channel means in one pass
    Tensor g = kernels::broadcast_scaled(ctx, gy.reshape(ks), x.shape(), 1.0 / n);
    if (!g.defined()) g = kernels::unary(ctx, gy.reshape(ks).expand(x.shape()), UnaryOp::Affine, {1.0 / n, 0.0});
    acc_owned(x, std::move(g));
  });
}

Var max(Context& ctx, const Var& x, std::vector<int64_t> axes, bool keepdim) {
  auto argmax = std::make_shared<std::vector<int64_t>>();
  Tensor y = kernels::max(x.value(), axes, keepdim, argmax.get());
  return record_op(ctx, OpId::max, y, {&x}, [x, argmax](const Tensor& gy_in) mutable {
    Tensor gy = gy_in.contiguous().to(x.dtype());
    Tensor gx = Tensor::zeros(x.shape(), x.dtype());
    dispatch(gx.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
      const T* pg = gy.data<T>();
      T* po = gx.data<T>();
      for (size_t i = 0; i < argmax->size(); ++i) po[(*argmax)[i]] += pg[i];
    });
    acc_owned(x, gx);
  });
}

Var softmax(Context& ctx, const Var& x, int64_t axis) {
  Tensor y = kernels::softmax(x.value(), axis);
  return record_op(ctx, OpId::softmax, y, {&x}, [&ctx, x, y, axis](const Tensor& gy) mutable {
    // gx = y * (gy - sum(gy * y, axis))
    Tensor gyy = kernels::binary(ctx, gy, y, BinaryOp::Mul);
    Tensor s = kernels::sum(gyy, {axis}, true);
    acc_owned(x, kernels::binary(ctx, y, kernels::binary(ctx, gy, s, BinaryOp::Sub), BinaryOp::Mul));
  });
}

Var log_softmax(Context& ctx, const Var& x, int64_t axis) {
  Tensor y = kernels::log_softmax(x.value(), axis);
  return record_op(ctx, OpId::log_softmax, y, {&x}, [&ctx, x, y, axis](const Tensor& gy) mutable {
    // gx = gy - softmax * sum(gy, axis)
    Tensor s = kernels::sum(gy, {axis}, true);
    Tensor sm = kernels::unary(ctx, y, UnaryOp::Exp);
    acc_owned(x, kernels::binary(ctx, gy, kernels::binary(ctx, sm, s, BinaryOp::Mul), BinaryOp::Sub));
  });
}

}  // namespace nn
