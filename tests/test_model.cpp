// AeroLite-MDNet model: config validation, tensor names and counts, executors agree, and the
// C++ model matches the PyTorch reference (tests/reference/aerolite_mdnet.py) on fixtures.
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>
#include <cstring>

#include "model_util.h"
#include "test_util.h"
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "aerolite/infer_model.h"
#include "aerolite/train_model.h"
#include "nn/ops.h"

using namespace aerolite;
using Catch::Matchers::Contains;

namespace {

const std::string kFixtures = AEROLITE_FIXTURE_DIR;
const std::string kDefaultConfig = std::string(AEROLITE_SOURCE_DIR) + "/models/aerolite-mdnet.json";

using testutil::rel_error;

using testutil::lively_weights;

ModelConfig small_config() {
  ModelConfig c;
  c.width_multiple = 0.0625;
  c.imgsz = 64;
  return c;
}

}  // namespace

TEST_CASE("default model: tensor names and shapes equal the tensors file - 7881847 parameters", "[model]") {
  Graph g = build_graph(ModelConfig::load(kDefaultConfig));
  std::ifstream f(kFixtures + "/../aerolite-mdnet-tensors.txt");
  REQUIRE(f);
  std::vector<std::string> want;
  for (std::string line; std::getline(f, line);)
    if (!line.empty()) want.push_back(line);
  const auto ps = g.params();
  REQUIRE(ps.size() == want.size());
  for (size_t i = 0; i < ps.size(); ++i) {
    std::string shape;
    for (size_t d = 0; d < ps[i].shape.size(); ++d) shape += (d ? "x" : "") + std::to_string(ps[i].shape[d]);
    INFO("line " << i + 1);
    CHECK(ps[i].name + " " + shape == want[i]);
  }
  CHECK(g.trainable_parameters() == 7881847);
  auto shapes = g.infer_shapes(1, 640, 640);
  CHECK(shapes[g.outputs[0]] == nn::Shape{1, 24, 80, 80});
  CHECK(shapes[g.outputs[1]] == nn::Shape{1, 24, 40, 40});
  CHECK(shapes[g.outputs[2]] == nn::Shape{1, 24, 20, 20});
  CHECK(shapes[g.outputs[3]] == nn::Shape{1, 3, 640, 640});
}

TEST_CASE("ablation switches change the graph as the SPEC says", "[model]") {
  ModelConfig base = ModelConfig::load(kDefaultConfig);
  auto names = [](const Graph& g) {
    std::set<std::string> s;
    for (auto& p : g.params()) s.insert(p.name);
    return s;
  };
  const auto full = names(build_graph(base));
  ModelConfig c = base;
  c.sca = false;
  auto no_sca = names(build_graph(c));
  CHECK(no_sca.count("backbone.stage1.ca.fc.weight") == 0);
  CHECK(no_sca.count("neck.out5.sa.conv.weight") == 0);
  CHECK(no_sca.count("backbone.stem.ca.fc.weight") == 1);
  c = base;
  c.ca = false;
  auto no_ca = names(build_graph(c));
  CHECK(no_ca.count("backbone.stem.ca.fc.weight") == 0);
  CHECK(no_ca.count("backbone.stem.conv.conv.weight") == 1);
  c = base;
  c.seg = false;
  Graph gs = build_graph(c);
  for (auto& n : names(gs)) CHECK(n.rfind("seg.", 0) != 0);
  CHECK(gs.output_names.size() == 3);
  c = base;
  c.dcn = false;
  auto no_dcn = names(build_graph(c));
  CHECK(no_dcn.count("backbone.down2.conv.weight") == 1);
  CHECK(no_dcn.count("backbone.down2.offset.weight") == 0);
  c = base;
  c.modulated = false;
  for (auto& p : build_graph(c).params())
    if (p.name == "backbone.down1.offset.weight") CHECK(p.shape == nn::Shape{18, 32, 3, 3});
  // Every other tensor keeps its name.
  for (auto& n : no_sca) CHECK(full.count(n) == 1);
}

