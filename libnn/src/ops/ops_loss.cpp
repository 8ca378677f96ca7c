// Loss ops. Elementwise losses share one reduction helper.
#include "nn/ops.h"
#include "record_inl.h"

namespace nn {

namespace {
// Reduce an elementwise loss l; returns the loss Var and the scale of d loss / d l_i.
Tensor reduce_loss(const Tensor& l, Reduction r) {
  if (r == Reduction::None) return l;
  Tensor s = kernels::sum(l, {}, false);
  if (r == Reduction::Sum) return s;
  return Tensor::scalar(s.item() / std::max<int64_t>(1, l.numel()), l.dtype());
}
// Gradient of the reduction w.r.t. each elementwise loss, at x's shape.
Tensor expand_loss_grad(const Tensor& gy, const Shape& shape, int64_t n, Reduction r) {
  if (r == Reduction::None) return gy;
  const double scale = r == Reduction::Mean ? 1.0 / std::max<int64_t>(1, n) : 1.0;
  return Tensor::full(shape, gy.item() * scale, gy.dtype());
}
}  // namespace

Var bce_with_logits(Context& ctx, const Var& x, const Tensor& target, const Tensor& weight, const Tensor& pos_weight,
                    Reduction r) {
  Tensor y = reduce_loss(kernels::bce_with_logits(ctx, x.value(), target, weight, pos_weight), r);
  return record_op(ctx, OpId::bce_with_logits, y, {&x}, [&ctx, x, target, weight, pos_weight, r](const Tensor& gy) mutable {
    Tensor g = expand_loss_grad(gy, x.shape(), x.value().numel(), r);
    acc_owned(x, kernels::bce_with_logits_backward(ctx, x.value(), target, weight, pos_weight, g));
  });
}

Var focal_bce(Context& ctx, const Var& x, const Tensor& target, double gamma, double alpha, Reduction r) {
  Tensor y = reduce_loss(kernels::focal_bce(ctx, x.value(), target, gamma, alpha), r);
  return record_op(ctx, OpId::focal_bce, y, {&x}, [&ctx, x, target, gamma, alpha, r](const Tensor& gy) mutable {
    Tensor g = expand_loss_grad(gy, x.shape(), x.value().numel(), r);
    acc_owned(x, kernels::focal_bce_backward(ctx, x.value(), target, gamma, alpha, g));
  });
}

Var ciou(Context& ctx, const Var& box1, const Var& box2, bool detach_alpha) {
  Tensor y = kernels::ciou(box1.value(), box2.value());
  return record_op(ctx, OpId::ciou, y, {&box1, &box2}, [box1, box2, detach_alpha](const Tensor& gy) mutable {
    Tensor g1, g2;
    kernels::ciou_backward(box1.value(), box2.value(), gy, detach_alpha, box1.requires_grad() ? &g1 : nullptr,
                           box2.requires_grad() ? &g2 : nullptr);
    if (g1.defined()) acc_owned(box1, g1);
    if (g2.defined()) acc_owned(box2, g2);
  });
}

Var dice_loss(Context& ctx, const Var& logits, const Tensor& targets) {
  Tensor y = kernels::dice_loss(ctx, logits.value(), targets);
  return record_op(ctx, OpId::dice_loss, y, {&logits}, [&ctx, logits, targets](const Tensor& gy) mutable {
    acc_owned(logits, kernels::dice_loss_backward(ctx, logits.value(), targets, gy.item()));
  });
}

}  // namespace nn
