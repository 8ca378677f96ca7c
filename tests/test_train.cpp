// The training loop end to end: learning (a small model overfits a handful of images), exact
// resume after an interruption, and the stop on a non-finite loss.
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <thread>

#include "aerolite/data/coco.h"
#include "aerolite/data/pipeline.h"
#include "aerolite/graph.h"
#include "aerolite/infer_model.h"
#include "aerolite/train/comm.h"
#include "aerolite/train/trainer.h"
#include "aerolite/train/validator.h"
#include "aerolite/weights.h"
#include "nn/gemm.h"
#include "nn/safetensors.h"
#include "toy_dataset.h"

using namespace aerolite;
namespace fs = std::filesystem;
using Catch::Matchers::Contains;

namespace {

fs::path temp_dir(const std::string& name) {
  fs::path p = fs::temp_directory_path() / ("aerolite_" + name);
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

// A small AeroLite-MDNet (every module of the paper present): width 1/16 (8..64 channels) for the
// loop tests, 1/8 (8..128) for learning.
fs::path tiny_model(const fs::path& dir, double width = 0.0625) {
  ModelConfig c;
  c.width_multiple = width;
  c.imgsz = 128;
  std::ofstream(dir / "tiny.json") << c.to_json_text();
  return dir / "tiny.json";
}

// Overfitting settings: no augmentation, no warm-up, lr 0.01 cosine to 0.001, and a larger
// objectness gain (YOLOv5 scales it by (imgsz/640)^2, which is 0.04 at 128 px).
TrainConfig overfit_hyp(int epochs) {
  TrainConfig h;
  h.epochs = epochs;
  h.batch = 8;
  h.nbs = 8;
  h.imgsz = 128;
  h.workers = 2;
  h.threads = 2;
  h.lr0 = 0.01;
  h.lrf = 0.1;
  h.warmup_epochs = 0;
  h.hsv_h = h.hsv_s = h.hsv_v = 0;
  h.translate = h.scale = 0;
  h.fliplr = 0;
  h.mosaic = 0;
  h.obj = 5;
  h.val_every = epochs;
  h.plot_images = 4;
  return h;
}

nlohmann::json last_row(const fs::path& run) {
  std::ifstream f(run / "results.json");
  REQUIRE(f);
  return nlohmann::json::parse(f)["epochs"].back();
}

// The overfitting run of the learning tests: 8 toy images, the 1/8-width model, 300 epochs, in dir/run.
TrainOptions overfit_options(const fs::path& dir, const std::string& precision) {
  make_toy_dataset(dir / "data", 8, 128, 7);
  TrainOptions o;
  o.data = (dir / "data").string();
  o.model_cfg = tiny_model(dir, 0.125).string();
  o.out_dir = (dir / "run").string();
  o.hyp = overfit_hyp(300);
  o.hyp.precision = precision;
  o.progress = false;
  return o;
}

}  // namespace

TEST_CASE("a small model overfits a handful of synthetic images (box mAP50 >= 0.9)", "[train][learning]") {
  const fs::path dir = temp_dir("overfit");
  TrainSummary s = train(overfit_options(dir, "fp32"));
  REQUIRE(s.status == TrainStatus::Finished);
  const auto r = last_row(dir / "run");
  INFO("last epoch: " << r.dump());
  CHECK(r["mAP50"].get<double>() >= 0.9);
  // The loss went down and every artefact a person looks at is there.
  std::ifstream f(dir / "run" / "results.json");
  auto rows = nlohmann::json::parse(f)["epochs"];
  CHECK(rows.back()["train/box"].get<double>() < rows.front()["train/box"].get<double>());
  for (const char* file : {"results.csv", "results.png", "PR_curve.png", "confusion_matrix.png", "val_predictions.png",
                           "weights/last.safetensors", "weights/best.safetensors", "weights/last.state.safetensors",
                           "hyp.json", "model.json"})
    CHECK(fs::exists(dir / "run" / file));
}

// The bf16 GEMM precision (--set precision=bf16) learns the same handful of images as float32 does
// above; on a CPU without AVX512_BF16 the run is refused before any work instead.
TEST_CASE("a small model overfits a handful of synthetic images in bf16 precision too", "[train][learning][bf16]") {
  const fs::path dir = temp_dir("overfit_bf16");
  const TrainOptions o = overfit_options(dir, "bf16");
  if (!nn::gemm_bf16_available()) {
    REQUIRE_THROWS_WITH(train(o), Contains("AVX512_BF16"));
    return;
  }
  TrainSummary s = train(o);
  REQUIRE(s.status == TrainStatus::Finished);
  const auto r = last_row(dir / "run");
  INFO("last epoch: " << r.dump());
  CHECK(r["mAP50"].get<double>() >= 0.9);
}

TEST_CASE("resume after an interruption continues bit for bit", "[train][resume]") {
  const fs::path dir = temp_dir("resume");
  make_toy_dataset(dir / "data", 6, 64, 3);
  TrainOptions o;
  o.data = (dir / "data").string();
  o.model_cfg = tiny_model(dir).string();
  o.hyp = overfit_hyp(3);
  o.hyp.imgsz = 64;
  o.hyp.batch = 2;
  o.hyp.nbs = 4;  // accumulation over 2 batches: the interruption falls between optimiser steps
  o.hyp.mosaic = 1.0;
  o.hyp.fliplr = 0.5;
  o.hyp.val_every = 1;
  o.progress = false;
  // Uninterrupted run.
  o.out_dir = (dir / "a").string();
  const TrainSummary sa = train(o);
  REQUIRE(sa.status == TrainStatus::Finished);
  // Interrupted in the middle of epoch 2 (after its first batch, with a pending accumulated gradient).
  o.out_dir = (dir / "b").string();
  o.should_stop = [](int epoch, int batch) { return epoch == 1 && batch == 0; };
  TrainSummary s = train(o);
  REQUIRE(s.status == TrainStatus::Interrupted);
  CHECK_THAT(s.message, Contains("--resume"));
  TrainOptions r;
  r.resume = (dir / "b").string();
  r.progress = false;
  REQUIRE(train(r).status == TrainStatus::Finished);
  // Same EMA weights, same optimiser state, same per-epoch losses and metrics.
  nn::TensorFile wa = nn::load_safetensors((dir / "a" / "weights" / "last.state.safetensors").string());
  nn::TensorFile wb = nn::load_safetensors((dir / "b" / "weights" / "last.state.safetensors").string());
  REQUIRE(wa.tensors.size() == wb.tensors.size());
  for (auto& [name, t] : wa.tensors) {
    INFO(name);
    REQUIRE(wb.has(name));
    CHECK(t.to_vector() == wb.get(name).to_vector());
  }
  // Interrupted on the last batch of epoch 1: the epoch is finished (validated, saved) first.
  o.out_dir = (dir / "c").string();
  o.should_stop = [](int epoch, int batch) { return epoch == 0 && batch == 2; };
  TrainSummary sc = train(o);
  REQUIRE(sc.status == TrainStatus::Interrupted);
  CHECK_THAT(sc.message, Contains("after epoch 1"));
  r.resume = (dir / "c").string();
  REQUIRE(train(r).status == TrainStatus::Finished);
  nn::TensorFile wc = nn::load_safetensors((dir / "c" / "weights" / "last.state.safetensors").string());
  for (auto& [name, t] : wa.tensors) {
    INFO("c: " << name);
    REQUIRE(wc.has(name));
    CHECK(t.to_vector() == wc.get(name).to_vector());
  }
  // The best fitness is stored exactly (it decides which later epoch may overwrite best.safetensors
  // after a resume), and the resumed runs chose the same best weights as the uninterrupted one.
  for (const nn::TensorFile* w : {&wa, &wb, &wc}) CHECK(std::stod(w->metadata.at("best_fitness")) == sa.best_fitness);
  // (the toy run's fitness may be a short number; the text form itself, 17 significant digits
  // instead of std::to_string's 6 decimals:)
  const double third = 1.0 / 3.0, tiny = 1.234567890123e-9;
  CHECK(std::stod(exact_decimal(third)) == third);
  CHECK(std::stod(exact_decimal(tiny)) == tiny);
  CHECK(std::stod(exact_decimal(0.1 + 0.2)) == 0.1 + 0.2);
  for (const char* run : {"b", "c"}) {
    nn::TensorFile ba = nn::load_safetensors((dir / "a" / "weights" / "best.safetensors").string());
    nn::TensorFile bx = nn::load_safetensors((dir / run / "weights" / "best.safetensors").string());
    for (auto& [name, t] : ba.tensors) {
      INFO(run << " best: " << name);
      REQUIRE(bx.has(name));
      CHECK(t.to_vector() == bx.get(name).to_vector());
    }
  }
  std::ifstream fa(dir / "a" / "results.json"), fb(dir / "b" / "results.json");
  auto ra = nlohmann::json::parse(fa)["epochs"], rb = nlohmann::json::parse(fb)["epochs"];
  REQUIRE(ra.size() == 3);
  REQUIRE(rb.size() == 3);
  for (size_t e = 0; e < 3; ++e)
    for (const char* k : {"train/box", "train/obj", "train/cls", "train/seg", "mAP50", "mAP50-95", "mIoU"}) {
      INFO("epoch " << e << " " << k);
      CHECK(ra[e][k] == rb[e][k]);
    }
}

TEST_CASE("a non-finite loss stops training with a clear message and keeps the last good checkpoint",
          "[train][nan]") {
  const fs::path dir = temp_dir("nan");
  make_toy_dataset(dir / "data", 4, 64, 5);
  TrainOptions o;
  o.data = (dir / "data").string();
  o.model_cfg = tiny_model(dir).string();
  o.out_dir = (dir / "run").string();
  o.hyp = overfit_hyp(1);
  o.hyp.imgsz = 64;
  o.hyp.batch = 2;
  o.progress = false;
  REQUIRE(train(o).status == TrainStatus::Finished);
  const fs::path last = dir / "run" / "weights" / "last.safetensors";
  const auto before = fs::last_write_time(last);
  const auto bytes = fs::file_size(last);
  // Poison one weight: the first forward pass produces NaN.
  Graph g = build_graph(ModelConfig::load(o.model_cfg));
  Weights w = load_weights(g, last.string());
  w["detect.0.bias"].data<float>()[4] = NAN;
  save_weights((dir / "nan.safetensors").string(), g, w);
  o.init_weights = (dir / "nan.safetensors").string();
  TrainSummary s = train(o);
  CHECK(s.status == TrainStatus::NonFinite);
  CHECK_THAT(s.message, Contains("non-finite loss") && Contains("epoch 1 batch 0") && Contains("kept"));
  CHECK(fs::last_write_time(last) == before);
  CHECK(fs::file_size(last) == bytes);
  CHECK_NOTHROW(load_weights(g, last.string()));
}

// predictions.json (aerolite-val) is in the COCO results format: the annotation file's category ids.
// Renumbered to 11..13 here so that neither the model's indices (0..2) nor index + 1 pass.
TEST_CASE("validation predictions carry the annotation file's category ids", "[train][val]") {
  const fs::path dir = temp_dir("val_categories");
  make_toy_dataset(dir / "data", 4, 64, 11);
  const fs::path ann = dir / "data" / "annotations" / "instances_val.json";
  nlohmann::json j;
  {
    std::ifstream f(ann);
    f >> j;
  }
  for (auto& c : j["categories"]) c["id"] = c["id"].get<int>() + 10;
  for (auto& a : j["annotations"]) a["category_id"] = a["category_id"].get<int>() + 10;
  std::ofstream(ann) << j.dump();
  const ModelConfig cfg = ModelConfig::load(tiny_model(dir).string());
  const Graph g = build_graph(cfg);
  nn::Context ctx(1, 3);
  const Weights w = init_weights(g, ctx);
  data::CocoOptions co;
  co.class_names = cfg.names;
  auto ds = std::make_shared<const data::CocoDataset>(
      data::load_coco(ann.string(), (dir / "data" / "images" / "val").string(), co));
  data::PipelineConfig pc;
  pc.imgsz = 64;
  pc.augment = false;
  const data::Pipeline pipe(ds, pc);
  const InferModel model(g, w);
  ValOptions vo;
  vo.conf = 1e-6f;
  vo.collect_predictions = true;
  const ValResult v = validate(ctx, model, pipe, vo);
  REQUIRE(!v.predictions_json.empty());
  std::set<int64_t> seen;
  for (const auto& p : v.predictions_json) seen.insert(nlohmann::json::parse(p)["category_id"].get<int64_t>());
  INFO(v.predictions_json.size() << " predictions, first " << v.predictions_json.front());
  for (int64_t c : seen) CHECK((c >= 11 && c <= 13));
}

// The shipped recipe file parses and equals the built-in defaults (so neither drifts); --set and
// the file reach the loss (the focal alpha among them); bad values are refused with the key named.
TEST_CASE("training hyperparameters: the recipe file, overrides, and refusals", "[train][config]") {
  const TrainConfig file = TrainConfig::load(std::string(AEROLITE_SOURCE_DIR) + "/train/hyp.scratch.json");
  CHECK(file.to_json_text() == TrainConfig{}.to_json_text());
  CHECK(file.loss_config().fl_gamma == 1.5);
  CHECK(file.loss_config().fl_alpha == 0.25);
  TrainConfig c;
  c.set("fl_alpha=0.5");
  c.set("fl_gamma=0");
  CHECK(c.loss_config().fl_alpha == 0.5);
  CHECK(c.loss_config().fl_gamma == 0.0);
  const TrainConfig j = TrainConfig::from_json_text(R"({"fl_alpha": 0.4, "obj": 2.0})", "h.json");
  CHECK(j.loss_config().fl_alpha == 0.4);
  CHECK(j.loss_config().obj == 2.0);
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"fl_alpha": 1.5})", "h.json"),
                      Contains("h.json") && Contains("fl_alpha"));
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"fl_gamma": -1})", "h.json"), Contains("fl_gamma"));
  // random convolution (data::PipelineConfig::randconv): a share of the samples, off by default
  CHECK(file.randconv == 0.0);
  c.set("randconv=0.5");
  CHECK(c.randconv == 0.5);
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"randconv": 1.5})", "h.json"), Contains("h.json") && Contains("randconv"));
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"fl_alfa": 0.3})", "h.json"), Contains("fl_alfa"));
  // Found by fuzzing (tests/fuzz/regressions/train_config): a number too large for a double escaped as nlohmann's
  // out_of_range instead of nn::Error, in the file and in a key=value override.
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"epochs": 1e309})", "h.json"), Contains("h.json") && Contains("1e309"));
  REQUIRE_THROWS_WITH(c.set("lr0=1e999"), Contains("lr0=1e999") && Contains("cannot parse"));
  // An integer out of the field's range was wrapped silently (4294967297 epochs read as 1).
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"epochs": 4294967297})", "h.json"),
                      Contains("h.json") && Contains("epochs") && Contains("4294967297"));
  REQUIRE_THROWS_WITH(c.set("seed=-1"), Contains("seed") && Contains("-1"));
  // --crop N (aerolite-train's shortcut for crop=N): 0 by default, the side of the crop resized to imgsz.
  CHECK(c.crop == 0);
  c.set("crop=640");
  CHECK(c.crop == 640);
  CHECK(TrainConfig::from_json_text(c.to_json_text(), "hyp.json").crop == 640);  // a resumed run keeps it
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"crop": -1})", "h.json"), Contains("h.json") && Contains("crop"));
  // precision: a word on the command line (no JSON quotes), a string in the file, one of two values.
  CHECK(c.precision == "fp32");
  c.set("precision=bf16");
  CHECK(c.precision == "bf16");
  CHECK(TrainConfig::from_json_text(c.to_json_text(), "hyp.json").precision == "bf16");
  REQUIRE_THROWS_WITH(c.set("precision=fp16"), Contains("precision") && Contains("fp16") && Contains("bf16"));
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"precision": 16})", "h.json"),
                      Contains("h.json") && Contains("precision") && Contains("string"));
  // replicas: threads and batch its multiples, checked once the overrides are all in (any order of --set).
  TrainConfig r;
  r.set("replicas=4");
  r.set("threads=4");
  CHECK_NOTHROW(r.check_combination("cli"));
  // a --hyp file is checked with the overrides that follow it, not alone
  TrainConfig f = TrainConfig::from_json_text(R"({"replicas": 4})", "h.json");
  f.set("threads=4");
  f.set("batch=8");
  CHECK_NOTHROW(f.check_combination("h.json + overrides"));
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"replicas": 2, "threads": 3})", "h.json").check_combination("h.json"),
                      Contains("h.json") && Contains("threads (3)") && Contains("replicas (2)"));
  REQUIRE_THROWS_WITH(TrainConfig::from_json_text(R"({"replicas": 2, "threads": 2, "batch": 5})", "h.json").check_combination("h.json"),
                      Contains("batch (5)") && Contains("replicas (2)"));
  REQUIRE_THROWS_WITH(r.set("replicas=0"), Contains("replicas"));
}

