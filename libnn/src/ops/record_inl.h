// Recording helper for op implementations (internal header).
#pragma once

#include <utility>

#include "nn/autograd.h"

namespace nn {

// Wrap a forward result of op `op` as a Var; when gradients are needed, record `backward(grad_out)`
// on the tape under that op.
template <class F>
Var record_op(Context& ctx, OpId op, Tensor y, std::initializer_list<const Var*> inputs, F&& backward) {
  if (!needs_grad(ctx, inputs)) return Var(std::move(y));
  Var out = Var::op_output(std::move(y));
  ctx.tape()->record(op, out, std::forward<F>(backward));
  return out;
}

// Accumulate a gradient that may be shared (e.g. the incoming grad_out itself): copied on first use.
inline void acc(const Var& v, const Tensor& g) {
  if (v.requires_grad()) v.accumulate_grad(g);
}
// Accumulate a freshly computed gradient that nothing else references: adopted without a copy.
inline void acc_owned(const Var& v, Tensor g) {
  if (v.requires_grad()) v.accumulate_grad_owned(std::move(g));
}

}  // namespace nn
