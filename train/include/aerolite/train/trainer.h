// The training loop of SPEC section 3: Adam with three parameter groups (decayed weights, BN
// weights, biases), YOLOv5 warm-up and cosine schedule, nominal batch by gradient accumulation,
// EMA of weights and BN buffers, per-epoch validation of the EMA model, atomic checkpoints, exact
// resume, Ctrl-C and NaN handling, results.csv/json and plots.
#pragma once

#include <atomic>
#include <functional>
#include <string>

#include "aerolite/train/comm.h"
#include "aerolite/train/train_config.h"

namespace aerolite {

struct DatasetPaths {
  std::string train_annotations, train_images, val_annotations, val_images;
  // DIR with annotations/instances_{train,val}.json and images/{train,val}/ (aerolite-synth and the
  // UAVLandData layout), or a JSON file {"train": {"annotations": A, "images": D}, "val": {...}}.
  static DatasetPaths resolve(const std::string& data);
};

struct TrainOptions {
  std::string data;       // see DatasetPaths::resolve
  std::string model_cfg;  // models/aerolite-mdnet.json or a variant
  std::string out_dir = "runs/train";
  std::string resume;     // a run directory to continue
  std::string init_weights;  // optional starting weights (safetensors)
  TrainConfig hyp;
  int max_batches = 0;    // per epoch, 0 = all (tests and quick runs)
  bool progress = true;   // live progress bar on stderr
  // Set asynchronously (SIGINT/SIGTERM): the trainer stops after the current batch and saves a
  // resumable checkpoint. Owned by the caller.
  std::atomic<bool>* stop_flag = nullptr;
  // Asked after every batch (epoch and batch are 0-based); true stops as the flag does (tests).
  std::function<bool(int epoch, int batch)> should_stop;
  // The ranks of a data-parallel run (null: one process). Each rank trains on its slice of every
  // global batch (--batch stays the global batch), the gradients are summed over the ranks, rank 0
  // alone validates and writes the run directory, and every rank reads it on --resume.
  Comm* comm = nullptr;
};

enum class TrainStatus { Finished = 0, Interrupted = 130, NonFinite = 3 };

struct TrainSummary {
  TrainStatus status = TrainStatus::Finished;
  int epochs_done = 0;
  double best_fitness = 0;
  std::string message;
};

// A double as text that reads back as the same double (%.17g). The checkpoint stores the best
// fitness so: it is compared with every later epoch's after a resume, and std::to_string's 6
// decimals let a slightly worse epoch overwrite best.safetensors.
std::string exact_decimal(double v);

TrainSummary train(const TrainOptions& opt);

}  // namespace aerolite