TEST_CASE("invalid configs are rejected with the key named", "[model][config]") {
  auto bad = [](const std::string& text) { return ModelConfig::from_json_text(text, "cfg.json"); };
  REQUIRE_THROWS_WITH(bad(R"({"nc": 3, "widht_multiple": 0.5})"), Contains("cfg.json") && Contains("widht_multiple") && Contains("unknown"));
  REQUIRE_THROWS_WITH(bad(R"({"sca": "yes"})"), Contains("\"sca\"") && Contains("true or false"));
  REQUIRE_THROWS_WITH(bad(R"({"imgsz": 600})"), Contains("\"imgsz\"") && Contains("multiple of 32"));
  REQUIRE_THROWS_WITH(bad(R"({"nc": 2, "names": ["a", "b", "c"]})"), Contains("\"names\"") && Contains("nc = 2"));
  REQUIRE_THROWS_WITH(bad(R"({"nc": 0})"), Contains("\"nc\""));
  REQUIRE_THROWS_WITH(bad(R"({"width_multiple": -1})"), Contains("\"width_multiple\""));
  REQUIRE_THROWS_WITH(bad(R"({"anchors": [[1,2,3,4,5,6],[1,2,3,4,5,6]]})"), Contains("\"anchors\""));
  REQUIRE_THROWS_WITH(bad(R"({"nc": 3,)"), Contains("cfg.json") && Contains("JSON"));
  // Found by fuzzing (tests/fuzz/regressions/model_config): a number too large for a double was an uncaught
  // nlohmann out_of_range exception, not nn::Error.
  REQUIRE_THROWS_WITH(bad(R"({"width_multiple": 1e309})"), Contains("cfg.json") && Contains("not valid JSON") && Contains("1e309"));
  // Also found by fuzzing (tests/fuzz/regressions/model_config/nc_huge.json): "nc": 399999999 made 4e8 class names
  // (gigabytes) before failing; an integer beyond 32 bits was wrapped (4294967299 read as nc = 3).
  REQUIRE_THROWS_WITH(bad(R"({"nc": 399999999})"), Contains("\"nc\"") && Contains("1..10000"));
  REQUIRE_THROWS_WITH(bad(R"({"nc": 4294967299})"), Contains("\"nc\"") && Contains("32 bits"));
  REQUIRE_THROWS_WITH(bad(R"({"imgsz": -4294966656})"), Contains("\"imgsz\"") && Contains("32 bits"));
  REQUIRE_THROWS_WITH(ModelConfig::load("/nonexistent/cfg.json"), Contains("/nonexistent/cfg.json"));
  ModelConfig ok = bad(R"({"nc": 1, "names": ["nest"], "seg": false, "imgsz": 320})");
  CHECK(ok.nc == 1);
  CHECK(build_graph(ok).outputs.size() == 3);
  // Round trip through JSON.
  ModelConfig def = ModelConfig::load(kDefaultConfig);
  ModelConfig back = ModelConfig::from_json_text(def.to_json_text(), "roundtrip");
  CHECK(back.to_json_text() == def.to_json_text());
}

TEST_CASE("weights with a wrong or missing tensor are rejected by name", "[model][weights]") {
  nn::Context ctx(1, 5);
  Graph g = build_graph(small_config());
  Weights w = init_weights(g, ctx);
  Weights missing = w;
  missing.erase("neck.out4.cv3.conv.weight");
  REQUIRE_THROWS_WITH(check_weights(g, missing, "w.safetensors"), Contains("w.safetensors") && Contains("neck.out4.cv3.conv.weight") && Contains("missing"));
  Weights wrong = w;
  wrong["detect.1.bias"] = nn::Tensor::zeros({5});
  REQUIRE_THROWS_WITH(check_weights(g, wrong, "w.safetensors"), Contains("detect.1.bias") && Contains("[5]"));
  Weights extra = w;
  extra["backbone.down1.conv.weight"] = nn::Tensor::zeros({8, 8, 3, 3});
  REQUIRE_THROWS_WITH(check_weights(g, extra, "w.safetensors"), Contains("backbone.down1.conv.weight"));
  CHECK_NOTHROW(check_weights(g, extra, "w.safetensors", /*allow_extra=*/true));
}

