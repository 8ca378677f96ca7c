// Optimisers with torch.optim (PyTorch 1.13, single-tensor path) semantics: SGD, Adam, AdamW.
//
// An optimiser holds parameter groups (ParamGroup: the Vars plus their hyperparameters) and a
// per-parameter state (momentum buffer, or Adam's exp_avg / exp_avg_sq / step count). step()
// updates every parameter whose gradient is defined, in place in its value tensor; parameters
// whose grad is undefined are skipped and their state is untouched (exactly like PyTorch's
// `if p.grad is not None`). State is created lazily on a parameter's first update.
//
// Element arithmetic mirrors the PyTorch expressions operation by operation, in the parameter's
// dtype (float or double), with the Python-side scalars (lr, weight decay, bias corrections, ...)
// computed in double and rounded to the parameter's dtype where PyTorch does. Every element is
// independent, so the optional OpenMP split (set_threads) cannot change results.
//
// Hyperparameters live in the groups and may be changed between steps (LR schedules and YOLOv5
// warm-up do exactly that, see nn/schedule.h).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "nn/autograd.h"
#include "nn/tensor.h"

namespace nn {

struct ParamGroup {
  std::vector<Var> params;
  double lr = 0;
  double weight_decay = 0;
  // SGD
  double momentum = 0;
  bool nesterov = false;
  // Adam / AdamW
  double beta1 = 0.9, beta2 = 0.999, eps = 1e-8;
  // Set to lr at construction when still 0 (PyTorch's LambdaLR setdefault('initial_lr', lr)).
  double initial_lr = 0;
  std::string name;
  // YOLOv5 warm-up: this group's lr falls from warmup_bias_lr instead of rising from 0.
  bool is_bias_group = false;
};

class Optimizer {
 public:
  virtual ~Optimizer() = default;
  Optimizer(const Optimizer&) = delete;
  Optimizer& operator=(const Optimizer&) = delete;

  // One update of every parameter with a defined grad. Throws nn::Error (naming the group and
  // parameter) when a grad's shape or dtype differs from its parameter's.
  virtual void step() = 0;
  // "SGD", "Adam" or "AdamW".
  virtual const char* type_name() const = 0;
  // True when the groups' `momentum` is used (SGD); false when beta1 is (Adam, AdamW).
  virtual bool uses_momentum() const = 0;

  // Resets every parameter's grad to undefined (PyTorch's zero_grad(set_to_none=True)).
  void zero_grad();

  std::vector<ParamGroup>& groups() { return groups_; }
  const std::vector<ParamGroup>& groups() const { return groups_; }
  // Appends a group (validated; initial_lr defaulted to lr as in the constructor).
  void add_param_group(ParamGroup g);

  // Number of step() calls so far.
  int64_t step_count() const { return step_count_; }

  // Threads for the per-element loops (OpenMP builds only; 1 = serial). Results do not depend on it.
  void set_threads(int t) { threads_ = t < 1 ? 1 : t; }
  int threads() const { return threads_; }

  // State as named tensors, for checkpoints:
  //   "step"                           F64 scalar: step_count()
  //   "group.<g>.num_params"           F64 scalar
  //   "group.<g>.<hyper>"              F64 scalars: lr, initial_lr, weight_decay, momentum, nesterov,
  //                                    beta1, beta2, eps (restored on load, as PyTorch restores
  //                                    param_groups)
  //   "group.<g>.has_state"            F64 [num_params]: 1 where the parameter has state
  //   "state.<g>.<i>.<buffer>"         the parameter's dtype and shape: momentum_buffer (SGD),
  //                                    exp_avg, exp_avg_sq (Adam/AdamW)
  //   "state.<g>.<i>.step"             F64 scalar (Adam/AdamW per-parameter step count)
  // load_state_dict requires the same group / parameter layout; it throws nn::Error naming the
  // first missing key, or the key whose shape or group count does not match. Loaded buffers are
  // copied (converted to the parameter's dtype); nothing is modified when it throws.
  std::map<std::string, Tensor> state_dict() const;
  void load_state_dict(const std::map<std::string, Tensor>& sd);

 protected:
  Optimizer() = default;
  // Called from the derived constructors' bodies (so that validate() is the derived one):
  // throws on an empty list, then add_param_group() for each.
  void init(std::vector<ParamGroup> groups);

  struct ParamState {
    bool initialized = false;
    Tensor momentum_buffer;  // SGD (undefined while momentum == 0)
    Tensor exp_avg, exp_avg_sq;
    int64_t step = 0;  // Adam/AdamW
  };
  // Names of the tensor buffers this optimiser keeps per parameter (for state_dict).
  virtual std::vector<std::string> buffer_names() const = 0;
  virtual bool has_param_step() const = 0;
  static Tensor* buffer(ParamState& s, const std::string& name);
  static const Tensor* buffer(const ParamState& s, const std::string& name);
  virtual void validate(const ParamGroup& g, size_t index) const;

