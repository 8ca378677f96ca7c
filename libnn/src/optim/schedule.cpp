// No floating-point contraction: Python / numpy evaluate these formulas unfused, and the
// schedules must give the same lr bits whatever -march the build uses.
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

#include "nn/schedule.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace nn {

namespace {
constexpr double kPi = 3.141592653589793;  // == Python math.pi
}

namespace lr {

LrLambda cosine(int epochs, double lrf) {
  NN_CHECK(epochs > 0, "lr::cosine: epochs must be positive, got " + std::to_string(epochs));
  const double steps = epochs, y1 = 1.0, y2 = lrf;
  // lambda x: ((1 - math.cos(x * math.pi / steps)) / 2) * (y2 - y1) + y1
  return [=](double x) { return ((1 - std::cos(x * kPi / steps)) / 2) * (y2 - y1) + y1; };
}

LrLambda linear(int epochs, double lrf) {
  NN_CHECK(epochs > 0, "lr::linear: epochs must be positive, got " + std::to_string(epochs));
  const double e = epochs;
  // lambda x: (1 - x / epochs) * (1.0 - hyp['lrf']) + hyp['lrf']
  return [=](double x) { return (1 - x / e) * (1.0 - lrf) + lrf; };
}

}  // namespace lr

double np_interp(double x, double x0, double x1, double y0, double y1) {
  // numpy/core/src/multiarray/compiled_base.c (arr_interp), two sample points.
  if (std::isnan(x)) return x;
  if (x >= x1) return y1;  // includes x == xp[-1] -> fp[-1]
  if (x < x0) return y0;
  if (x == x0) return y0;
  const double slope = (y1 - y0) / (x1 - x0);
  double r = slope * (x - x0) + y0;
  if (std::isnan(r)) {
    r = slope * (x - x1) + y1;
    if (std::isnan(r) && y0 == y1) r = y0;
  }
  return r;
}

int64_t warmup_iterations(const WarmupConfig& cfg, int64_t batches_per_epoch) {
  NN_CHECK(batches_per_epoch > 0, "warmup_iterations: batches_per_epoch must be positive");
  const double r = std::nearbyint(cfg.warmup_epochs * static_cast<double>(batches_per_epoch));
  return std::max<int64_t>(static_cast<int64_t>(r), 100);
}

bool apply_warmup(Optimizer& opt, int64_t ni, int64_t nw, int epoch, const LrLambda& lf, const WarmupConfig& cfg) {
  NN_CHECK(nw > 0, "apply_warmup: nw must be positive, got " + std::to_string(nw));
  NN_CHECK(static_cast<bool>(lf), "apply_warmup: empty LR lambda");
  if (ni > nw) return false;
  const double x = static_cast<double>(ni), x1 = static_cast<double>(nw);
  const double mult = lf(static_cast<double>(epoch));
  const bool sgd = opt.uses_momentum();
  for (ParamGroup& g : opt.groups()) {
    // x['lr'] = np.interp(ni, xi, [hyp['warmup_bias_lr'] if j == 0 else 0.0, x['initial_lr'] * lf(epoch)])
    g.lr = np_interp(x, 0.0, x1, g.is_bias_group ? cfg.warmup_bias_lr : 0.0, g.initial_lr * mult);
    const double m = np_interp(x, 0.0, x1, cfg.warmup_momentum, cfg.momentum);
    if (sgd)
      g.momentum = m;
    else if (cfg.warmup_adam_beta1)
      g.beta1 = m;
  }
  return true;
}

int warmup_accumulate(int64_t ni, int64_t nw, int nominal_batch_size, int batch_size) {
  NN_CHECK(nominal_batch_size > 0 && batch_size > 0, "warmup_accumulate: batch sizes must be positive");
  NN_CHECK(nw > 0, "warmup_accumulate: nw must be positive");
  const double v = np_interp(static_cast<double>(ni), 0.0, static_cast<double>(nw), 1.0,
                             static_cast<double>(nominal_batch_size) / batch_size);
  return std::max(1, static_cast<int>(std::nearbyint(v)));  // numpy round(): half to even
}

void set_epoch_lr(Optimizer& opt, const LrLambda& lf, int epoch) {
  NN_CHECK(static_cast<bool>(lf), "set_epoch_lr: empty LR lambda");
  const double mult = lf(static_cast<double>(epoch));
  for (ParamGroup& g : opt.groups()) g.lr = g.initial_lr * mult;
}

LambdaLR::LambdaLR(Optimizer& opt, LrLambda lf) : opt_(&opt), lf_(std::move(lf)) {
  NN_CHECK(static_cast<bool>(lf_), "LambdaLR: empty LR lambda");
  for (ParamGroup& g : opt_->groups())
    if (g.initial_lr == 0) g.initial_lr = g.lr;  // group.setdefault('initial_lr', group['lr'])
  set_epoch_lr(*opt_, lf_, 0);
}

void LambdaLR::step() {
  ++last_epoch_;
  set_epoch_lr(*opt_, lf_, last_epoch_);
}

}  // namespace nn