TEST_CASE("fused-BN inference equals unfused inference and the training executor in eval mode", "[model][infer]") {
  nn::GradContext ctx(2, 11);
  for (bool dcn : {true, false}) {
    ModelConfig cfg = small_config();
    cfg.dcn = dcn;
    Graph g = build_graph(cfg);
    Weights w = lively_weights(g, ctx);
    nn::Tensor x = ctx.uniform({2, 3, 64, 64}, 0, 1);
    InferOptions no_fold;
    no_fold.fuse_bn = false;
    InferModel fused(g, w), unfused(g, w, no_fold);
    auto a = fused.run(ctx, x), b = unfused.run(ctx, x);
    TrainModel tm(g, w);
    nn::NoGradGuard ng(ctx);
    auto c = tm.forward(ctx, nn::Var(x), /*training=*/false);
    REQUIRE(a.size() == 4);
    for (size_t i = 0; i < a.size(); ++i) {
      INFO(g.output_names[i] << " dcn " << dcn);
      CHECK(rel_error(a[i], b[i]) <= 1e-4);
      CHECK(rel_error(c[i].value(), b[i]) <= 1e-5);
      // The outputs must vary spatially, or the comparison would prove little.
      auto v = b[i].to_vector();
      CHECK(*std::max_element(v.begin(), v.end()) - *std::min_element(v.begin(), v.end()) > 1e-2);
    }
  }
}

// The load-time packing and the shortcut adds fused into conv epilogues (InferOptions::fuse_layers)
// change nothing: the detection outputs equal the one-kernel-per-node executor bit for bit, with and
// without DCN, batch 2, 2 threads; the seg logits, whose 1x1 convs run before the upsamplings, agree
// to float rounding. A requested intermediate conv output stays the conv's own output (its add is
// then not fused).
TEST_CASE("inference layer fusions equal the one-kernel-per-node executor bit for bit", "[model][infer]") {
  nn::GradContext ctx(2, 12);
  for (bool dcn : {true, false}) {
    ModelConfig cfg = small_config();
    cfg.dcn = dcn;
    Graph g = build_graph(cfg);
    Weights w = lively_weights(g, ctx);
    nn::Tensor x = ctx.uniform({2, 3, 96, 64}, 0, 1);
    InferOptions plain;
    plain.fuse_layers = false;
    InferModel fused(g, w), reference(g, w, plain);
    CHECK(fused.fused_adds() > 0);
    CHECK(reference.fused_adds() == 0);
    InferStats fused_stats, reference_stats;
    auto a = fused.run(ctx, x, &fused_stats), b = reference.run(ctx, x, &reference_stats);
    CHECK(fused_stats.deferred_upsamplings == 3);  // the seg branch's three, before its 1x1 convs
    CHECK(reference_stats.deferred_upsamplings == 0);
    REQUIRE(a.size() == b.size());
    for (size_t i = 0; i < a.size(); ++i) {
      INFO(g.output_names[i] << " dcn " << dcn);
      REQUIRE(a[i].shape() == b[i].shape());
      if (g.output_names[i] == "seg")  // 1x1 convs at low resolution: the same sums, SiLU's vector/scalar
        CHECK(rel_error(a[i], b[i]) <= 1e-6);  // lanes may round differently
      else
        CHECK(std::memcmp(a[i].raw_data(), b[i].raw_data(), a[i].numel() * 4) == 0);
    }
    // the conv before the first Add, and the Add: both as the reference computes them
    int add = -1;
    for (size_t i = 0; i < g.nodes.size() && add < 0; ++i)
      if (g.nodes[i].kind == NodeKind::Add) add = static_cast<int>(i);
    REQUIRE(add > 0);
    const int conv = std::max(g.nodes[add].inputs[0], g.nodes[add].inputs[1]);
    auto fa = fused.run_nodes(ctx, x, {conv, add}), fb = reference.run_nodes(ctx, x, {conv, add});
    for (int k = 0; k < 2; ++k)
      CHECK(std::memcmp(fa[k].raw_data(), fb[k].raw_data(), fa[k].numel() * 4) == 0);
    CHECK(std::memcmp(fa[0].raw_data(), fa[1].raw_data(), fa[0].numel() * 4) != 0);
  }
}

TEST_CASE("save and load weights round trip - F16 storage included", "[model][weights]") {
  nn::Context ctx(1, 3);
  Graph g = build_graph(small_config());
  Weights w = lively_weights(g, ctx);
  const std::string path = (std::filesystem::temp_directory_path() / "aerolite_test_weights.safetensors").string();
  save_weights(path, g, w);
  Weights r = load_weights(g, path);
  for (auto& [n, t] : w) CHECK(rel_error(r.at(n), t) == 0.0);
  nn::TensorFile f = nn::load_safetensors(path);
  CHECK(ModelConfig::from_json_text(f.metadata.at("config"), path).variant_tag() == g.config.variant_tag());
  save_weights(path, g, w, nn::StoreType::F16);
  Weights h = load_weights(g, path);
  for (auto& [n, t] : w) CHECK(rel_error(h.at(n), t) <= 1e-3);
  std::filesystem::remove(path);
}

