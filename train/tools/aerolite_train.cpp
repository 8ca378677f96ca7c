// aerolite-train: train AeroLite-MDNet from scratch (SPEC section 3).
#include <csignal>
#include <cstdio>

#include "nn/alloc_tuning.h"
#include <string>
#include <vector>

#include "aerolite/train/trainer.h"
#include "nn/omp_wait.h"

using namespace aerolite;

namespace {
// The one process-wide flag: a signal handler can reach nothing else.
std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop.store(true); }

void usage(std::FILE* f) {
  std::fprintf(f,
               "usage: aerolite-train --data DATA --cfg MODEL.json [options]\n"
               "       aerolite-train --resume RUN_DIR\n"
               "  --data DATA       dataset folder (annotations/instances_{train,val}.json, images/{train,val}/)\n"
               "                    or a JSON file {\"train\": {\"annotations\": A, \"images\": D}, \"val\": {...}}\n"
               "  --cfg MODEL.json  model config (models/aerolite-mdnet.json; ablations: sca/ca/seg/dcn)\n"
               "  --hyp HYP.json    hyperparameters (default: train/hyp.scratch.json values)\n"
               "  --epochs N --batch N --imgsz N --workers N --threads N --seed N   shortcuts for --set\n"
               "  --crop N          center crop to N, then resize to --imgsz (the warning system's --crop 640\n"
               "                    --imgsz 256; shortcut for --set crop=N); default: center crop to --imgsz\n"
               "  --set KEY=VALUE   override any hyperparameter (repeatable), e.g. --set lr0=0.002\n"
               "  --out DIR         run directory (default runs/train): results.csv/json, plots, weights/\n"
               "  --weights W       start from these weights instead of random initialisation\n"
               "  --max-batches N   train only N batches per epoch (quick experiments)\n"
               "  --no-progress     no live progress bar\n"
               "Ctrl-C stops after the current batch and saves a checkpoint that --resume continues exactly.\n");
}
}  // namespace

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  nn::keep_freed_memory_for_reuse();
  nn::use_huge_pages_for_big_buffers(true);  // training steps: see alloc_tuning.h
  TrainOptions opt;
  std::string hyp_path;
  std::vector<std::string> sets;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "aerolite-train: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--data") opt.data = next();
    else if (a == "--cfg") opt.model_cfg = next();
    else if (a == "--hyp") hyp_path = next();
    else if (a == "--set") sets.push_back(next());
    else if (a == "--epochs" || a == "--batch" || a == "--imgsz" || a == "--crop" || a == "--workers" || a == "--threads" ||
             a == "--seed")
      sets.push_back(a.substr(2) + "=" + next());
    else if (a == "--out") opt.out_dir = next();
    else if (a == "--resume") opt.resume = next();
    else if (a == "--weights") opt.init_weights = next();
    else if (a == "--max-batches") opt.max_batches = std::atoi(next().c_str());
    else if (a == "--no-progress") opt.progress = false;
    else if (a == "-h" || a == "--help") {
      usage(stdout);
      return 0;
    } else {
      std::fprintf(stderr, "aerolite-train: unknown argument '%s'\n", a.c_str());
      usage(stderr);
      return 2;
    }
  }
  if (opt.resume.empty() && (opt.data.empty() || opt.model_cfg.empty())) {
    usage(stderr);
    return 2;
  }
  try {
    if (!hyp_path.empty()) opt.hyp = TrainConfig::load(hyp_path);
    if (!opt.resume.empty() && (!sets.empty() || !hyp_path.empty()))
      throw nn::Error("--resume continues with the run's own hyperparameters; do not pass --hyp/--set with it");
    for (const auto& s : sets) opt.hyp.set(s);
    std::signal(SIGINT, on_signal);
    std::signal(SIGTERM, on_signal);
    opt.stop_flag = &g_stop;
    TrainSummary s = train(opt);
    std::fprintf(stderr, "aerolite-train: %s\n", s.message.c_str());
    return static_cast<int>(s.status);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-train: %s\n", e.what());
    return 1;
  }
}
