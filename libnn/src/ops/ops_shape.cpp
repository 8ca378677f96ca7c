// Shape ops: reshape, permute and slice are views forward; backward scatters the gradient back.
#include <numeric>

#include "nn/ops.h"
#include "record_inl.h"

namespace nn {

Var reshape(Context& ctx, const Var& x, Shape shape) {
  Tensor y = x.value().reshape(std::move(shape));
  return record_op(ctx, OpId::reshape, y, {&x}, [x](const Tensor& gy) mutable { acc(x, gy.reshape(x.shape())); });
}

Var permute(Context& ctx, const Var& x, std::vector<int64_t> order) {
  Tensor y = x.value().permute(order);
  std::vector<int64_t> inverse(order.size());
  for (size_t i = 0; i < order.size(); ++i) inverse[wrap_axis(order[i], x.dim(), "permute")] = static_cast<int64_t>(i);
  return record_op(ctx, OpId::permute, y, {&x}, [x, inverse](const Tensor& gy) mutable { acc(x, gy.permute(inverse)); });
}

Var slice(Context& ctx, const Var& x, int64_t axis, int64_t start, int64_t end, int64_t step) {
  Tensor y = x.value().slice(axis, start, end, step);
  return record_op(ctx, OpId::slice, y, {&x}, [x, axis, start, end, step](const Tensor& gy) mutable {
    Tensor gx = Tensor::zeros(x.shape(), x.dtype());
    gx.slice(axis, start, end, step).copy_from(gy);
    acc_owned(x, gx);
  });
}

Var concat(Context& ctx, const std::vector<Var>& xs, int64_t axis) {
  std::vector<Tensor> vals;
  for (auto& v : xs) vals.push_back(v.value());
  Tensor y = kernels::concat(ctx, vals, axis);  // copies split over threads (equal values)
  if (!ctx.grad_enabled()) return Var(y);
  bool any = false;
  for (auto& v : xs) any = any || v.requires_grad();
  if (!any) return Var(y);
  const int64_t a = wrap_axis(axis, y.dim(), "concat");
  Var out = Var::op_output(y);
  ctx.tape()->record(OpId::concat, out, [xs, a](const Tensor& gy) mutable {
    int64_t at = 0;
    for (auto& v : xs) {
      const int64_t n = v.size(a);
      acc(v, gy.slice(a, at, at + n));
      at += n;
    }
  });
  return out;
}

Var index_select(Context& ctx, const Var& x, const std::vector<int64_t>& index) {
  Tensor y = kernels::index_select(x.value(), index);
  return record_op(ctx, OpId::index_select, y, {&x}, [x, index](const Tensor& gy) mutable {
    acc_owned(x, kernels::index_select_backward(gy, x.shape(), index));
  });
}

Var upsample_nearest(Context& ctx, const Var& x, int64_t scale) {
  Tensor y = kernels::upsample_nearest(ctx, x.value(), scale);  // rows split over threads (equal values)
  return record_op(ctx, OpId::upsample_nearest, y, {&x}, [&ctx, x, scale](const Tensor& gy) mutable {
    acc_owned(x, kernels::upsample_nearest_backward(ctx, gy, scale));
  });
}

}  // namespace nn