// ---- PyTorch reference fixtures (tests/reference/make_model_fixtures.py) ----
namespace {

struct ModelFixture {
  ModelConfig cfg;
  Graph graph;
  Weights weights;
  nn::TensorFile ref;
};

ModelFixture load_fixture(const std::string& tag) {
  const std::string path = kFixtures + "/model_" + tag + ".safetensors";
  nn::TensorFile ref = nn::load_safetensors(path);
  ModelConfig cfg = ModelConfig::from_json_text(ref.metadata.at("config"), path);
  Graph g = build_graph(cfg);
  // The shared weights file holds the union of all variants' tensors; DCNv1 offsets live apart.
  Weights all;
  for (auto& [n, t] : nn::load_safetensors(kFixtures + "/model_weights.safetensors").tensors) all[n] = t;
  if (!cfg.modulated)
    for (auto& [n, t] : nn::load_safetensors(kFixtures + "/model_weights_dcnv1.safetensors").tensors) all[n] = t;
  check_weights(g, all, "model_weights.safetensors", /*allow_extra=*/true);
  Weights w;
  for (auto& p : g.params()) {
    // Each variant carries BN running statistics fitted to its own activations.
    const std::string own = "eval.running." + p.name;
    w[p.name] = (ref.has(own) ? ref.get(own) : all.at(p.name)).to(nn::DType::F32);
  }
  return {cfg, g, w, std::move(ref)};
}

std::vector<std::string> fixture_tags() {
  std::vector<std::string> tags;
  for (int v = 0; v < 16; ++v) {
    std::ostringstream o;
    o << "sca" << !(v & 8) << "_ca" << !(v & 4) << "_seg" << !(v & 2) << "_dcn" << !(v & 1) << "_mod1";
    tags.push_back(o.str());
  }
  tags.push_back("sca1_ca1_seg1_dcn1_mod0");
  return tags;
}

nn::Tensor fixture_input() { return nn::load_safetensors(kFixtures + "/model_input.safetensors").get("input").to(nn::DType::F32); }

}  // namespace

// The reference is computed in float64 and stored in float32 (storage rounding ~6e-8 of max|ref|).
// float64 runs of our model must match it to 1e-6 (outputs) and 1e-5 (gradients), far inside
// the 1e-4 / 1e-3 required; float32 runs must match at 1e-4 / 1e-3 on the default variant.
// (This random-weight net amplifies float32 rounding: PyTorch's own float32 run of the
// ablation variants differs from its float64 run by up to 1.3e-4 in eval mode, see
// tests/reference/README.md, so float32 parity on every variant is not a meaningful test.)
namespace {
struct Tolerances {
  double out, grad;
};
void check_against_reference(const std::string& tag, nn::DType dt, Tolerances tol, const nn::Tensor& x_in,
                             const nn::TensorFile& R) {
  ModelFixture f = load_fixture(tag);
  const nn::Tensor x = x_in.to(dt);
  nn::GradContext ctx(2);
  {
    TrainModel tm(f.graph, f.weights, dt);
    nn::NoGradGuard ng(ctx);
    auto out = tm.forward(ctx, nn::Var(x), false);
    InferOptions io;
    io.dtype = dt;
    auto inf = InferModel(f.graph, f.weights, io).run(ctx, x);
    for (size_t i = 0; i < out.size(); ++i) {
      const std::string name = f.graph.output_names[i];
      INFO(tag << " " << nn::dtype_name(dt) << " eval " << name);
      CHECK(rel_error(out[i].value(), f.ref.get("eval." + name)) <= tol.out);
      CHECK(rel_error(inf[i], f.ref.get("eval." + name)) <= tol.out);  // fused BN
    }
    CHECK(f.ref.has("eval.seg") == f.cfg.seg);
  }
  // Training mode: batch statistics, then gradients of L = sum_o sum(o * R_o).
  TrainModel tm(f.graph, f.weights, dt);
  auto out = tm.forward(ctx, nn::Var(x), true);
  nn::Var loss;
  for (size_t i = 0; i < out.size(); ++i) {
    const std::string name = f.graph.output_names[i];
    INFO(tag << " " << nn::dtype_name(dt) << " train " << name);
    CHECK(rel_error(out[i].value(), f.ref.get("train." + name)) <= tol.out);
    nn::Var term = nn::sum(ctx, nn::mul(ctx, out[i], nn::Var(R.get("R." + name).to(dt))));
    loss = loss.defined() ? nn::add(ctx, loss, term) : term;
  }
  ctx.backward(loss);
  int checked = 0;
  for (const auto& [name, v] : tm.parameters()) {
    if (!f.ref.has("grad." + name)) continue;
    INFO(tag << " " << nn::dtype_name(dt) << " grad." << name);
    REQUIRE(v.grad().defined());
    CHECK(rel_error(v.grad(), f.ref.get("grad." + name)) <= tol.grad);
    ++checked;
  }
  int buffers = 0;
  for (const auto& [name, t] : tm.buffers())
    if (f.ref.has("train.running." + name)) {
      INFO(tag << " train.running." << name);
      CHECK(rel_error(t, f.ref.get("train.running." + name)) <= tol.out);
      ++buffers;
    }
  CHECK(buffers > 0);
  // The fixture script leaves gradients out of a few variants to keep the files small.
  if (f.ref.metadata.at("has_grads") == "true") CHECK(checked == static_cast<int>(tm.parameters().size()));
  else CHECK(checked == 0);
}
}  // namespace

