// Floating-point contraction is disabled in this file: the kernels below spell out exactly which
// operations are fused (std::fma, where PyTorch's CPU kernels fuse) and which are not, so results
// are the same whatever -march / -ffp-contract the build uses.
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

#include <algorithm>
#include <cmath>
#include <cstring>
#include <set>
#include <sstream>

#include "nn/dispatch.h"
#include "nn/optim.h"
#include "../kernels/tiling.h"

namespace nn {

namespace {

std::string fmt_double(double v) {
  std::ostringstream o;
  o.precision(17);
  o << v;
  return o.str();
}

std::string param_label(const std::vector<ParamGroup>& groups, size_t g, size_t i) {
  std::string s = "group " + std::to_string(g);
  if (!groups[g].name.empty()) s += " ('" + groups[g].name + "')";
  return s + " param " + std::to_string(i);
}

Tensor f64_scalar(double v) { return Tensor::scalar(v, DType::F64); }

// Element kernels. Each expression follows the PyTorch 1.13 op sequence for that update
// (see the comments); T is the parameter dtype, scalars are rounded to T as ATen does for CPU
// float/double tensors with a Python-number operand. ATen's CPU kernels (AVX2/AVX512 builds,
// and aarch64) evaluate `a.add(b, alpha=s)` as fma(s, b, a) and `a.addcmul_(b, c, value=s)` as
// fma(s*b, c, a); plain mul_/div/add_ of a scalar, sqrt and addcdiv_ ((s*b)/c + a) are unfused.
// With these the float64 and float32 fixtures from torch 1.13 are reproduced bit for bit.

template <class T>
void sgd_kernel(T* p, const T* g, T* buf, bool init_buf, int64_t n, double weight_decay, double momentum,
                bool nesterov, double lr, int threads) {
  const T wd = static_cast<T>(weight_decay);
  const T m = static_cast<T>(momentum);
  const T neg_lr = static_cast<T>(-lr);
  const bool use_wd = weight_decay != 0;
  const bool use_m = momentum != 0;
  (void)threads;
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) if (threads > 1 && n >= nn::kernels::tiling::kOptimizerParallelMin) schedule(static)
#endif
  for (int64_t j = 0; j < n; ++j) {
    T d = g[j];
    if (use_wd) d = std::fma(wd, p[j], d);  // d_p = d_p.add(param, alpha=weight_decay)
    if (use_m) {
      T b;
      if (init_buf)
        b = d;  // buf = torch.clone(d_p)
      else
        b = buf[j] * m + d;  // buf.mul_(momentum).add_(d_p, alpha=1 - dampening): alpha 1, fma exact
      buf[j] = b;
      d = nesterov ? std::fma(m, b, d) : b;  // d_p = d_p.add(buf, alpha=momentum)  |  d_p = buf
    }
    p[j] = std::fma(neg_lr, d, p[j]);  // param.add_(d_p, alpha=-lr)
  }
}

// The per-element Adam update (the same operations in the same order as torch/optim/adam.py's
// single-tensor path), branch-free per instantiation so that it runs as an explicit SIMD loop:
// vectorised sqrt and division round per lane exactly as the scalar instructions do. (It ran
// scalar before, about 10 % of a 128-px training step on one thread. In a portable build without
// FMA the std::fma calls keep it scalar: build natively for training.)
template <class T, bool L2, bool Decoupled>
void adam_loop(T* __restrict p, const T* __restrict g, T* __restrict m, T* __restrict v, int64_t n, T wd, T decay,
               T b1, T omb1, T b2, T omb2, T c2, T e, T neg_step, int threads) {
  (void)threads;
#ifdef _OPENMP
#pragma omp parallel for simd num_threads(threads) if (threads > 1 && n >= nn::kernels::tiling::kOptimizerParallelMin) schedule(static)
#endif
  for (int64_t j = 0; j < n; ++j) {
    T gj = g[j];
    if constexpr (L2) gj = std::fma(wd, p[j], gj);  // grad = grad.add(param, alpha=weight_decay)
    T pj = p[j];
    if constexpr (Decoupled) pj = pj * decay;  // param.mul_(1 - lr * weight_decay)
    const T mj = std::fma(omb1, gj, m[j] * b1);     // exp_avg.mul_(beta1).add_(grad, alpha=1 - beta1)
    const T vj = std::fma(omb2 * gj, gj, v[j] * b2);  // exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
    m[j] = mj;
    v[j] = vj;
    const T denom = std::sqrt(vj) / c2 + e;  // (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(eps)
    p[j] = pj + neg_step * mj / denom;       // param.addcdiv_(exp_avg, denom, value=-step_size)
  }
}

template <class T>
void adam_kernel(T* p, const T* g, T* m, T* v, int64_t n, bool decoupled, double lr, double weight_decay,
                 double beta1, double beta2, double eps, int64_t step, int threads) {
  // Python-side scalars, in double exactly as torch/optim/adam.py computes them.
  const double stepd = static_cast<double>(step);
  const double bias_correction1 = 1 - std::pow(beta1, stepd);
  const double bias_correction2 = 1 - std::pow(beta2, stepd);
  const double step_size = lr / bias_correction1;
  const double bias_correction2_sqrt = std::sqrt(bias_correction2);

  const T wd = static_cast<T>(weight_decay);
  const T decay = static_cast<T>(1 - lr * weight_decay);
  const T b1 = static_cast<T>(beta1), omb1 = static_cast<T>(1 - beta1);
  const T b2 = static_cast<T>(beta2), omb2 = static_cast<T>(1 - beta2);
  const T c2 = static_cast<T>(bias_correction2_sqrt);
  const T e = static_cast<T>(eps);
  const T neg_step = static_cast<T>(-step_size);
  if (decoupled)
    adam_loop<T, false, true>(p, g, m, v, n, wd, decay, b1, omb1, b2, omb2, c2, e, neg_step, threads);
  else if (weight_decay != 0)
    adam_loop<T, true, false>(p, g, m, v, n, wd, decay, b1, omb1, b2, omb2, c2, e, neg_step, threads);
  else
    adam_loop<T, false, false>(p, g, m, v, n, wd, decay, b1, omb1, b2, omb2, c2, e, neg_step, threads);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Optimizer

void Optimizer::init(std::vector<ParamGroup> groups) {
  NN_CHECK(!groups.empty(), std::string(type_name()) + ": got an empty list of parameter groups");
  groups_.clear();
  state_.clear();
  for (auto& g : groups) add_param_group(std::move(g));
}

void Optimizer::validate(const ParamGroup& g, size_t index) const {
  const std::string where = std::string(type_name()) + ": group " + std::to_string(index) +
                            (g.name.empty() ? "" : " ('" + g.name + "')");
  NN_CHECK(g.lr >= 0, where + ": invalid learning rate " + fmt_double(g.lr));
  NN_CHECK(g.weight_decay >= 0, where + ": invalid weight_decay " + fmt_double(g.weight_decay));
  for (size_t i = 0; i < g.params.size(); ++i)
    NN_CHECK(g.params[i].defined(), where + ": param " + std::to_string(i) + " is an undefined Var");
}

void Optimizer::add_param_group(ParamGroup g) {
  validate(g, groups_.size());
  // A parameter may appear only once over all groups (PyTorch raises the same).
  for (size_t i = 0; i < g.params.size(); ++i) {
    for (size_t j = 0; j < i; ++j)
      NN_CHECK(!g.params[i].same(g.params[j]), std::string(type_name()) + ": group " +
                                                   std::to_string(groups_.size()) + " lists param " +
                                                   std::to_string(i) + " twice");
    for (size_t gg = 0; gg < groups_.size(); ++gg)
      for (const Var& q : groups_[gg].params)
        NN_CHECK(!g.params[i].same(q), std::string(type_name()) + ": param " + std::to_string(i) + " of group " +
                                           std::to_string(groups_.size()) + " is already in group " +
                                           std::to_string(gg));
  }
  if (g.initial_lr == 0) g.initial_lr = g.lr;
  state_.emplace_back(g.params.size());
  groups_.push_back(std::move(g));
}

void Optimizer::zero_grad() {
  for (auto& g : groups_)
    for (auto& p : g.params)
      if (p.defined()) p.zero_grad();
}

Tensor* Optimizer::buffer(ParamState& s, const std::string& name) {
  if (name == "momentum_buffer") return &s.momentum_buffer;
  if (name == "exp_avg") return &s.exp_avg;
  if (name == "exp_avg_sq") return &s.exp_avg_sq;
  throw Error("Optimizer: unknown state buffer '" + name + "'");
}

const Tensor* Optimizer::buffer(const ParamState& s, const std::string& name) {
  return buffer(const_cast<ParamState&>(s), name);
}

template <class Fn>
void Optimizer::for_each_param_with_grad(Fn&& fn) {
  // Groups' param lists may have been edited through groups(): keep the state table in step.
  state_.resize(groups_.size());
  for (size_t gi = 0; gi < groups_.size(); ++gi) {
    ParamGroup& grp = groups_[gi];
    state_[gi].resize(grp.params.size());
    validate(grp, gi);
    for (size_t pi = 0; pi < grp.params.size(); ++pi) {
      Var& p = grp.params[pi];
      const Tensor& gr = p.grad();
      if (!gr.defined()) continue;
      const Tensor& val = p.value();
      NN_CHECK(val.defined(), std::string(type_name()) + ": " + param_label(groups_, gi, pi) + " has no value");
      NN_CHECK(gr.shape() == val.shape(), std::string(type_name()) + ": " + param_label(groups_, gi, pi) +
                                              ": grad " + gr.str() + " does not match value " + val.str());
      NN_CHECK(gr.dtype() == val.dtype(), std::string(type_name()) + ": " + param_label(groups_, gi, pi) +
                                              ": grad " + gr.str() + " does not match value " + val.str());
      fn(grp, gi, pi, p, gr.contiguous(), state_[gi][pi]);
    }
  }
}

std::map<std::string, Tensor> Optimizer::state_dict() const {
  std::map<std::string, Tensor> sd;
  sd["step"] = f64_scalar(static_cast<double>(step_count_));
  const auto names = buffer_names();
  for (size_t gi = 0; gi < groups_.size(); ++gi) {
    const ParamGroup& g = groups_[gi];
    const std::string gp = "group." + std::to_string(gi) + ".";
    sd[gp + "num_params"] = f64_scalar(static_cast<double>(g.params.size()));
    sd[gp + "lr"] = f64_scalar(g.lr);
    sd[gp + "initial_lr"] = f64_scalar(g.initial_lr);
    sd[gp + "weight_decay"] = f64_scalar(g.weight_decay);
    sd[gp + "momentum"] = f64_scalar(g.momentum);
    sd[gp + "nesterov"] = f64_scalar(g.nesterov ? 1.0 : 0.0);
    sd[gp + "beta1"] = f64_scalar(g.beta1);
    sd[gp + "beta2"] = f64_scalar(g.beta2);
    sd[gp + "eps"] = f64_scalar(g.eps);
    Tensor has = Tensor::zeros({static_cast<int64_t>(g.params.size())}, DType::F64);
    double* h = has.data<double>();
    for (size_t pi = 0; pi < g.params.size(); ++pi) {
      if (gi >= state_.size() || pi >= state_[gi].size()) continue;
      const ParamState& s = state_[gi][pi];
      if (!s.initialized) continue;
      h[pi] = 1;
      const std::string sp = "state." + std::to_string(gi) + "." + std::to_string(pi) + ".";
      for (const auto& n : names) sd[sp + n] = buffer(s, n)->clone();
      if (has_param_step()) sd[sp + "step"] = f64_scalar(static_cast<double>(s.step));
    }
    sd[gp + "has_state"] = has;
  }
  return sd;
}

void Optimizer::load_state_dict(const std::map<std::string, Tensor>& sd) {
  const std::string who = std::string(type_name()) + "::load_state_dict: ";
  std::set<std::string> used;
  auto get = [&](const std::string& key) -> const Tensor& {
    auto it = sd.find(key);
    if (it == sd.end() || !it->second.defined()) throw Error(who + "missing key '" + key + "'");
    used.insert(key);
    return it->second;
  };
  auto get_scalar = [&](const std::string& key) -> double {
    const Tensor& t = get(key);
    NN_CHECK(t.numel() == 1, who + "key '" + key + "' should hold one value, got " + t.str());
    return t.item();
  };
  auto get_count = [&](const std::string& key) -> int64_t {
    const double v = get_scalar(key);
    NN_CHECK(v >= 0 && v == std::floor(v) && v < 9007199254740992.0,
             who + "key '" + key + "' should be a non-negative integer, got " + fmt_double(v));
    return static_cast<int64_t>(v);
  };

  const int64_t new_step = get_count("step");
  const std::string extra_group = "group." + std::to_string(groups_.size()) + ".num_params";
  NN_CHECK(sd.find(extra_group) == sd.end(), who + "unexpected key '" + extra_group + "': the state has more than " +
                                                 std::to_string(groups_.size()) + " parameter group(s)");

  const auto names = buffer_names();
  std::vector<ParamGroup> new_groups = groups_;
  std::vector<std::vector<ParamState>> new_state(groups_.size());
  for (size_t gi = 0; gi < groups_.size(); ++gi) {
    ParamGroup& g = new_groups[gi];
    const std::string gp = "group." + std::to_string(gi) + ".";
    const int64_t np = get_count(gp + "num_params");
    NN_CHECK(np == static_cast<int64_t>(g.params.size()),
             who + "key '" + gp + "num_params' = " + std::to_string(np) + " does not match the optimizer's " +
                 std::to_string(g.params.size()) + " parameter(s) in group " + std::to_string(gi));
    g.lr = get_scalar(gp + "lr");
    g.initial_lr = get_scalar(gp + "initial_lr");
    g.weight_decay = get_scalar(gp + "weight_decay");
    g.momentum = get_scalar(gp + "momentum");
    g.nesterov = get_scalar(gp + "nesterov") != 0;
    g.beta1 = get_scalar(gp + "beta1");
    g.beta2 = get_scalar(gp + "beta2");
    g.eps = get_scalar(gp + "eps");
    const Tensor& has = get(gp + "has_state");
    NN_CHECK(has.shape() == Shape{np}, who + "key '" + gp + "has_state' has shape " + shape_str(has.shape()) +
                                           ", expected " + shape_str(Shape{np}));
    const std::vector<double> hv = has.to_vector();
    new_state[gi].resize(g.params.size());
    for (size_t pi = 0; pi < g.params.size(); ++pi) {
      if (hv[pi] == 0) continue;
      ParamState& s = new_state[gi][pi];
      s.initialized = true;
      const Tensor& val = g.params[pi].value();
      const std::string sp = "state." + std::to_string(gi) + "." + std::to_string(pi) + ".";
      for (const auto& n : names) {
        const Tensor& t = get(sp + n);
        NN_CHECK(t.shape() == val.shape(), who + "key '" + sp + n + "' has shape " + shape_str(t.shape()) +
                                               " but " + param_label(groups_, gi, pi) + " is " + val.str());
        Tensor c = Tensor::empty(val.shape(), val.dtype());
        c.copy_from(t);
        *buffer(s, n) = c;
      }
      if (has_param_step()) s.step = get_count(sp + "step");
    }
  }
  for (size_t gi = 0; gi < new_groups.size(); ++gi) validate(new_groups[gi], gi);
  for (const auto& kv : sd)
    NN_CHECK(used.count(kv.first), who + "unexpected key '" + kv.first + "' (not part of a " + type_name() +
                                       " state with this parameter layout)");

  groups_ = std::move(new_groups);
  state_ = std::move(new_state);
  step_count_ = new_step;
}

// ---------------------------------------------------------------------------------------------
// SGD

namespace {
std::vector<ParamGroup> one_group(std::vector<Var> params, double lr) {
  ParamGroup g;
  g.params = std::move(params);
  g.lr = lr;
  return {std::move(g)};
}
}  // namespace

// Derived constructors call init() from their body, where validate() / type_name() already
// dispatch to the derived class.
SGD::SGD(std::vector<ParamGroup> groups) { init(std::move(groups)); }

SGD::SGD(std::vector<Var> params, double lr, double momentum, double weight_decay, bool nesterov) {
  auto gs = one_group(std::move(params), lr);
  gs[0].momentum = momentum;
  gs[0].weight_decay = weight_decay;
  gs[0].nesterov = nesterov;
  init(std::move(gs));
}

void SGD::validate(const ParamGroup& g, size_t index) const {
  Optimizer::validate(g, index);
  const std::string where = "SGD: group " + std::to_string(index);
  NN_CHECK(g.momentum >= 0, where + ": invalid momentum " + fmt_double(g.momentum));
  NN_CHECK(!g.nesterov || g.momentum > 0, where + ": Nesterov momentum requires a momentum > 0 (and zero dampening)");
}

void SGD::step() {
  for_each_param_with_grad([&](ParamGroup& grp, size_t, size_t, Var& p, const Tensor& grad, ParamState& s) {
    Tensor& value = p.mutable_value();
    Tensor work = value.is_contiguous() ? value : value.clone();
    const bool use_m = grp.momentum != 0;
    bool init_buf = false;
    if (use_m && !s.momentum_buffer.defined()) {
      s.momentum_buffer = Tensor::empty(value.shape(), value.dtype());
      init_buf = true;
    }
    if (use_m) s.initialized = true;
    const int64_t n = work.numel();
    NN_DISPATCH(work.dtype(), T, {
      sgd_kernel<T>(work.data<T>(), grad.data<T>(), use_m ? s.momentum_buffer.data<T>() : nullptr, init_buf, n,
                    grp.weight_decay, grp.momentum, grp.nesterov, grp.lr, threads_);
    });
    if (!work.same_storage(value)) value.copy_from(work);
  });
  ++step_count_;
}

// ---------------------------------------------------------------------------------------------
// Adam / AdamW

namespace {
std::vector<ParamGroup> adam_group(std::vector<Var> params, double lr, double beta1, double beta2, double eps,
                                   double weight_decay) {
  auto gs = one_group(std::move(params), lr);
  gs[0].beta1 = beta1;
  gs[0].beta2 = beta2;
  gs[0].eps = eps;
  gs[0].weight_decay = weight_decay;
  return gs;
}
}  // namespace

Adam::Adam(std::vector<ParamGroup> groups) { init(std::move(groups)); }

Adam::Adam(std::vector<Var> params, double lr, double beta1, double beta2, double eps, double weight_decay) {
  init(adam_group(std::move(params), lr, beta1, beta2, eps, weight_decay));
}

void Adam::validate(const ParamGroup& g, size_t index) const {
  Optimizer::validate(g, index);
  const std::string where = std::string(type_name()) + ": group " + std::to_string(index);
  NN_CHECK(g.eps >= 0, where + ": invalid epsilon " + fmt_double(g.eps));
  NN_CHECK(g.beta1 >= 0 && g.beta1 < 1, where + ": invalid beta1 " + fmt_double(g.beta1));
  NN_CHECK(g.beta2 >= 0 && g.beta2 < 1, where + ": invalid beta2 " + fmt_double(g.beta2));
}

void Adam::adam_step(bool decoupled) {
  for_each_param_with_grad([&](ParamGroup& grp, size_t, size_t, Var& p, const Tensor& grad, ParamState& s) {
    Tensor& value = p.mutable_value();
    Tensor work = value.is_contiguous() ? value : value.clone();
    if (!s.initialized) {
      s.initialized = true;
      s.step = 0;
      s.exp_avg = Tensor::zeros(value.shape(), value.dtype());
      s.exp_avg_sq = Tensor::zeros(value.shape(), value.dtype());
    }
    s.step += 1;
    const int64_t n = work.numel();
    NN_DISPATCH(work.dtype(), T, {
      adam_kernel<T>(work.data<T>(), grad.data<T>(), s.exp_avg.data<T>(), s.exp_avg_sq.data<T>(), n, decoupled,
                     grp.lr, grp.weight_decay, grp.beta1, grp.beta2, grp.eps, s.step, threads_);
    });
    if (!work.same_storage(value)) value.copy_from(work);
  });
  ++step_count_;
}

void Adam::step() { adam_step(false); }

AdamW::AdamW(std::vector<ParamGroup> groups) { init(std::move(groups)); }

AdamW::AdamW(std::vector<Var> params, double lr, double beta1, double beta2, double eps, double weight_decay) {
  init(adam_group(std::move(params), lr, beta1, beta2, eps, weight_decay));
}

void AdamW::step() { adam_step(true); }

// ---------------------------------------------------------------------------------------------
// GradAccumulator

GradAccumulator::GradAccumulator(int accumulate_steps) : accumulate_(1) { set_accumulate_steps(accumulate_steps); }

void GradAccumulator::set_accumulate_steps(int n) {
  NN_CHECK(n >= 1, "GradAccumulator: accumulate steps must be >= 1, got " + std::to_string(n));
  accumulate_ = n;
}

bool GradAccumulator::ready_after_backward() {
  const int64_t ni = count_++;
  if (ni - last_ >= accumulate_) {
    last_ = ni;
    return true;
  }
  return false;
}

int GradAccumulator::nominal_steps(int nominal_batch_size, int batch_size) {
  NN_CHECK(nominal_batch_size > 0 && batch_size > 0,
           "GradAccumulator::nominal_steps: batch sizes must be positive, got nbs " +
               std::to_string(nominal_batch_size) + ", batch " + std::to_string(batch_size));
  // Python round(): half to even; nearbyint uses the current (default: to-nearest-even) mode.
  const double r = std::nearbyint(static_cast<double>(nominal_batch_size) / batch_size);
  return std::max(static_cast<int>(r), 1);
}

}  // namespace nn
