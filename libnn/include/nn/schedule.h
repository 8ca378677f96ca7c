// Learning-rate schedules and YOLOv5's per-iteration warm-up.
//
// A schedule is a lambda giving the LR multiplier for an epoch (PyTorch LambdaLR): the optimiser
// runs at lr = initial_lr * lf(epoch). YOLOv5 train.py builds one of
//   cosine: one_cycle(1, lrf, epochs) = ((1 - cos(e*pi/epochs)) / 2) * (lrf - 1) + 1
//   linear: (1 - e/epochs) * (1 - lrf) + lrf
// both 1 at e = 0 and lrf at e = epochs; steps the scheduler once per epoch; and during the first
// nw = max(round(warmup_epochs * batches_per_epoch), 100) iterations overrides, every iteration
// ni <= nw, with np.interp(ni, [0, nw], ...):
//   lr       bias group: warmup_bias_lr -> initial_lr*lf(epoch);  other groups: 0 -> initial_lr*lf(epoch)
//   momentum warmup_momentum -> momentum   (groups that have a 'momentum' key: SGD only)
//   accumulate max(1, round(interp(ni, [0, nw], [1, nbs / batch_size])))
//
// Typical loop (matches YOLOv5):
//   Optimizer& opt = ...;                  // groups with is_bias_group set on the bias group
//   LrLambda lf = lr::cosine(epochs, lrf);
//   LambdaLR sched(opt, lf);                // lr = initial_lr * lf(0)
//   int64_t nw = warmup_iterations(cfg, nb);
//   GradAccumulator acc(GradAccumulator::nominal_steps(64, batch_size));
//   for epoch: for i in batches:
//     int64_t ni = i + nb * epoch;
//     if (apply_warmup(opt, ni, nw, epoch, lf, cfg)) acc.set_accumulate_steps(warmup_accumulate(ni, nw, 64, bs));
//     forward / backward; if (acc.ready_after_backward()) { opt.step(); opt.zero_grad(); ema.update(...); }
//   end of epoch: sched.step();
#pragma once

#include <cstdint>
#include <functional>

#include "nn/optim.h"

namespace nn {

// LR multiplier as a function of the (integer-valued) epoch.
using LrLambda = std::function<double(double epoch)>;

namespace lr {
// YOLOv5 one_cycle(1, lrf, epochs): ((1 - cos(e * pi / epochs)) / 2) * (lrf - 1) + 1.
LrLambda cosine(int epochs, double lrf);
// YOLOv5 linear: (1 - e / epochs) * (1 - lrf) + lrf (no clamp past `epochs`).
LrLambda linear(int epochs, double lrf);
}  // namespace lr

struct WarmupConfig {
  double warmup_epochs = 3;
  double warmup_bias_lr = 0.1;
  double warmup_momentum = 0.8;
  double momentum = 0.937;
  // YOLOv5 only warms up groups with a 'momentum' key, i.e. SGD: with Adam/AdamW beta1 keeps its
  // value (YOLOv5 builds Adam with betas = (momentum, 0.999)). Set this to also interpolate beta1
  // from warmup_momentum to momentum for Adam/AdamW (not YOLOv5 behaviour).
  bool warmup_adam_beta1 = false;
};

// numpy.interp(x, [x0, x1], [y0, y1]) for x0 < x1, bit for bit: y0 at or left of x0, y1 at or
// right of x1, else slope*(x - x0) + y0 with slope = (y1 - y0) / (x1 - x0).
double np_interp(double x, double x0, double x1, double y0, double y1);

// nw = max(round(warmup_epochs * batches_per_epoch), 100), rounding half to even like Python.
int64_t warmup_iterations(const WarmupConfig& cfg, int64_t batches_per_epoch);

// When ni <= nw: sets every group's lr (and SGD momentum; see WarmupConfig) as YOLOv5 does for
// iteration ni of `epoch`, and returns true. When ni > nw: changes nothing and returns false
// (the per-epoch schedule owns the lr).
bool apply_warmup(Optimizer& opt, int64_t ni, int64_t nw, int epoch, const LrLambda& lf, const WarmupConfig& cfg);

// YOLOv5 warm-up accumulate: max(1, round(np.interp(ni, [0, nw], [1, nbs / batch_size]))), half to even.
int warmup_accumulate(int64_t ni, int64_t nw, int nominal_batch_size, int batch_size);

// lr = initial_lr * lf(epoch) for every group.
void set_epoch_lr(Optimizer& opt, const LrLambda& lf, int epoch);

// torch.optim.lr_scheduler.LambdaLR: construction sets lr = initial_lr * lf(0) (last_epoch 0);
// each step() advances last_epoch and sets lr = initial_lr * lf(last_epoch).
// The optimiser must outlive the scheduler.
class LambdaLR {
 public:
  LambdaLR(Optimizer& opt, LrLambda lf);
  void step();
  int last_epoch() const { return last_epoch_; }
  // Resume (YOLOv5: scheduler.last_epoch = start_epoch - 1); does not touch the lr.
  void set_last_epoch(int e) { last_epoch_ = e; }
  const LrLambda& lambda() const { return lf_; }

 private:
  Optimizer* opt_;
  LrLambda lf_;
  int last_epoch_ = 0;
};

}  // namespace nn
