// AeroLite-MDNet model: config validation, tensor names and counts, executors agree, and the
// C++ model matches the PyTorch reference (tests/reference/aerolite_mdnet.py) on fixtures.
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>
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

double rel_error(const nn::Tensor& ours, const nn::Tensor& ref) {
  REQUIRE(ours.shape() == ref.shape());
  const auto a = ours.to_vector(), b = ref.to_vector();
  double num = 0, den = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    num = std::max(num, std::abs(a[i] - b[i]));
    den = std::max(den, std::abs(b[i]));
  }
  return num / std::max(den, 1e-30);
}

// Random weights that keep activations alive: non-trivial BN statistics and offsets.
Weights lively_weights(const Graph& g, nn::Context& ctx) {
  Weights w = init_weights(g, ctx);
  for (const ParamSpec& p : g.params()) {
    nn::Tensor& t = w[p.name];
    switch (p.role) {
      case ParamRole::BnWeight: t = ctx.uniform(p.shape, 0.5, 1.5); break;
      case ParamRole::BnBias: t = ctx.uniform(p.shape, -0.2, 0.2); break;
      case ParamRole::RunningMean: t = ctx.uniform(p.shape, -0.2, 0.2); break;
      case ParamRole::RunningVar: t = ctx.uniform(p.shape, 0.5, 1.5); break;
      case ParamRole::ConvWeight:
        if (p.name.find(".offset.") != std::string::npos) t = ctx.uniform(p.shape, -0.02, 0.02);
        else t = ctx.randn(p.shape, nn::DType::F32, std::sqrt(2.0 / (nn::shape_numel(p.shape) / p.shape[0])));
        break;
      default: break;
    }
  }
  return w;
}

ModelConfig small_config() {
  ModelConfig c;
  c.width_multiple = 0.0625;
  c.imgsz = 64;
  return c;
}

}  // namespace

TEST_CASE("default model: tensor names and shapes equal the tensors file, 7,881,847 parameters", "[model]") {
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
    InferModel fused(g, w), unfused(g, w, InferOptions{false});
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

TEST_CASE("save and load weights round trip, F16 storage included", "[model][weights]") {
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
