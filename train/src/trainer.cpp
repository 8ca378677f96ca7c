#include "aerolite/train/trainer.h"

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>
#include <unistd.h>

#include "aerolite/data/loader.h"
#include "aerolite/infer_model.h"
#include "aerolite/train/distributed.h"
#include "aerolite/train/loss.h"
#include "aerolite/train/plots.h"
#include "aerolite/train/validator.h"
#include "aerolite/train_model.h"
#include "nn/atomic_file.h"
#include "nn/ema.h"
#include "nn/optim.h"
#include "nn/safetensors.h"
#include "nn/schedule.h"

namespace aerolite {

namespace fs = std::filesystem;
using nlohmann::json;

DatasetPaths DatasetPaths::resolve(const std::string& data) {
  DatasetPaths p;
  if (fs::is_directory(data)) {
    p.train_annotations = (fs::path(data) / "annotations" / "instances_train.json").string();
    p.val_annotations = (fs::path(data) / "annotations" / "instances_val.json").string();
    p.train_images = (fs::path(data) / "images" / "train").string();
    p.val_images = (fs::path(data) / "images" / "val").string();
  } else {
    std::ifstream in(data);
    if (!in) throw nn::Error("--data " + data + ": neither a dataset folder nor a readable JSON file");
    json j;
    try {
      j = json::parse(in);
    } catch (const json::exception& e) {  // parse_error, and out_of_range for a number too large for a double (1e309)
      throw nn::Error(data + ": not valid JSON: " + e.what());
    }
    const fs::path base = fs::path(data).parent_path();
    auto get = [&](const char* split, const char* key) {
      if (!j.contains(split) || !j[split].contains(key) || !j[split][key].is_string())
        throw nn::Error(data + ": needs \"" + std::string(split) + "\": {\"annotations\": ..., \"images\": ...}");
      fs::path v = j[split][key].get<std::string>();
      return (v.is_absolute() ? v : base / v).string();
    };
    p.train_annotations = get("train", "annotations"), p.train_images = get("train", "images");
    p.val_annotations = get("val", "annotations"), p.val_images = get("val", "images");
  }
  for (const auto& f : {p.train_annotations, p.val_annotations})
    if (!fs::exists(f)) throw nn::Error("--data " + data + ": annotation file " + f + " not found");
  return p;
}

namespace {

// Progress bar on a terminal, periodic lines otherwise (CI logs).
class Progress {
 public:
  explicit Progress(bool on) : on_(on), tty_(isatty(2)) {}
  void update(const std::string& line, double frac, bool force = false) {
    if (!on_) return;
    const auto now = std::chrono::steady_clock::now();
    if (tty_) {
      if (!force && now - last_ < std::chrono::milliseconds(200)) return;
      std::fprintf(stderr, "\r%s\033[K", line.c_str());
    } else {
      // Lines at 0, 25, 50, 75 % and on demand.
      const int q = static_cast<int>(frac * 4);
      if (!force && q == last_q_) return;
      last_q_ = q;
      std::fprintf(stderr, "%s\n", line.c_str());
    }
    last_ = now;
  }
  void end_line() {
    if (on_ && tty_) std::fprintf(stderr, "\n");
    last_q_ = -1;
  }

