// aerolite-train: train AeroLite-MDNet from scratch (SPEC section 3).
#include <csignal>
#include <memory>
#include <algorithm>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include "aerolite/cli.h"
#include "aerolite/train/trainer.h"
#include "nn/alloc_tuning.h"
#include "nn/omp_wait.h"

using namespace aerolite;

namespace {
// The one process-wide flag: a signal handler can reach nothing else.
std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop.store(true); }

// The hyperparameter overrides (--set KEY=VALUE and the shortcuts --epochs N ...) as KEY=VALUE, in the
// order they apply: the --options file's first, then the command line's in the order given. (CLI11 drops
// a file's value of an option the command line also has; the file's `set` list is kept here, before the
// command line's --set values.)
std::vector<std::string> hyp_overrides(const CLI::App& app, const std::vector<CLI::Option*>& opts) {
  auto key_value = [](const CLI::Option* o, const std::string& v) {
    return o->get_name() == "--set" ? v : o->get_name().substr(2) + "=" + v;
  };
  std::map<const CLI::Option*, size_t> seen;  // command-line occurrences of each option so far
  std::vector<std::string> from_cli, out;
  for (const CLI::Option* o : app.parse_order())
    if (std::find(opts.begin(), opts.end(), o) != opts.end()) from_cli.push_back(key_value(o, o->results().at(seen[o]++)));
  for (const CLI::Option* o : opts)
    if (!seen.count(o))
      for (const std::string& v : o->results()) out.push_back(key_value(o, v));  // from the --options file
  const CLI::Option* file = app.get_config_ptr();
  if (seen.count(opts[0]) && file && file->count())
    for (const CLI::ConfigItem& item : app.get_config_formatter()->from_file(file->as<std::string>()))
      if (item.parents.empty() && item.name == "set") out.insert(out.end(), item.inputs.begin(), item.inputs.end());
  out.insert(out.end(), from_cli.begin(), from_cli.end());
  return out;
}
}  // namespace

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  // Under mpirun (a build with MPI): this process's rank; else one process, MPI never initialised.
  std::unique_ptr<Comm> comm = world_comm(&argc, &argv);
  nn::keep_freed_memory_for_reuse();
  nn::use_huge_pages_for_big_buffers(true);  // training steps: see alloc_tuning.h
  TrainOptions opt;
  std::string hyp_path;
  bool no_progress = false;
  CLI::App app{"Trains AeroLite-MDNet from scratch (SPEC section 3), or continues an interrupted run.\n"
               "  aerolite-train --data DATA --cfg MODEL.json [options]\n"
               "  aerolite-train --resume RUN_DIR",
               "aerolite-train"};
  cli::setup(app,
             "Hyperparameters: the defaults (train/hyp.scratch.json), then --hyp, then --set and the shortcuts from\n"
             "the --options file, then those of the command line in their order (docs/TRAINING.md).\n"
             "Ctrl-C stops after the current batch and saves a checkpoint that --resume continues exactly\n"
             "(exit status 130); a non-finite loss stops the run with exit status 3.\n" +
                 std::string(comm_has_mpi()
                                 ? "Under mpirun, data-parallel: one rank a process, --batch the global batch, rank 0 writes the run\n"
                                   "(docs/TRAINING.md, Training on several machines)."
                                 : "This build has no MPI: configure with MPI installed (AEROLITE_MPI) to train under mpirun."));
  cli::add_options_file(app);
  app.add_option("--data", opt.data,
                 "Dataset folder (annotations/instances_{train,val}.json, images/{train,val}/) or a JSON file\n"
                 "{\"train\": {\"annotations\": A, \"images\": D}, \"val\": {...}}")
      ->type_name("DATA");
  app.add_option("--cfg", opt.model_cfg, "Model config (models/aerolite-mdnet.json; ablations: sca/ca/seg/dcn)")
      ->type_name("MODEL.json");
  app.add_option("--hyp", hyp_path, "Hyperparameters (default: train/hyp.scratch.json values)")->type_name("HYP.json");
  std::vector<CLI::Option*> hyp_opts = {  // --set first (hyp_overrides)
      app.add_option("--set", "Override any hyperparameter (repeatable), e.g. --set lr0=0.002")
          ->type_name("KEY=VALUE")
          ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll)
          ->expected(1)};
  const std::map<std::string, std::string> more = {
      {"crop", ": center crop to N, then resize to --imgsz (the warning system's --crop 640 --imgsz 256); default: center "
               "crop to --imgsz"},
      {"replicas", ": data-parallel in this process, N model replicas of --threads/N threads each (docs/TRAINING.md)"}};
  for (const std::string key : {"epochs", "batch", "imgsz", "crop", "workers", "threads", "replicas", "seed"})
    hyp_opts.push_back(app.add_option("--" + key)
                           ->description("Shortcut for --set " + key + "=N" + (more.count(key) ? more.at(key) : ""))
                           ->type_name("N")
                           ->check(CLI::TypeValidator<long long>().description("")));
  app.add_option("--out", opt.out_dir, "Run directory: results.csv/json, plots, weights/")->type_name("DIR");
  app.add_option("--resume", opt.resume, "Continue this run directory exactly where it stopped")->type_name("RUN_DIR");
  app.add_option("--weights", opt.init_weights, "Start from these weights instead of random initialisation")->type_name("W");
  app.add_option("--max-batches", opt.max_batches, "Train only N batches per epoch (quick experiments; 0: all)")->type_name("N");
  app.add_flag("--no-progress", no_progress, "No live progress bar");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (opt.resume.empty() && (opt.data.empty() || opt.model_cfg.empty()))
    return cli::usage_error(app, "give --data DATA --cfg MODEL.json, or --resume RUN_DIR");
  opt.progress = !no_progress;
  const std::vector<std::string> sets = hyp_overrides(app, hyp_opts);
  try {
    if (!hyp_path.empty()) opt.hyp = TrainConfig::load(hyp_path);
    if (!opt.resume.empty() && (!sets.empty() || !hyp_path.empty()))
      throw nn::Error("--resume continues with the run's own hyperparameters; do not pass --hyp/--set with it");
    for (const auto& s : sets) opt.hyp.set(s);
    std::signal(SIGINT, on_signal);
    std::signal(SIGTERM, on_signal);
    opt.stop_flag = &g_stop;
    opt.comm = comm.get();
    TrainSummary s = train(opt);
    if (comm->rank() == 0) std::fprintf(stderr, "aerolite-train: %s\n", s.message.c_str());
    return static_cast<int>(s.status);
  } catch (const std::exception& e) {
    if (comm->size() == 1) {
      std::fprintf(stderr, "aerolite-train: %s\n", e.what());
      return 1;
    }
    // The other ranks may be waiting in a collective this one will never join: stop them all. The
    // run directory keeps its last complete checkpoint (every file is written atomically).
    std::fprintf(stderr, "aerolite-train: rank %d of %d: %s\n", comm->rank(), comm->size(), e.what());
    comm->abort(1);
  }
}
