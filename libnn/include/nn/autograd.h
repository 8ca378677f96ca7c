// Reverse-mode autograd on an explicit tape.
//
// A Var is a handle to a value tensor and (lazily allocated) gradient. Each differentiable op
// computes its forward with a kernel, then, if the context has a tape and grad mode is on and any
// input requires grad, records one Tape entry: the output Var, and a closure that receives the
// output gradient and accumulates into its inputs' gradients. The closure captures exactly the
// tensors the backward kernel needs (llm.c style: forward saves what backward needs).
// Tape::backward(loss) seeds d loss = 1 and replays the entries in reverse order.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "nn/context.h"
#include "nn/op_id.h"
#include "nn/tensor.h"

namespace nn {

struct VarImpl {
  Tensor value;
  Tensor grad;  // undefined until something flows into it
  bool requires_grad = false;
  bool is_leaf = true;  // false for op outputs: their gradients are freed during backward
};

class Var {
 public:
  Var() = default;  // undefined (e.g. an absent bias)
  explicit Var(Tensor value, bool requires_grad = false)
      : p_(std::make_shared<VarImpl>(VarImpl{std::move(value), Tensor(), requires_grad, true})) {}
  // The output of a recorded op: requires grad, not a leaf.
  static Var op_output(Tensor value) {
    Var v(std::move(value), true);
    v.p_->is_leaf = false;
    return v;
  }

  bool defined() const { return p_ != nullptr; }
  const Tensor& value() const { return impl().value; }
  Tensor& mutable_value() const { return impl().value; }  // a Var is a handle: constness is shallow
  const Tensor& grad() const { return impl().grad; }
  Tensor& mutable_grad() const { return impl().grad; }
  bool requires_grad() const { return p_ && p_->requires_grad; }
  void set_requires_grad(bool r) { impl().requires_grad = r; }
  void zero_grad() const { impl().grad = Tensor(); }
  const Shape& shape() const { return impl().value.shape(); }
  int64_t size(int64_t d) const { return impl().value.size(d); }
  int64_t dim() const { return impl().value.dim(); }
  DType dtype() const { return impl().value.dtype(); }
  double item() const { return impl().value.item(); }
  bool is_leaf() const { return impl().is_leaf; }
  bool same(const Var& o) const { return p_ == o.p_; }

  // Adds g into the gradient (copying it on first use). g must have the value's shape.
  void accumulate_grad(const Tensor& g) const;
  // As accumulate_grad, for a freshly computed g that nothing else references: adopted as is.
  void accumulate_grad_owned(Tensor g) const;

 private:
  VarImpl& impl() const {
    NN_CHECK(p_ != nullptr, "use of an undefined Var (e.g. an absent bias)");
    return *p_;
  }
  std::shared_ptr<VarImpl> p_;
};

// Time and count of the backward closures run per op (Tape::set_profile), summed over passes.
struct TapeProfile {
  double ms[kOpCount] = {};
  int64_t calls[kOpCount] = {};
};

class Tape {
 public:
  using BackwardFn = std::function<void(const Tensor& grad_out)>;

  void record(OpId op, Var output, BackwardFn fn) { entries_.push_back({op, std::move(output), std::move(fn)}); }
  // Runs backward from `loss` (seed 1 for a one-element loss, or `seed` of the loss's shape),
  // then clears the tape. Gradients of intermediate Vars are freed as soon as they are used.
  void backward(Var loss, const Tensor& seed = Tensor());
  void clear() { entries_.clear(); }
  size_t size() const { return entries_.size(); }
  // The recorded ops in order (op_name gives their names: a tape can be dumped op by op).
  std::vector<OpId> ops() const;
  // When set (not owned; null to stop), backward adds each entry's wall time to profile->ms[op].
  void set_profile(TapeProfile* profile) { profile_ = profile; }

 private:
  struct Entry {
    OpId op;
    Var output;
    BackwardFn fn;
  };
  std::vector<Entry> entries_;
  TapeProfile* profile_ = nullptr;
};

// A Context that carries its own tape: what training code and tests use.
class GradContext : public Context {
 public:
  explicit GradContext(int threads = 1, uint64_t seed = 0) : Context(threads, seed) { set_tape(&tape_); }
  void backward(Var loss, const Tensor& seed = Tensor()) { tape_.backward(std::move(loss), seed); }

 private:
  Tape tape_;
};

// True when an op with these inputs must be recorded.
bool needs_grad(const Context& ctx, std::initializer_list<const Var*> inputs);

// Reduce a broadcast gradient back to `shape` (sums over broadcast dims).
Tensor reduce_to_shape(const Tensor& g, const Shape& shape);

}  // namespace nn