 private:
  bool on_, tty_;
  int last_q_ = -1;
  std::chrono::steady_clock::time_point last_{};
};

std::string hms(double s) {
  if (!std::isfinite(s) || s < 0) return "?";
  const int t = static_cast<int>(s);
  char b[32];
  if (t >= 3600) std::snprintf(b, sizeof b, "%d:%02d:%02d", t / 3600, t / 60 % 60, t % 60);
  else std::snprintf(b, sizeof b, "%d:%02d", t / 60, t % 60);
  return b;
}


void write_text_atomic(const fs::path& path, const std::string& text) {
  nn::write_file_atomic(path.string(), text, "aerolite-train");
}

struct EpochRow {
  int epoch;
  double box, obj, cls, seg, lr;
  double p, r, f1, map50, map, mask_p, mask_r, mask_f1, mask_map50, mask_map, miou;
  std::vector<double> class_iou;
  double fitness;
  double img_per_s;
};

json row_json(const EpochRow& r) {
  return {{"epoch", r.epoch}, {"train/box", r.box}, {"train/obj", r.obj}, {"train/cls", r.cls}, {"train/seg", r.seg},
          {"lr", r.lr}, {"P", r.p}, {"R", r.r}, {"F1", r.f1}, {"mAP50", r.map50}, {"mAP50-95", r.map},
          {"mask_P", r.mask_p}, {"mask_R", r.mask_r}, {"mask_F1", r.mask_f1},
          {"mask_mAP50", r.mask_map50}, {"mask_mAP50-95", r.mask_map}, {"mIoU", r.miou}, {"IoU", r.class_iou},
          {"fitness", r.fitness}, {"img_per_s", r.img_per_s}};
}
// JSON has no NaN (epochs without validation): it is written as null and read back as NaN.
double num(const json& v) { return v.is_null() ? NAN : v.get<double>(); }
EpochRow row_from_json(const json& j) {
  EpochRow r{};
  r.epoch = j["epoch"];
  r.box = num(j["train/box"]), r.obj = num(j["train/obj"]), r.cls = num(j["train/cls"]), r.seg = num(j["train/seg"]);
  r.lr = num(j["lr"]), r.p = num(j["P"]), r.r = num(j["R"]), r.f1 = num(j["F1"]), r.map50 = num(j["mAP50"]);
  r.map = num(j["mAP50-95"]), r.mask_map50 = num(j["mask_mAP50"]), r.mask_map = num(j["mask_mAP50-95"]);
  r.mask_p = num(j["mask_P"]), r.mask_r = num(j["mask_R"]), r.mask_f1 = num(j["mask_F1"]);
  r.miou = num(j["mIoU"]);
  for (auto& v : j["IoU"]) r.class_iou.push_back(num(v));
  r.fitness = num(j["fitness"]), r.img_per_s = num(j["img_per_s"]);
  return r;
}

void write_results(const fs::path& dir, const std::vector<EpochRow>& rows, const std::vector<std::string>& names) {
  std::ostringstream csv;
  csv << "epoch,train/box,train/obj,train/cls,train/seg,lr,P,R,F1,mAP50,mAP50-95,mask_P,mask_R,mask_F1,mask_mAP50,"
         "mask_mAP50-95,mIoU";
  for (auto& n : names) csv << ",IoU/" << n;
  csv << ",fitness,img_per_s\n";
  json arr = json::array();
  for (const auto& r : rows) {
    char b[512];
    std::snprintf(b, sizeof b, "%d,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g", r.epoch,
                  r.box, r.obj, r.cls, r.seg, r.lr, r.p, r.r, r.f1, r.map50, r.map, r.mask_p, r.mask_r, r.mask_f1,
                  r.mask_map50, r.mask_map, r.miou);
    csv << b;
    for (size_t c = 0; c < names.size(); ++c) csv << "," << (c < r.class_iou.size() ? r.class_iou[c] : 0.0);
    csv << "," << r.fitness << "," << r.img_per_s << "\n";
    arr.push_back(row_json(r));
  }
  write_text_atomic(dir / "results.csv", csv.str());
  write_text_atomic(dir / "results.json", json({{"epochs", arr}}).dump(1));
  auto series = [&](const char* name, auto get) {
    Series s{name, {}, {}};
    for (const auto& r : rows) s.x.push_back(r.epoch), s.y.push_back(get(r));
    return s;
  };
  std::vector<Panel> panels = {
      {"train/box", {series("box", [](const EpochRow& r) { return r.box; })}},
      {"train/obj", {series("obj", [](const EpochRow& r) { return r.obj; })}},
      {"train/cls", {series("cls", [](const EpochRow& r) { return r.cls; })}},
      {"train/seg", {series("seg", [](const EpochRow& r) { return r.seg; })}},
      {"lr", {series("lr", [](const EpochRow& r) { return r.lr; })}},
      {"precision / recall", {series("P", [](const EpochRow& r) { return r.p; }), series("R", [](const EpochRow& r) { return r.r; })}},
      {"box mAP", {series("mAP50", [](const EpochRow& r) { return r.map50; }), series("mAP50-95", [](const EpochRow& r) { return r.map; })}},
      {"mask mAP", {series("mAP50", [](const EpochRow& r) { return r.mask_map50; }), series("mAP50-95", [](const EpochRow& r) { return r.mask_map; })}},
      {"mIoU", {series("mIoU", [](const EpochRow& r) { return r.miou; })}},
      {"fitness", {series("fitness", [](const EpochRow& r) { return r.fitness; })}},
  };
  plot_panels((dir / "results.png").string(), panels);
}

struct State {
  int epoch = 0;       // epoch of the next batch
  int batch = 0;       // next batch within the epoch
  int64_t last_opt_step = -1;
  double best_fitness = -1;
  std::vector<EpochRow> history;
  double sums[4] = {0, 0, 0, 0};  // running loss sums of the current epoch (box, obj, cls, seg)
  int64_t seen = 0;               // batches in the sums
};

}  // namespace

std::string exact_decimal(double v) {
  char b[40];
  std::snprintf(b, sizeof b, "%.17g", v);
  return b;
}

namespace {

nn::GemmPrecision train_gemm_precision(const TrainConfig& h) {
  return h.precision == "bf16" ? nn::GemmPrecision::BF16 : nn::GemmPrecision::F32;
}

// One training run: train() below is its steps in order. Each method is one stage of SPEC section 3's
// loop (resume, data, model and parameter groups, one epoch, end of epoch); the members are what the
// stages share.
class Run {
 public:
  // resume: opt_in.resume's checkpoint, read once for all the replicas of a process (null: no --resume).
  Run(const TrainOptions& opt_in, std::shared_ptr<const nn::TensorFile> resume);
  TrainSummary train();

 private:
  void read_checkpoint();  // --resume: options, counters, history and the model config from the checkpoint
  void setup_data();
  void setup_model();       // model, the three parameter groups, Adam, EMA, the lr schedule and warm-up
  void restore_checkpoint();  // the checkpoint's tensors into the model, optimiser, EMA and gradients
  void save_checkpoint(bool with_grads);
  // The checkpoint's gradients of every rank (a collective in a data-parallel run: gathered to rank 0).
  void add_grads(std::map<std::string, nn::Tensor>& t);
  // This rank's pending gradients from a checkpoint: its own when the checkpoint has the same number of
  // ranks (bit for bit), else the sum of all saved ranks' on rank 0 (the same sum in another order).
  void restore_grads();
  // One small collective a batch, after its forward pass (in one process: nothing to agree on). The
  // loss terms become their mean over the ranks (what is logged), images all ranks' count; true when no
  // rank's loss is non-finite. stop_after_batch_: whether any rank was asked to stop (the ranks must stop
  // after the same batch). With per-rank BN, the running statistics become their mean over the ranks, so
  // every rank keeps the same buffers and EMA.
  bool agree_on_batch(double parts[4], bool finite, bool stop, int64_t* images);
  void share_validation(EpochRow& row);  // rank 0's validation numbers to every rank
  void check_ranks_agree() const;        // every rank holds rank 0's weights, or an error
  uint64_t full_state_hash() const;      // weights, BN buffers, EMA and optimiser state
  void report_allreduce();  // the epoch's gradient allreduce time (rank 0's line)
  bool lead() const { return comm_->rank() == 0; }  // rank 0: validates, logs and writes the run directory
  bool distributed() const { return comm_->size() > 1; }
  // This rank's threads: all of --threads, or its share when the process runs replicas (validation, on
  // rank 0 alone while the other replicas wait, uses them all).
  int local_threads() const { return opt_.hyp.threads / opt_.hyp.replicas; }
  // One epoch's batches from st_.batch on; a summary when the run stops inside it (interrupted, or a
  // non-finite loss), with *stop_after_epoch set when a stop came on the epoch's last batch.
  std::optional<TrainSummary> train_epoch(int64_t* images, bool* stop_after_epoch);
  // false: a non-finite loss on any rank (nothing applied). stop: this rank was asked to stop after the
  // batch (agreed in stop_after_batch_). images: in, this rank's; out, all ranks'.
  bool train_batch(data::Batch& b, double parts[4], bool stop, int64_t* images);
  EpochRow end_epoch_row(int64_t images, double secs);  // training means, and validation when due
  void validate_into(EpochRow& row);
  void finish_epoch(const EpochRow& row);  // history, checkpoint, best weights, results files
  TrainSummary stopped(TrainStatus status, const std::string& message, int epochs_done) const;

