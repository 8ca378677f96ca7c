#include "nn/autograd.h"

#include <chrono>

#include "nn/kernels.h"

namespace nn {

void Var::accumulate_grad(const Tensor& g) const {
  NN_CHECK(g.shape() == p_->value.shape(),
           "accumulate_grad: gradient " + g.str() + " for value " + p_->value.str());
  if (!p_->grad.defined()) {
    // Copy: g may be shared with another Var's gradient, and accumulation writes in place.
    p_->grad = Tensor::empty(g.shape(), p_->value.dtype());
    p_->grad.copy_from(g);
  } else {
    p_->grad.add_(g.to(p_->value.dtype()));
  }
}

void Var::accumulate_grad_owned(Tensor g) const {
  if (!p_->grad.defined() && g.dtype() == p_->value.dtype() && g.is_contiguous() &&
      g.shape() == p_->value.shape()) {
    p_->grad = std::move(g);
  } else {
    accumulate_grad(g);
  }
}

bool needs_grad(const Context& ctx, std::initializer_list<const Var*> inputs) {
  if (!ctx.grad_enabled()) return false;
  for (const Var* v : inputs)
    if (v && v->requires_grad()) return true;
  return false;
}

Tensor reduce_to_shape(const Tensor& g, const Shape& shape) {
  if (g.shape() == shape) return g;
  const int64_t lead = g.dim() - static_cast<int64_t>(shape.size());
  NN_CHECK(lead >= 0, "reduce_to_shape: gradient " + g.str() + " smaller than " + shape_str(shape));
  std::vector<int64_t> axes;
  for (int64_t i = 0; i < g.dim(); ++i) {
    if (i < lead) axes.push_back(i);
    else if (shape[i - lead] == 1 && g.size(i) != 1) axes.push_back(i);
  }
  Tensor r = kernels::sum(g, axes, /*keepdim=*/true);
  // Drop the leading axes (they are size 1 after keepdim).
  return r.reshape(shape);
}

std::vector<OpId> Tape::ops() const {
  std::vector<OpId> r;
  r.reserve(entries_.size());
  for (const Entry& e : entries_) r.push_back(e.op);
  return r;
}

void Tape::backward(Var loss, const Tensor& seed) {
  NN_CHECK(loss.defined(), "backward: undefined loss");
  Tensor s = seed;
  if (!s.defined()) {
    NN_CHECK(loss.value().numel() == 1,
             "backward: loss " + loss.value().str() + " is not a scalar; pass a seed gradient");
    s = Tensor::full(loss.shape(), 1.0, loss.dtype());
  }
  loss.accumulate_grad(s);
  for (auto it = entries_.rbegin(); it != entries_.rend(); ++it) {
    Var& out = it->output;
    if (!out.grad().defined()) continue;  // nothing flows through this entry
    Tensor g = out.grad();
    if (profile_) {
      const auto t0 = std::chrono::steady_clock::now();
      it->fn(g);
      const int op = static_cast<int>(it->op);
      profile_->ms[op] += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      profile_->calls[op] += 1;
    } else {
      it->fn(g);
    }
    // Intermediate results do not keep their gradients (saves memory on deep nets).
    if (!out.is_leaf()) out.zero_grad();
  }
  entries_.clear();
}

}  // namespace nn