  // Calls fn(group, group_index, param_index, param, grad, state) for every param with a grad,
  // after checking shapes/dtypes. grad is contiguous.
  template <class Fn> void for_each_param_with_grad(Fn&& fn);

  std::vector<ParamGroup> groups_;
  std::vector<std::vector<ParamState>> state_;  // [group][param]
  int64_t step_count_ = 0;
  int threads_ = 1;
};

// torch.optim.SGD (dampening 0): d = g + wd*p; buf = d on the first step, else buf = m*buf + d;
// d = nesterov ? d + m*buf : buf; p -= lr*d.
class SGD : public Optimizer {
 public:
  explicit SGD(std::vector<ParamGroup> groups);
  SGD(std::vector<Var> params, double lr, double momentum = 0, double weight_decay = 0, bool nesterov = false);
  void step() override;
  const char* type_name() const override { return "SGD"; }
  bool uses_momentum() const override { return true; }

 protected:
  std::vector<std::string> buffer_names() const override { return {"momentum_buffer"}; }
  bool has_param_step() const override { return false; }
  void validate(const ParamGroup& g, size_t index) const override;
};

// torch.optim.Adam (amsgrad off): g += wd*p (L2); m = b1*m + (1-b1)*g; v = b2*v + (1-b2)*g*g;
// denom = sqrt(v)/sqrt(1-b2^t) + eps; p += (-lr/(1-b1^t))*m/denom.
class Adam : public Optimizer {
 public:
  explicit Adam(std::vector<ParamGroup> groups);
  Adam(std::vector<Var> params, double lr = 1e-3, double beta1 = 0.9, double beta2 = 0.999, double eps = 1e-8,
       double weight_decay = 0);
  void step() override;
  const char* type_name() const override { return "Adam"; }
  bool uses_momentum() const override { return false; }

 protected:
  Adam() = default;  // for AdamW
  std::vector<std::string> buffer_names() const override { return {"exp_avg", "exp_avg_sq"}; }
  bool has_param_step() const override { return true; }
  void validate(const ParamGroup& g, size_t index) const override;
  void adam_step(bool decoupled);
};

// torch.optim.AdamW: p *= 1 - lr*wd, then the Adam update with the raw gradient.
class AdamW : public Adam {
 public:
  explicit AdamW(std::vector<ParamGroup> groups);
  AdamW(std::vector<Var> params, double lr = 1e-3, double beta1 = 0.9, double beta2 = 0.999, double eps = 1e-8,
        double weight_decay = 1e-2);
  void step() override;
  const char* type_name() const override { return "AdamW"; }
};

// Gradient accumulation towards a nominal batch size (YOLOv5 train.py):
//
//   nbs = 64;  accumulate = GradAccumulator::nominal_steps(nbs, batch_size);  // max(round(64/bs), 1)
//   GradAccumulator acc(accumulate);
//   for each micro-batch:
//     loss = compute_loss(...);       // YOLOv5 returns the loss already multiplied by batch_size
//     ctx.backward(loss);             // grads are SUMMED into the parameters (never averaged)
//     if (acc.ready_after_backward()) { opt.step(); opt.zero_grad(); ema.update(...); }
//
// ready_after_backward() is YOLOv5's `if ni - last_opt_step >= accumulate: ...; last_opt_step = ni`
// with last_opt_step starting at -1 and ni counting backward passes from 0 over the whole run
// (accumulation carries across epoch boundaries, as in YOLOv5). With a fixed `accumulate` it is
// true every accumulate-th call (calls accumulate-1, 2*accumulate-1, ...). During warm-up YOLOv5
// ramps accumulate from 1 to nbs/batch_size: call set_accumulate_steps(warmup_accumulate(...))
// (nn/schedule.h) before ready_after_backward() each iteration.
class GradAccumulator {
 public:
  explicit GradAccumulator(int accumulate_steps);
  // Counts one backward pass; true when the optimiser should step now.
  bool ready_after_backward();
  void set_accumulate_steps(int n);
  int accumulate_steps() const { return accumulate_; }
  int64_t backward_count() const { return count_; }    // calls so far
  int64_t last_step_index() const { return last_; }    // backward index of the last "true", -1 if none
  void reset() { count_ = 0; last_ = -1; }
  // max(round(nbs / batch_size), 1), rounding half to even like Python's round().
  static int nominal_steps(int nominal_batch_size, int batch_size);

 private:
  int accumulate_;
  int64_t count_ = 0;
  int64_t last_ = -1;
};

}  // namespace nn
