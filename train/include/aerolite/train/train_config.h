// Every hyperparameter of a training run (SPEC section 3), loaded from a JSON file
// (train/hyp.scratch.json is the paper's recipe) and overridable on the command line.
#pragma once

#include <string>
#include <vector>

#include "aerolite/train/loss.h"

namespace aerolite {

struct TrainConfig {
  int epochs = 300, batch = 16, imgsz = 640, workers = 2, threads = 2;
  // 0: center crop to imgsz. > 0: center crop to `crop`, then resize to imgsz, as the warning
  // system does with its 640 crop (data::PipelineConfig::crop); for training and validation.
  int crop = 0;
  uint64_t seed = 0;
  // Adam (beta1 = momentum), cosine schedule lr0 -> lr0 * lrf, YOLOv5 warm-up.
  double lr0 = 0.001, lrf = 0.01, momentum = 0.937, beta2 = 0.999, weight_decay = 0.0005;
  double warmup_epochs = 3.0, warmup_momentum = 0.8, warmup_bias_lr = 0.1;
  int nbs = 64;  // nominal batch size: gradients accumulate over ceil(nbs / batch) batches
  bool cos_lr = true;
  // Data-parallel runs (mpirun): BatchNorm statistics over the global batch (synchronized BN) instead of
  // each rank's micro-batch (the default, as PyTorch DDP). No effect in one process.
  bool sync_bn = false;
  // Data-parallel in one process: the step runs as this many replicas of the model, each a thread with
  // threads / replicas threads of its own (and workers / replicas loader threads, at least one), on its
  // share of every batch; the gradients are summed in shared memory. The arithmetic of an mpirun run of
  // as many ranks (sync_bn as there); faster where one model on all threads leaves cores idle.
  int replicas = 1;
  // Data-parallel runs: the gradients go through the allreduce in buckets of about this many MB (DDP's
  // bucket_cap_mb). Speed only: the sum is the same for any bucket size.
  double bucket_mb = 4.0;
  // The arithmetic of the convolutions' GEMMs in training (forward and backward): "fp32", or "bf16"
  // (bfloat16 products, float32 sums, float32 master weights, losses, BatchNorm and optimiser; needs
  // AVX512_BF16). Validation and every exported model run float32 either way.
  std::string precision = "fp32";
  double ema_decay = 0.9999, ema_tau = 2000;
  // losses
  double box = 0.05, obj = 1.0, cls = 0.5, anchor_t = 4.0, fl_gamma = 1.5, fl_alpha = 0.25, lambda_seg = 1.0;
  // augmentation (YOLOv5 hyp.scratch names)
  double hsv_h = 0.015, hsv_s = 0.7, hsv_v = 0.4, degrees = 0.0, translate = 0.1, scale = 0.5;
  double flipud = 0.0, fliplr = 0.5, mosaic = 1.0, mixup = 0.0;
  double randconv = 0.0;  // share of samples through a random colour filter (data::PipelineConfig::randconv)
  // validation
  double val_conf = 0.001, val_iou = 0.6;
  int val_every = 1;    // validate every N epochs (and always after the last)
  int val_images = 0;   // 0: all validation images
  int plot_images = 8;  // validation images drawn with predictions per validation

  LossConfig loss_config() const;

  // Reads a JSON object of the keys above; unknown keys and wrong types are errors naming the key.
  static TrainConfig from_json_text(const std::string& text, const std::string& source);
  static TrainConfig load(const std::string& path);
  std::string to_json_text() const;
  // "key=value" overrides (value parsed by the key's type). Throws naming the key. The keys that
  // constrain each other are checked once all overrides are in: check_combination.
  void set(const std::string& assignment);
  // threads and batch multiples of replicas; throws naming the key and src. train() checks it on the
  // final options (a --hyp file, then the overrides; or a checkpoint's).
  void check_combination(const std::string& src) const;
};

}  // namespace aerolite