  TrainOptions opt_;
  State st_;
  std::shared_ptr<const nn::TensorFile> resume_;  // --resume: the checkpoint (shared by the replicas)
  ModelConfig mcfg_;
  fs::path out_;
  std::shared_ptr<const data::CocoDataset> train_ds_, val_ds_;
  std::unique_ptr<const data::Pipeline> val_pipe_;
  std::unique_ptr<data::BatchLoader> loader_;
  int64_t nb_ = 0;  // batches per epoch
  std::unique_ptr<nn::GradContext> ctx_;
  Graph graph_;
  std::unique_ptr<TrainModel> model_;
  std::unique_ptr<nn::Adam> optim_;
  std::unique_ptr<nn::ModelEMA> ema_;
  int accumulate_nominal_ = 1;
  nn::LrLambda lf_;
  nn::WarmupConfig wc_;
  int64_t nw_ = -1;  // warm-up iterations (-1: none)
  LossConfig lcfg_;
  std::unique_ptr<Comm> own_comm_;  // one process, when the options name no Comm
  Comm* comm_ = nullptr;
  std::unique_ptr<GradReducer> reducer_;  // data-parallel runs
  std::vector<nn::Tensor*> bn_buffers_;    // per-rank BN: averaged over the ranks after every batch
  bool stop_after_batch_ = false;
  Progress bar_;
};

Run::Run(const TrainOptions& opt_in, std::shared_ptr<const nn::TensorFile> resume)
    : opt_(opt_in),
      resume_(std::move(resume)),
      own_comm_(opt_in.comm ? nullptr : single_process_comm()),
      comm_(opt_in.comm ? opt_in.comm : own_comm_.get()),
      bar_(opt_in.progress && comm_->rank() == 0) {
  if (!opt_.resume.empty()) {
    read_checkpoint();
  } else {
    mcfg_ = ModelConfig::load(opt_.model_cfg);
    // The weights remember the size they were trained at: aerolite-infer runs them at it by default.
    mcfg_.imgsz = opt_.hyp.imgsz;
  }
  // a precision this CPU cannot run is refused before any data is read or anything written
  nn::Context(1).set_gemm_precision(train_gemm_precision(opt_.hyp));
  out_ = opt_.out_dir;
  if (!lead()) return;
  fs::create_directories(out_ / "weights");
  if (opt_.resume.empty()) {
    write_text_atomic(out_ / "hyp.json", opt_.hyp.to_json_text());
    write_text_atomic(out_ / "model.json", mcfg_.to_json_text());
  }
}

void Run::read_checkpoint() {
  const fs::path sf = resume_->path;
  const auto& md = resume_->metadata;
  for (const char* k : {"hyp", "model_config", "data", "epoch", "batch", "last_opt_step", "best_fitness", "history"})
    if (!md.count(k)) throw nn::Error(sf.string() + ": metadata \"" + std::string(k) + "\" missing (not a training checkpoint?)");
  opt_.hyp = TrainConfig::from_json_text(md.at("hyp"), sf.string() + " (hyp)");
  mcfg_ = ModelConfig::from_json_text(md.at("model_config"), sf.string() + " (model_config)");
  opt_.data = md.at("data");
  opt_.out_dir = opt_.resume;
  st_.epoch = std::stoi(md.at("epoch"));
  st_.batch = std::stoi(md.at("batch"));
  st_.last_opt_step = std::stoll(md.at("last_opt_step"));
  st_.best_fitness = std::stod(md.at("best_fitness"));
  for (auto& r : json::parse(md.at("history"))) st_.history.push_back(row_from_json(r));
  if (md.count("sums")) {
    auto s = json::parse(md.at("sums"));
    for (int k = 0; k < 4; ++k) st_.sums[k] = s["sums"][k];
    st_.seen = s["seen"];
  }
}

void Run::setup_data() {
  const TrainConfig& h = opt_.hyp;
  const DatasetPaths dp = DatasetPaths::resolve(opt_.data);
  data::CocoOptions co;
  co.class_names = mcfg_.names;
  train_ds_ = std::make_shared<const data::CocoDataset>(data::load_coco(dp.train_annotations, dp.train_images, co));
  val_ds_ = std::make_shared<const data::CocoDataset>(data::load_coco(dp.val_annotations, dp.val_images, co));
  for (const auto* ds : {train_ds_.get(), val_ds_.get()})
    for (const auto& w : ds->warnings)
      if (lead()) std::fprintf(stderr, "warning: %s\n", w.c_str());
  NN_CHECK(!train_ds_->images.empty(), dp.train_annotations + ": no training images");
  data::PipelineConfig pc;
  pc.imgsz = h.imgsz;
  pc.crop = h.crop;
  pc.hsv_h = h.hsv_h, pc.hsv_s = h.hsv_s, pc.hsv_v = h.hsv_v, pc.degrees = h.degrees, pc.translate = h.translate;
  pc.scale = h.scale, pc.flipud = h.flipud, pc.fliplr = h.fliplr, pc.mosaic = h.mosaic, pc.mixup = h.mixup;
  pc.randconv = h.randconv;
  auto train_pipe = std::make_shared<const data::Pipeline>(train_ds_, pc);
  data::PipelineConfig vc = pc;
  vc.augment = false;
  val_pipe_ = std::make_unique<const data::Pipeline>(val_ds_, vc);
  data::LoaderConfig lc;
  lc.batch_size = h.batch;
  lc.workers = std::max(1, h.workers / h.replicas);  // each replica's own loader: its share of --workers
  // cv::setNumThreads is process-wide: train_replicas sets it once, before the replicas' loaders start
  if (h.replicas > 1) lc.opencv_threads = -1;
  lc.seed = h.seed;
  lc.start_epoch = st_.epoch;
  lc.start_batch = st_.batch;  // a resumed epoch starts at the batch after the checkpoint
  const int N = comm_->size();
  if (h.batch % N != 0)
    throw nn::Error("--batch " + std::to_string(h.batch) + " is the global batch: it must be a multiple of the " +
                    std::to_string(N) + " ranks (mpirun -np " + std::to_string(N) + "), each rank taking batch/N images");
  lc.rank = comm_->rank(), lc.world = N;  // the distributed sampler
  loader_ = std::make_unique<data::BatchLoader>(train_pipe, lc);
  nb_ = loader_->batches_per_epoch();
  if (opt_.max_batches > 0) nb_ = std::min<int64_t>(nb_, opt_.max_batches);
}

void Run::setup_model() {
  const TrainConfig& h = opt_.hyp;
  ctx_ = std::make_unique<nn::GradContext>(local_threads(), h.seed);
  ctx_->set_gemm_precision(train_gemm_precision(h));  // refuses bf16 on a CPU without it, before any work
  graph_ = build_graph(mcfg_);
  Weights init;
  if (!opt_.init_weights.empty()) init = load_weights(graph_, opt_.init_weights);
  else init = init_weights(graph_, *ctx_);
  model_ = std::make_unique<TrainModel>(graph_, init);
  // YOLOv5 smart_optimizer: biases (bias group for warm-up), decayed weights, BN weights.
  accumulate_nominal_ = nn::GradAccumulator::nominal_steps(h.nbs, h.batch);
  const double wd = h.weight_decay * h.batch * accumulate_nominal_ / h.nbs;
  nn::ParamGroup g_bias, g_decay, g_bn;
  g_bias.name = "bias", g_bias.is_bias_group = true;
  g_decay.name = "weights", g_decay.weight_decay = wd;
  g_bn.name = "bn_weights";
  std::map<std::string, ParamRole> roles;
  for (const auto& p : graph_.params()) roles[p.name] = p.role;
  for (const auto& [name, v] : model_->parameters()) {
    const ParamRole r = roles.at(name);
    if (r == ParamRole::ConvBias || r == ParamRole::LinearBias || r == ParamRole::BnBias) g_bias.params.push_back(v);
    else if (r == ParamRole::BnWeight) g_bn.params.push_back(v);
    else g_decay.params.push_back(v);
  }
  for (auto* g : {&g_bias, &g_decay, &g_bn}) {
    g->lr = h.lr0;
    g->beta1 = h.momentum;
    g->beta2 = h.beta2;
  }
  optim_ = std::make_unique<nn::Adam>(std::vector<nn::ParamGroup>{g_bias, g_decay, g_bn});
  optim_->set_threads(local_threads());
  if (distributed()) {
    std::vector<nn::Var> ps;
    for (const auto& [name, v] : model_->parameters()) ps.push_back(v);
    reducer_ = std::make_unique<GradReducer>(*comm_, ps, static_cast<int64_t>(h.bucket_mb * (1 << 20)));
    if (h.sync_bn) {
      Comm* c = comm_;
      ctx_->set_stat_reducer([c](double* v, int64_t n) { c->allreduce_sum(v, n); });
    } else {
      for (auto& [name, t] : model_->buffers())
        if (t.dtype() == nn::DType::F32) bn_buffers_.push_back(&t);
    }
  }
  ema_ = std::make_unique<nn::ModelEMA>(model_->state(), h.ema_decay, h.ema_tau);
  lf_ = h.cos_lr ? nn::lr::cosine(h.epochs, h.lrf) : nn::lr::linear(h.epochs, h.lrf);
  wc_.warmup_epochs = h.warmup_epochs, wc_.warmup_bias_lr = h.warmup_bias_lr, wc_.warmup_momentum = h.warmup_momentum;
  wc_.momentum = h.momentum;
  nw_ = h.warmup_epochs > 0 ? nn::warmup_iterations(wc_, nb_) : -1;
  lcfg_ = h.loss_config();
}

void Run::restore_checkpoint() {
  Weights w;
  std::map<std::string, nn::Tensor> os, es;
  for (auto& [k, t] : resume_->tensors) {
    if (k.rfind("model.", 0) == 0) w[k.substr(6)] = t;
    else if (k.rfind("optim.", 0) == 0) os[k.substr(6)] = t;
    else if (k.rfind("ema.", 0) == 0) es[k.substr(4)] = t;
  }
  model_->load_state(w);
  optim_->load_state_dict(os);
  ema_->load_state_dict(es);
  restore_grads();
  if (lead()) std::fprintf(stderr, "resuming %s at epoch %d, batch %d\n", opt_.resume.c_str(), st_.epoch + 1, st_.batch);
}

void Run::save_checkpoint(bool with_grads) {
  std::map<std::string, nn::Tensor> t;
  if (with_grads) add_grads(t);
  if (!lead()) return;
  for (auto& [k, v] : model_->state()) t["model." + k] = v;
  for (auto& [k, v] : optim_->state_dict()) t["optim." + k] = v;
  for (auto& [k, v] : ema_->state_dict()) t["ema." + k] = v;
  json hist = json::array();
  for (auto& r : st_.history) hist.push_back(row_json(r));
  std::map<std::string, std::string> md = {
      {"hyp", opt_.hyp.to_json_text()}, {"model_config", mcfg_.to_json_text()}, {"data", opt_.data},
      {"epoch", std::to_string(st_.epoch)}, {"batch", std::to_string(st_.batch)},
      {"last_opt_step", std::to_string(st_.last_opt_step)}, {"best_fitness", exact_decimal(st_.best_fitness)},
      {"history", hist.dump()},
      {"sums", json({{"sums", {st_.sums[0], st_.sums[1], st_.sums[2], st_.sums[3]}}, {"seen", st_.seen}}).dump()},
      {"world", std::to_string(comm_->size())}};
  nn::save_safetensors((out_ / "weights" / "last.state.safetensors").string(), t, md);
  // The EMA weights alone, loadable by aerolite-infer / aerolite-val.
  save_weights((out_ / "weights" / "last.safetensors").string(), graph_, ema_->tensor_map());
}

void Run::add_grads(std::map<std::string, nn::Tensor>& t) {
  const auto& params = model_->parameters();
  if (!distributed()) {
    for (auto& [name, v] : params)
      if (v.grad().defined()) t["grad." + name] = v.grad();
    return;
  }
  // Right after an optimizer step no rank has a pending gradient: nothing to gather.
  double pending = 0;
  for (auto& [name, v] : params) pending += v.grad().defined() ? 1 : 0;
  comm_->allreduce_sum(&pending, 1);
  if (pending == 0) return;
  // One buffer a rank: a "defined" flag per parameter, then every gradient (zeros where undefined).
  const size_t P = params.size();
  int64_t n = static_cast<int64_t>(P);
  for (auto& [name, v] : params) n += v.value().numel();
  std::vector<float> send(static_cast<size_t>(n), 0.f), recv(lead() ? static_cast<size_t>(n) * comm_->size() : 0);
  float* q = send.data() + P;
  for (size_t i = 0; i < P; ++i) {
    const nn::Tensor& g = params[i].second.grad();
    const int64_t m = params[i].second.value().numel();
    if (g.defined()) send[i] = 1, std::memcpy(q, g.contiguous().data<float>(), static_cast<size_t>(m) * sizeof(float));
    q += m;
  }
  comm_->gather(send.data(), n, recv.data());
  if (!lead()) return;
  for (int r = 0; r < comm_->size(); ++r) {
    const float* base = recv.data() + static_cast<size_t>(r) * n;
    const float* g = base + P;
    for (size_t i = 0; i < P; ++i) {
      const nn::Var& v = params[i].second;
      const int64_t m = v.value().numel();
      if (base[i] != 0) {
        nn::Tensor gt = nn::Tensor::empty(v.value().shape(), nn::DType::F32);
        std::memcpy(gt.data<float>(), g, static_cast<size_t>(m) * sizeof(float));
        t["grad.r" + std::to_string(r) + "." + params[i].first] = gt;
      }
      g += m;
    }
  }
}

void Run::restore_grads() {
  const auto& md = resume_->metadata;
  const int saved = md.count("world") ? std::stoi(md.at("world")) : 1, N = comm_->size(), r = comm_->rank();
  auto key = [&](int k, const std::string& name) {
    return saved > 1 ? "grad.r" + std::to_string(k) + "." + name : "grad." + name;
  };
  for (auto& [name, v] : model_->parameters()) {
    if (saved == N) {
      if (resume_->has(key(r, name))) v.mutable_grad() = resume_->get(key(r, name)).clone();
      continue;
    }
    if (r != 0) continue;
    for (int k = 0; k < saved; ++k) {
      if (!resume_->has(key(k, name))) continue;
      const nn::Tensor& g = resume_->get(key(k, name));
      if (v.grad().defined()) v.mutable_grad().add_(g);
      else v.mutable_grad() = g.clone();
    }
  }
  if (saved != N && lead())
    std::fprintf(stderr,
                 "note: the checkpoint was written by %d rank(s), this run has %d: the gradients it had accumulated "
                 "continue as their sum on rank 0 (exact in value, not bit for bit)\n",
                 saved, N);
}

bool Run::agree_on_batch(double parts[4], bool finite, bool stop, int64_t* images) {
  stop_after_batch_ = stop;
  if (!distributed()) return finite;
  std::vector<double> v = {parts[0], parts[1], parts[2], parts[3], finite ? 0.0 : 1.0, stop ? 1.0 : 0.0,
                           static_cast<double>(*images)};
  append_values(v, bn_buffers_);
  comm_->allreduce_sum(v.data(), static_cast<int64_t>(v.size()));
  const double N = comm_->size();
  for (int k = 0; k < 4; ++k) parts[k] = v[k] / N;
  stop_after_batch_ = v[5] > 0;
  *images = static_cast<int64_t>(v[6]);
  assign_scaled(v, 7, 1.0 / N, bn_buffers_);
  return v[4] == 0;
}

void Run::share_validation(EpochRow& row) {
  if (!distributed()) return;
  std::vector<double> v = {row.p,      row.r,        row.f1,       row.map50, row.map,    row.mask_p,
                           row.mask_r, row.mask_f1,  row.mask_map50, row.mask_map, row.miou, row.fitness};
  const size_t head = v.size();
  std::vector<double> iou = row.class_iou;
  iou.resize(mcfg_.names.size(), NAN);
  v.insert(v.end(), iou.begin(), iou.end());
  comm_->broadcast(v.data(), static_cast<int64_t>(v.size()));
  if (lead()) return;
  row.p = v[0], row.r = v[1], row.f1 = v[2], row.map50 = v[3], row.map = v[4], row.mask_p = v[5], row.mask_r = v[6];
  row.mask_f1 = v[7], row.mask_map50 = v[8], row.mask_map = v[9], row.miou = v[10], row.fitness = v[11];
  row.class_iou.assign(v.begin() + static_cast<std::ptrdiff_t>(head), v.end());
}

uint64_t Run::full_state_hash() const {
  std::map<std::string, nn::Tensor> all = model_->state();
  for (auto& [k, v] : ema_->state_dict()) all["ema." + k] = v;
  for (auto& [k, v] : optim_->state_dict()) all["optim." + k] = v;
  return state_hash(all);
}

void Run::check_ranks_agree() const {
  if (!distributed()) return;
  if (!ranks_agree(*comm_, full_state_hash()))
    throw nn::Error("the weights of rank " + std::to_string(comm_->rank()) + " differ from rank 0's after epoch " +
                    std::to_string(st_.epoch + 1) + " (the ranks no longer train the same model)");
}

void Run::report_allreduce() {
  if (!reducer_) return;
  if (lead() && reducer_->calls() > 0)
    std::fprintf(stderr,
                 "  allreduce: %.2f ms per optimizer step, %.2f ms of it waiting for the slowest rank (%lld steps, %zu "
                 "buckets, %d ranks)\n",
                 1e3 * reducer_->seconds() / reducer_->calls(), 1e3 * reducer_->wait_seconds() / reducer_->calls(),
                 static_cast<long long>(reducer_->calls()), reducer_->buckets(), comm_->size());
  reducer_->reset_stats();
}

TrainSummary Run::stopped(TrainStatus status, const std::string& message, int epochs_done) const {
  TrainSummary s;
  s.status = status;
  s.message = message;
  s.epochs_done = epochs_done;
  s.best_fitness = st_.best_fitness;
  return s;
}

// Forward, losses and backward of one batch; an optimiser step (and EMA update) when the nominal
// batch is complete. parts: the batch's loss terms (box, obj, cls, seg).
bool Run::train_batch(data::Batch& b, double parts[4], bool stop, int64_t* images) {
  const TrainConfig& h = opt_.hyp;
  const int64_t ni = st_.batch + nb_ * static_cast<int64_t>(st_.epoch);
  int accumulate = accumulate_nominal_;
  if (ni <= nw_) {
    accumulate = nn::warmup_accumulate(ni, nw_, h.nbs, h.batch);
    nn::apply_warmup(*optim_, ni, nw_, st_.epoch, lf_, wc_);
  }
  auto outs = model_->forward(*ctx_, nn::Var(b.images), true);
  TotalLoss L = total_loss(*ctx_, outs, b.targets, b.masks, mcfg_, h.imgsz, lcfg_);
  parts[0] = L.det.box, parts[1] = L.det.obj, parts[2] = L.det.cls;
  parts[3] = L.seg.total.defined() ? L.seg.total.item() : 0.0;
  if (!agree_on_batch(parts, std::isfinite(L.total.item()), stop, images)) {
    ctx_->tape()->clear();
    return false;
  }
  ctx_->backward(L.total);
  if (ni - st_.last_opt_step >= accumulate) {
    if (reducer_) reducer_->sum_grads();  // the global batch's gradient on every rank
    optim_->step();
    optim_->zero_grad();
    ema_->update(model_->state());
    st_.last_opt_step = ni;
  }
  return true;
}

std::optional<TrainSummary> Run::train_epoch(int64_t* images, bool* stop_after_epoch) {
  const TrainConfig& h = opt_.hyp;
  const auto t_epoch = std::chrono::steady_clock::now();
  if (st_.batch == 0) nn::set_epoch_lr(*optim_, lf_, st_.epoch);
  for (; st_.batch < nb_; ++st_.batch) {
    std::optional<data::Batch> b = loader_->next();
    if (!b) break;
    double parts[4];
    int64_t batch_images = b->images.size(0);
    const bool asked = (opt_.stop_flag && opt_.stop_flag->load()) || (opt_.should_stop && opt_.should_stop(st_.epoch, st_.batch));
    if (!train_batch(*b, parts, asked, &batch_images)) {
      bar_.end_line();
      char m[256];
      std::snprintf(m, sizeof m,
                    "non-finite loss at epoch %d batch %d (box %g obj %g cls %g seg %g); stopped, the last good "
                    "checkpoint in %s/weights is kept",
                    st_.epoch + 1, st_.batch, parts[0], parts[1], parts[2], parts[3], out_.string().c_str());
      return stopped(TrainStatus::NonFinite, m, st_.epoch);
    }
    for (int k = 0; k < 4; ++k) st_.sums[k] += parts[k];
    ++st_.seen;
    *images += batch_images;
    loader_->recycle(std::move(*b));  // its buffers serve a later batch (no fresh page faults)
    const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_epoch).count();
    const double ips = *images / std::max(el, 1e-9);
    char line[256];
    const int done = st_.batch + 1, width = 20, fill = static_cast<int>(width * done / std::max<int64_t>(nb_, 1));
    std::snprintf(line, sizeof line, "epoch %d/%d %4d/%lld [%s%s] box %.4f obj %.4f cls %.4f seg %.4f %.1f img/s ETA %s",
                  st_.epoch + 1, h.epochs, done, static_cast<long long>(nb_), std::string(fill, '=').c_str(),
                  std::string(width - fill, ' ').c_str(), st_.sums[0] / st_.seen, st_.sums[1] / st_.seen,
                  st_.sums[2] / st_.seen, st_.sums[3] / st_.seen, ips, hms((nb_ - done) * h.batch / std::max(ips, 1e-9)).c_str());
    bar_.update(line, static_cast<double>(done) / nb_, done == nb_);
    const bool stop = stop_after_batch_;
    if (stop && st_.batch + 1 >= nb_) {
      // The epoch's last batch: finish the epoch (validation, history, checkpoint) and stop after it.
      *stop_after_epoch = true;
    } else if (stop) {
      ++st_.batch;
      bar_.end_line();
      save_checkpoint(/*with_grads=*/true);
      return stopped(TrainStatus::Interrupted,
                     "interrupted at epoch " + std::to_string(st_.epoch + 1) + " batch " + std::to_string(st_.batch) +
                         "; resumable checkpoint saved: --resume " + out_.string(),
                     st_.epoch);
    }
  }
  // End the loader's epoch (max_batches may have cut it short) without building skipped batches,
  // and consume its end-of-epoch marker.
  if (st_.batch < loader_->batches_per_epoch()) loader_->skip_rest_of_epoch();
  if (loader_->next()) throw nn::Error("internal: the loader has more batches in the epoch than expected");
  bar_.end_line();
  return std::nullopt;
}

void Run::validate_into(EpochRow& row) {
  const TrainConfig& h = opt_.hyp;
  InferModel em(graph_, ema_->tensor_map());
  ValOptions vo;
  vo.batch = std::max(1, h.batch);
  vo.conf = static_cast<float>(h.val_conf), vo.iou = static_cast<float>(h.val_iou);
  vo.max_images = h.val_images;
  vo.keep_images = h.plot_images;
  Progress vbar(opt_.progress);
  // the model as it is deployed: float32 products whatever the training precision
  const nn::GemmPrecisionGuard fp32(*ctx_, nn::GemmPrecision::F32);
  ctx_->set_threads(h.threads);  // the other replicas of this process wait: their cores are free
  ValResult v = validate(*ctx_, em, *val_pipe_, vo, [&](int d, int t) {
    vbar.update("  validating " + std::to_string(d) + "/" + std::to_string(t), static_cast<double>(d) / t, d == t);
  });
  ctx_->set_threads(local_threads());
  vbar.end_line();
  row.p = v.box.mp, row.r = v.box.mr, row.f1 = v.box.mf1, row.map50 = v.box.map50, row.map = v.box.map;
  row.mask_map50 = v.mask.map50, row.mask_map = v.mask.map, row.miou = v.miou, row.class_iou = v.class_iou;
  row.mask_p = v.mask.mp, row.mask_r = v.mask.mr, row.mask_f1 = v.mask.mf1;
  row.fitness = v.fitness();
  plot_pr_curves((out_ / "PR_curve.png").string(), v.box, mcfg_.names);
  plot_confusion((out_ / "confusion_matrix.png").string(), v.confusion, mcfg_.names);
  plot_val_images((out_ / "val_predictions.png").string(), v.kept, mcfg_.names);
  std::fprintf(stderr,
               "epoch %d/%d: box %.4f obj %.4f cls %.4f seg %.4f | P %.3f R %.3f mAP50 %.3f mAP50-95 %.3f | mask mAP50 "
               "%.3f | mIoU %.3f | %.1f img/s, val %.0f s\n",
               row.epoch, h.epochs, row.box, row.obj, row.cls, row.seg, row.p, row.r, row.map50, row.map,
               row.mask_map50, row.miou, row.img_per_s, v.seconds);
}

EpochRow Run::end_epoch_row(int64_t images, double secs) {
  const TrainConfig& h = opt_.hyp;
  EpochRow row{};
  row.epoch = st_.epoch + 1;
  const double seen = static_cast<double>(std::max<int64_t>(st_.seen, 1));
  row.box = st_.sums[0] / seen, row.obj = st_.sums[1] / seen, row.cls = st_.sums[2] / seen, row.seg = st_.sums[3] / seen;
  row.lr = optim_->groups()[1].lr;
  row.img_per_s = images / std::max(secs, 1e-9);
  if ((st_.epoch + 1) % h.val_every == 0 || st_.epoch + 1 == h.epochs) {
    // Rank 0 alone validates (the numbers of one process: the same EMA weights on all the images).
    if (lead()) validate_into(row);
    share_validation(row);
  } else {
    row.p = row.r = row.f1 = row.map50 = row.map = row.mask_map50 = row.mask_map = row.miou = NAN;
    row.mask_p = row.mask_r = row.mask_f1 = NAN;
    row.fitness = NAN;
    if (lead())
      std::fprintf(stderr, "epoch %d/%d: box %.4f obj %.4f cls %.4f seg %.4f | %.1f img/s\n", row.epoch, h.epochs, row.box,
                 row.obj, row.cls, row.seg, row.img_per_s);
  }
  return row;
}

void Run::finish_epoch(const EpochRow& row) {
  st_.history.push_back(row);
  st_.batch = 0;
  st_.sums[0] = st_.sums[1] = st_.sums[2] = st_.sums[3] = 0;
  st_.seen = 0;
  const bool improved = std::isfinite(row.fitness) && row.fitness > st_.best_fitness;
  if (improved) st_.best_fitness = row.fitness;
  ++st_.epoch;  // the checkpoint resumes at the next epoch
  save_checkpoint(/*with_grads=*/true);
  if (!lead()) {
    --st_.epoch;
    return;
  }
  if (improved) {
    save_weights((out_ / "weights" / "best.safetensors").string(), graph_, ema_->tensor_map());
    nn::write_file_atomic_with(
        (out_ / "weights" / "best.state.safetensors").string(),
        [&](const std::string& tmp) {
          fs::copy_file(out_ / "weights" / "last.state.safetensors", tmp, fs::copy_options::overwrite_existing);
          return true;
        },
        "aerolite-train");
  }
  write_results(out_, st_.history, mcfg_.names);
  --st_.epoch;
}

TrainSummary Run::train() {
  const TrainConfig& h = opt_.hyp;
  setup_data();
  setup_model();
  if (!opt_.resume.empty()) {
    restore_checkpoint();
    resume_.reset();  // its tensors are copied: the file's memory (weights, optimiser, EMA, gradients) goes
  }
  if (lead())
    std::fprintf(stderr, "training %s (%s, %lld params) on %zu images, %lld batches/epoch of %d, %d epochs, out %s%s\n",
                 mcfg_.name.c_str(), mcfg_.variant_tag().c_str(), static_cast<long long>(graph_.trainable_parameters()),
                 train_ds_->images.size(), static_cast<long long>(nb_), h.batch, h.epochs, out_.string().c_str(),
                 distributed() ? (", " + std::to_string(comm_->size()) + (h.replicas > 1 ? " replicas (threads) x " : " ranks x ") +
                                  std::to_string(h.batch / comm_->size()) +
                                  " images, " + (h.sync_bn ? "synchronized BN" : "per-rank BN"))
                                     .c_str()
                               : "");
  for (; st_.epoch < h.epochs; ++st_.epoch) {
    const auto t_epoch = std::chrono::steady_clock::now();
    int64_t images = 0;
    bool stop_after_epoch = false;
    if (auto s = train_epoch(&images, &stop_after_epoch)) return *s;
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_epoch).count();
    const EpochRow row = end_epoch_row(images, secs);
    report_allreduce();  // under the epoch's line
    finish_epoch(row);
    check_ranks_agree();
    if (stop_after_epoch && st_.epoch + 1 < h.epochs)
      return stopped(TrainStatus::Interrupted,
                     "interrupted after epoch " + std::to_string(st_.epoch + 1) +
                         "; resumable checkpoint saved: --resume " + out_.string(),
                     st_.epoch + 1);
  }
  TrainSummary summary = stopped(TrainStatus::Finished,
                                 "done: " + std::to_string(h.epochs) + " epochs; best fitness " +
                                     std::to_string(st_.best_fitness) + "; weights in " + (out_ / "weights").string(),
                                 h.epochs);
  if (distributed())  // each rank's own line: what it holds, for the logs (and the tests) to compare
    std::fprintf(stderr, "rank %d of %d: final state hash %016llx\n", comm_->rank(), comm_->size(),
                 static_cast<unsigned long long>(full_state_hash()));
  return summary;
}