TEST_CASE("C++ model matches the PyTorch reference in float64: all 17 variants - outputs and gradients",
          "[model][torch]") {
  const nn::Tensor x = fixture_input();
  const nn::TensorFile R = nn::load_safetensors(kFixtures + "/model_R.safetensors");
  for (const std::string& tag : fixture_tags())
    DYNAMIC_SECTION(tag) { check_against_reference(tag, nn::DType::F64, {1e-6, 1e-5}, x, R); }
}

TEST_CASE("C++ model matches the PyTorch reference in float32 (default model)", "[model][torch]") {
  check_against_reference("sca1_ca1_seg1_dcn1_mod1", nn::DType::F32, {1e-4, 1e-3}, fixture_input(),
                          nn::load_safetensors(kFixtures + "/model_R.safetensors"));
}

TEST_CASE("aerolite-infer --dump-raw writes the PyTorch reference outputs", "[model][infer][cli]") {
  ModelFixture f = load_fixture("sca1_ca1_seg1_dcn1_mod1");
  const auto dir = std::filesystem::temp_directory_path() / "aerolite_dump_raw_test";
  std::filesystem::create_directories(dir);
  const std::string wpath = (dir / "w.safetensors").string(), xpath = (dir / "x.safetensors").string(),
                    opath = (dir / "out.safetensors").string();
  save_weights(wpath, f.graph, f.weights);
  nn::save_safetensors(xpath, {{"input", fixture_input()}});
  const std::string cmd = std::string(AEROLITE_INFER_BIN) + " --weights " + wpath + " --input-tensor " + xpath +
                          " --dump-raw " + opath + " --threads 2";
  REQUIRE(std::system(cmd.c_str()) == 0);
  nn::TensorFile out = nn::load_safetensors(opath);
  for (const char* name : {"det.0", "det.1", "det.2", "seg"}) {
    INFO(name);
    CHECK(rel_error(out.get(name), f.ref.get(std::string("eval.") + name)) <= 1e-4);
  }
  // A weights file for another variant is refused with the tensor named.
  ModelFixture g = load_fixture("sca0_ca1_seg1_dcn1_mod1");
  save_weights(wpath, g.graph, g.weights);
  const std::string bad = std::string(AEROLITE_INFER_BIN) + " --weights " + wpath + " --config " + kDefaultConfig +
                          " --input-tensor " + xpath + " --dump-raw " + opath + " 2>/dev/null";
  CHECK(std::system(bad.c_str()) != 0);
  std::filesystem::remove_all(dir);
}

TEST_CASE("parameter counts of every variant equal the PyTorch reference", "[model][torch]") {
  std::ifstream f(kFixtures + "/param_counts.json");
  REQUIRE(f);
  nlohmann::json j = nlohmann::json::parse(f);
  ModelConfig base = ModelConfig::load(kDefaultConfig);
  REQUIRE(j["variants"].size() == 24);
  for (auto& v : j["variants"]) {
    ModelConfig c = base;
    c.sca = v["sca"], c.ca = v["ca"], c.seg = v["seg"], c.dcn = v["dcn"], c.modulated = v["modulated"];
    INFO(c.variant_tag());
    CHECK(build_graph(c).trainable_parameters() == v["params"].get<int64_t>());
  }
}