// The ranks of replicas=N (train/src/comm_threads.cpp): the collectives of N threads.
TEST_CASE("thread ranks: sums in rank order, broadcast, gather, and a failing rank stops the others", "[train][replicas]") {
  const int n = 3;
  auto comms = thread_comms(n);
  std::vector<std::vector<float>> sums(n), gathered(n);
  std::vector<std::vector<double>> bcast(n);
  auto rank_main = [&](int r) {
    Comm& c = *comms[static_cast<size_t>(r)];
    // Values whose float sum depends on the order: in rank order (1e8 - 1e8) + 1 = 1; (1e8 + 1) - 1e8 would
    // be 0 (1e8 + 1 rounds to 1e8).
    const float mine[3] = {1e8f, -1e8f, 1.f};
    std::vector<float> v(7);
    for (int i = 0; i < 7; ++i) v[static_cast<size_t>(i)] = mine[r] * static_cast<float>(i + 1);
    c.allreduce_sum(v.data(), 7);
    sums[static_cast<size_t>(r)] = v;
    std::vector<double> b = {double(r), double(10 * r)};
    c.broadcast(b.data(), 2);
    bcast[static_cast<size_t>(r)] = b;
    const float send[2] = {float(r), float(r) + 0.5f};
    std::vector<float> recv(r == 0 ? 2 * n : 0);
    c.gather(send, 2, recv.data());
    gathered[static_cast<size_t>(r)] = recv;
  };
  std::vector<std::thread> ts;
  for (int r = 1; r < n; ++r) ts.emplace_back(rank_main, r);
  rank_main(0);
  for (auto& t : ts) t.join();
  for (int r = 0; r < n; ++r) {
    for (int i = 0; i < 7; ++i) {
      const float want = float(i + 1);  // rank order
      CHECK(sums[static_cast<size_t>(r)][static_cast<size_t>(i)] == want);
    }
    CHECK(bcast[static_cast<size_t>(r)] == std::vector<double>{0, 0});
  }
  CHECK(gathered[0] == std::vector<float>{0, 0.5f, 1, 1.5f, 2, 2.5f});
  // A rank that fails: the others throw out of the collective they wait in, naming the failed rank.
  auto two = thread_comms(2);
  std::string caught;
  std::thread waiter([&] {
    try {
      double x = 1;
      two[1]->allreduce_sum(&x, 1);
    } catch (const std::exception& e) {
      caught = e.what();
    }
  });
  two[0]->fail();
  waiter.join();
  CHECK_THAT(caught, Contains("rank 0 failed"));
  // Ranks in different collectives (or sizes): every rank throws instead of touching another's buffer.
  auto pair = thread_comms(2);
  std::string said[2];
  auto mismatched = [&](int r) {
    try {
      std::vector<double> v(static_cast<size_t>(2 + r));
      pair[static_cast<size_t>(r)]->allreduce_sum(v.data(), 2 + r);
    } catch (const std::exception& e) {
      said[r] = e.what();
    }
  };
  std::thread other(mismatched, 1);
  mismatched(0);
  other.join();
  for (const std::string& m : said) CHECK_THAT(m, Contains("out of step") && Contains("of 2") && Contains("of 3"));
}