// replicas=N: N threads, each the Run of one rank of a thread world (run_ranks: a rank that throws stops
// the others at their next collective; the first error is rethrown, and the run directory keeps its last
// complete checkpoint, as always).
TrainSummary train_replicas(const TrainOptions& opt, std::shared_ptr<const nn::TensorFile> resume, int n) {
  std::vector<std::unique_ptr<ReplicaComm>> comms = thread_comms(n);
  // one reference a rank, dropped by its Run once restored: the checkpoint is freed when all have read it
  std::vector<std::shared_ptr<const nn::TensorFile>> files(static_cast<size_t>(n), resume);
  resume.reset();
  std::vector<TrainSummary> out(static_cast<size_t>(n));
  cv::setNumThreads(1);  // process-wide, once: the replicas' loaders leave it alone (opencv_threads -1)
  run_ranks(comms, [&](int r) {
    try {
      TrainOptions o = opt;
      o.comm = comms[static_cast<size_t>(r)].get();
      out[static_cast<size_t>(r)] = Run(o, std::move(files[static_cast<size_t>(r)])).train();
    } catch (const std::exception& e) {  // named as an MPI rank's error is (aerolite-train's message)
      throw nn::Error("rank " + std::to_string(r) + " of " + std::to_string(n) + ": " + e.what());
    }
  });
  return out[0];
}

}  // namespace

TrainSummary train(const TrainOptions& opt) {
  std::shared_ptr<const nn::TensorFile> resume;
  TrainConfig h = opt.hyp;
  if (!opt.resume.empty()) {
    const fs::path sf = fs::path(opt.resume) / "weights" / "last.state.safetensors";
    if (!fs::exists(sf)) throw nn::Error("--resume " + opt.resume + ": no checkpoint " + sf.string());
    resume = std::make_shared<const nn::TensorFile>(nn::load_safetensors(sf.string()));
    if (resume->metadata.count("hyp")) h = TrainConfig::from_json_text(resume->metadata.at("hyp"), sf.string() + " (hyp)");
  }
  h.check_combination("the training options");
  if (h.replicas == 1) return Run(opt, std::move(resume)).train();
  if (opt.comm && opt.comm->size() > 1)
    throw nn::Error("replicas=" + std::to_string(h.replicas) + " runs the ranks as threads of one process; under mpirun (" +
                    std::to_string(opt.comm->size()) + " ranks) give each rank one replica and start more ranks (mpirun -np)");
  return train_replicas(opt, std::move(resume), h.replicas);
}

}  // namespace aerolite
