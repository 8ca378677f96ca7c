// Optimisers, LR schedules, YOLOv5 warm-up, gradient accumulation and ModelEMA.
//
// Reference values come from tests/reference/make_optim_fixtures.py (PyTorch 1.13 torch.optim with
// foreach=False, YOLOv5's warm-up loop re-implemented with numpy, YOLOv5 ModelEMA with torch ops),
// stored in tests/reference/fixtures/optim_*.safetensors.
//
// Tolerances (stated once, used everywhere below):
//   float64: |got - want| <= 1e-12 * |want| + 1e-15
//   float32: |got - want| <= 2e-6 * |want| + 1e-7      (a few float ulps over 5 steps)
//   LR / momentum / schedule / EMA values: the same float64 tolerance.
// libnn mirrors torch's op sequence and its FMA use (see src/optim/optimizer.cpp), so on x86-64
// glibc every fixture comparison is in fact bit-exact; the tolerances only leave room for other
// libm implementations of pow / exp / cos.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include <unistd.h>

#include "nn/autograd.h"
#include "nn/ema.h"
#include "nn/optim.h"
#include "nn/safetensors.h"
#include "nn/schedule.h"

#ifndef AEROLITE_FIXTURE_DIR
#define AEROLITE_FIXTURE_DIR "/work/main/tests/reference/fixtures"
#endif

namespace {

constexpr double kRtol64 = 1e-12, kAtol64 = 1e-15;
constexpr double kRtol32 = 2e-6, kAtol32 = 1e-7;

std::string fixture(const std::string& name) { return std::string(AEROLITE_FIXTURE_DIR) + "/" + name; }

// Largest violation ratio |got - want| / (rtol*|want| + atol) over all elements (<= 1 passes).
double worst_ratio(const nn::Tensor& got, const nn::Tensor& want, double rtol, double atol) {
  REQUIRE(got.shape() == want.shape());
  const auto g = got.to_vector(), w = want.to_vector();
  double worst = 0;
  for (size_t i = 0; i < g.size(); ++i) {
    const double r = std::abs(g[i] - w[i]) / (rtol * std::abs(w[i]) + atol);
    if (!(r <= worst)) worst = std::isnan(r) ? INFINITY : r;
  }
  return worst;
}

bool close(double got, double want, double rtol = kRtol64, double atol = kAtol64) {
  return std::abs(got - want) <= rtol * std::abs(want) + atol;
}

double meta_num(const nn::TensorFile& f, const std::string& key) {
  auto it = f.metadata.find(key);
  if (it == f.metadata.end()) FAIL("fixture " << f.path << " has no metadata '" << key << "'");
  return std::stod(it->second);
}

bool meta_bool(const nn::TensorFile& f, const std::string& key) {
  auto it = f.metadata.find(key);
  if (it == f.metadata.end()) FAIL("fixture " << f.path << " has no metadata '" << key << "'");
  return it->second == "true";
}

std::vector<int> meta_ints(const nn::TensorFile& f, const std::string& key) {
  auto it = f.metadata.find(key);
  if (it == f.metadata.end()) FAIL("fixture " << f.path << " has no metadata '" << key << "'");
  std::vector<int> out;
  size_t pos = 0;
  const std::string& s = it->second;
  while (pos < s.size()) {
    size_t c = s.find(',', pos);
    if (c == std::string::npos) c = s.size();
    out.push_back(std::stoi(s.substr(pos, c - pos)));
    pos = c + 1;
  }
  return out;
}

// An optimiser fixture: parameters, groups (by metadata) and the reference trajectory.
struct OptCase {
  nn::TensorFile f;
  std::string type;
  int n_params = 0, n_steps = 0;
  std::vector<nn::Var> vars;

  explicit OptCase(const std::string& file) : f(nn::load_safetensors(fixture(file))) {
    type = f.metadata.at("optimizer");
    n_params = static_cast<int>(meta_num(f, "n_params"));
    n_steps = static_cast<int>(meta_num(f, "n_steps"));
    for (int i = 0; i < n_params; ++i)
      vars.emplace_back(f.get("param." + std::to_string(i)).clone(), true);
  }

  std::vector<nn::ParamGroup> groups() const {
    std::vector<nn::ParamGroup> gs;
    const int ng = static_cast<int>(meta_num(f, "n_groups"));
    for (int g = 0; g < ng; ++g) {
      const std::string p = "group" + std::to_string(g) + ".";
      nn::ParamGroup grp;
      for (int i : meta_ints(f, p + "params")) grp.params.push_back(vars[i]);
      grp.lr = meta_num(f, p + "lr");
      grp.weight_decay = meta_num(f, p + "weight_decay");
      grp.name = "g" + std::to_string(g);
      if (type == "SGD") {
        grp.momentum = meta_num(f, p + "momentum");
        grp.nesterov = meta_bool(f, p + "nesterov");
      } else {
        grp.beta1 = meta_num(f, p + "beta1");
        grp.beta2 = meta_num(f, p + "beta2");
        grp.eps = meta_num(f, p + "eps");
      }
      gs.push_back(std::move(grp));
    }
    return gs;
  }

  std::unique_ptr<nn::Optimizer> make() const {
    if (type == "SGD") return std::make_unique<nn::SGD>(groups());
    if (type == "Adam") return std::make_unique<nn::Adam>(groups());
    if (type == "AdamW") return std::make_unique<nn::AdamW>(groups());
    FAIL("unknown optimizer " << type);
    return nullptr;
  }

  // Feeds the grads of step k (absent ones left undefined).
  void set_grads(int k) {
    for (int i = 0; i < n_params; ++i) {
      const std::string name = "grad." + std::to_string(k) + "." + std::to_string(i);
      if (f.has(name)) vars[i].mutable_grad() = f.get(name).clone();
    }
  }

  // Runs steps [from, to) and checks each against the reference.
  void run(nn::Optimizer& opt, int from, int to, double rtol, double atol) {
    for (int k = from; k < to; ++k) {
      opt.zero_grad();
      set_grads(k);
      opt.step();
      for (int i = 0; i < n_params; ++i) {
        const std::string name = "after." + std::to_string(k) + "." + std::to_string(i);
        INFO(f.path << ": " << name);
        CHECK(worst_ratio(vars[i].value(), f.get(name), rtol, atol) <= 1.0);
      }
    }
  }
};

void check_against_torch(const std::string& file, double rtol, double atol) {
  OptCase c(file);
  auto opt = c.make();
  CHECK(std::string(opt->type_name()) == c.type);
  c.run(*opt, 0, c.n_steps, rtol, atol);
  CHECK(opt->step_count() == c.n_steps);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Optimisers against PyTorch

TEST_CASE("SGD matches torch.optim.SGD (momentum 0.9 - wd 1e-2 - float64)", "[optim]") {
  SECTION("nesterov off") { check_against_torch("optim_sgd.safetensors", kRtol64, kAtol64); }
  SECTION("nesterov on") { check_against_torch("optim_sgd_nesterov.safetensors", kRtol64, kAtol64); }
}

TEST_CASE("Adam matches torch.optim.Adam (betas 0.937/0.999 - L2 wd 5e-4 - float64)", "[optim]") {
  check_against_torch("optim_adam.safetensors", kRtol64, kAtol64);
}

TEST_CASE("AdamW matches torch.optim.AdamW (decoupled wd 0.05 - float64)", "[optim]") {
  check_against_torch("optim_adamw.safetensors", kRtol64, kAtol64);
}

TEST_CASE("float32 parameters match PyTorch float32 (SGD nesterov - Adam)", "[optim]") {
  SECTION("SGD") { check_against_torch("optim_sgd_f32.safetensors", kRtol32, kAtol32); }
  SECTION("Adam") { check_against_torch("optim_adam_f32.safetensors", kRtol32, kAtol32); }
}

TEST_CASE("two param groups with different lr and wd - params without grad are skipped", "[optim]") {
  // Fixture: group 0 = params {0, 2}, group 1 = param {1}; param 2 has no grad at steps 1 and 2,
  // so it must not move and (Adam) its step count lags behind param 0's.
  SECTION("SGD") { check_against_torch("optim_groups_sgd.safetensors", kRtol64, kAtol64); }
  SECTION("Adam") { check_against_torch("optim_groups_adam.safetensors", kRtol64, kAtol64); }
  SECTION("Adam per-parameter step counts in the state") {
    OptCase c("optim_groups_adam.safetensors");
    auto opt = c.make();
    c.run(*opt, 0, c.n_steps, kRtol64, kAtol64);
    auto sd = opt->state_dict();
    CHECK(sd.at("state.0.0.step").item() == 5);
    CHECK(sd.at("state.0.1.step").item() == 3);  // param 2 is index 1 of group 0
    CHECK(sd.at("state.1.0.step").item() == 5);
    CHECK(sd.at("step").item() == 5);
  }
}

TEST_CASE("optimizer basics: zero_grad - skipping - initial_lr - validation", "[optim]") {
  nn::Var a(nn::Tensor::from_data({3}, std::vector<double>{1, 2, 3}), true);
  nn::Var b(nn::Tensor::from_data({2}, std::vector<double>{4, 5}), true);
  nn::SGD opt({a, b}, 0.5, 0.9, 0.0, true);
  CHECK(opt.groups().size() == 1);
  CHECK(opt.groups()[0].initial_lr == 0.5);
  CHECK(opt.uses_momentum());

  a.mutable_grad() = nn::Tensor::full({3}, 1.0, nn::DType::F64);
  opt.step();  // b has no grad: skipped
  CHECK(b.value().to_vector() == std::vector<double>{4, 5});
  // nesterov first step: buf = g, d = g + 0.9 g = 1.9 ; p -= 0.5 * 1.9
  CHECK(close(a.value().at({0}), 1 - 0.5 * 1.9));
  CHECK(opt.state_dict().at("group.0.has_state").to_vector() == std::vector<double>{1, 0});

  opt.zero_grad();
  CHECK_FALSE(a.grad().defined());
  CHECK_FALSE(b.grad().defined());

  b.mutable_grad() = nn::Tensor::zeros({3}, nn::DType::F64);
  CHECK_THROWS_WITH(opt.step(), Catch::Contains("param 1") && Catch::Contains("does not match"));
  b.mutable_grad() = nn::Tensor::zeros({2}, nn::DType::F32);
  CHECK_THROWS_WITH(opt.step(), Catch::Contains("param 1"));

  CHECK_THROWS_WITH(nn::SGD({a}, 0.1, 0.0, 0.0, true), Catch::Contains("Nesterov"));
  CHECK_THROWS_WITH(nn::SGD({a}, -0.1), Catch::Contains("learning rate"));
  CHECK_THROWS_WITH(nn::Adam({a}, 0.1, 1.0), Catch::Contains("beta1"));
  CHECK_THROWS_WITH(nn::SGD({a, a}, 0.1), Catch::Contains("twice"));
  CHECK_THROWS_WITH(nn::SGD(std::vector<nn::ParamGroup>{}), Catch::Contains("empty"));
  CHECK_THROWS_WITH(nn::SGD({nn::Var()}, 0.1), Catch::Contains("undefined"));

  nn::ParamGroup extra;
  extra.params = {a};
  extra.lr = 0.1;
  CHECK_THROWS_WITH(opt.add_param_group(extra), Catch::Contains("already in group 0"));
}

TEST_CASE("non-contiguous parameter values are updated in place through the view", "[optim]") {
  // The same Adam update applied to a transposed view and to a contiguous copy.
  std::vector<double> v(6), g(6);
  for (int i = 0; i < 6; ++i) v[i] = 0.3 * i - 1, g[i] = 0.7 - 0.2 * i;
  nn::Tensor base = nn::Tensor::from_data({2, 3}, v);
  nn::Var strided(base.transpose(0, 1), true);  // [3,2] view of `base`
  nn::Var dense(base.transpose(0, 1).clone(), true);
  nn::Tensor grad = nn::Tensor::from_data({3, 2}, g);
  nn::Adam o1({strided}, 0.01), o2({dense}, 0.01);
  for (int k = 0; k < 3; ++k) {
    strided.mutable_grad() = grad;
    dense.mutable_grad() = grad.clone();
    o1.step();
    o2.step();
  }
  CHECK(strided.value().same_storage(base));
  CHECK(strided.value().to_vector() == dense.value().to_vector());
}

TEST_CASE("results do not depend on the thread count", "[optim]") {
  const int64_t n = 40000;  // above the OpenMP threshold
  std::vector<double> v(n), g(n);
  for (int64_t i = 0; i < n; ++i) v[i] = std::sin(0.001 * i), g[i] = std::cos(0.0007 * i);
  nn::Var p1(nn::Tensor::from_data({n}, v), true), p2(nn::Tensor::from_data({n}, v), true);
  nn::AdamW o1({p1}, 0.01), o2({p2}, 0.01);
  o2.set_threads(2);
  for (int k = 0; k < 3; ++k) {
    p1.mutable_grad() = nn::Tensor::from_data({n}, g);
    p2.mutable_grad() = nn::Tensor::from_data({n}, g);
    o1.step();
    o2.step();
  }
  CHECK(p1.value().to_vector() == p2.value().to_vector());
}

// ---------------------------------------------------------------------------------------------
// State dict

namespace {
// 2 steps, state_dict (optionally through a .safetensors file), fresh optimiser + params at the
// saved values, load, 3 more steps: must equal the uninterrupted reference run.
void resume_case(const std::string& file, bool through_file) {
  OptCase a(file);
  auto opt_a = a.make();
  a.run(*opt_a, 0, 2, kRtol64, kAtol64);
  std::map<std::string, nn::Tensor> sd = opt_a->state_dict();
  if (through_file) {
    const std::string path = "/tmp/aerolite_test_optim_state_" + std::to_string(::getpid()) + ".safetensors";
    nn::save_safetensors(path, sd);
    sd = nn::load_safetensors(path).tensors;
    std::remove(path.c_str());
  }
  OptCase b(file);
  for (int i = 0; i < b.n_params; ++i) b.vars[i].mutable_value().copy_from(a.vars[i].value());
  auto opt_b = b.make();
  // Perturb the hyperparameters: load_state_dict must restore them.
  for (auto& g : opt_b->groups()) g.lr *= 3, g.momentum = g.momentum ? 0.5 : 0.0, g.beta1 = 0.5;
  opt_b->load_state_dict(sd);
  CHECK(opt_b->step_count() == 2);
  b.run(*opt_b, 2, b.n_steps, kRtol64, kAtol64);
  a.run(*opt_a, 2, a.n_steps, kRtol64, kAtol64);
  for (int i = 0; i < a.n_params; ++i) CHECK(a.vars[i].value().to_vector() == b.vars[i].value().to_vector());
  // And the state itself round-trips exactly.
  auto sa = opt_a->state_dict(), sb = opt_b->state_dict();
  REQUIRE(sa.size() == sb.size());
  for (const auto& kv : sa) {
    INFO(kv.first);
    REQUIRE(sb.count(kv.first));
    CHECK(kv.second.to_vector() == sb.at(kv.first).to_vector());
  }
}
}  // namespace

TEST_CASE("optimizer state_dict round trip: resuming equals an uninterrupted run", "[optim]") {
  SECTION("SGD nesterov") { resume_case("optim_sgd_nesterov.safetensors", false); }
  SECTION("SGD, two groups, skipped grads") { resume_case("optim_groups_sgd.safetensors", false); }
  SECTION("Adam, two groups, skipped grads") { resume_case("optim_groups_adam.safetensors", false); }
  SECTION("AdamW through a safetensors file") { resume_case("optim_adamw.safetensors", true); }
}

TEST_CASE("optimizer load_state_dict: clear errors - nothing changed on failure", "[optim]") {
  OptCase c("optim_groups_adam.safetensors");
  auto opt = c.make();
  c.run(*opt, 0, 2, kRtol64, kAtol64);
  const auto sd = opt->state_dict();
  CHECK(sd.count("state.0.0.exp_avg"));
  CHECK(sd.count("state.0.0.exp_avg_sq"));
  CHECK(sd.count("state.1.0.step"));
  CHECK(sd.count("step"));

  auto missing = sd;
  missing.erase("state.0.1.exp_avg_sq");
  CHECK_THROWS_WITH(opt->load_state_dict(missing),
                    Catch::Contains("missing key 'state.0.1.exp_avg_sq'"));
  auto no_step = sd;
  no_step.erase("step");
  CHECK_THROWS_WITH(opt->load_state_dict(no_step), Catch::Contains("missing key 'step'"));

  auto bad_shape = sd;
  bad_shape["state.1.0.exp_avg"] = nn::Tensor::zeros({7}, nn::DType::F64);
  CHECK_THROWS_WITH(opt->load_state_dict(bad_shape), Catch::Contains("'state.1.0.exp_avg' has shape [7]"));

  auto bad_count = sd;
  bad_count["group.0.num_params"] = nn::Tensor::scalar(3, nn::DType::F64);
  CHECK_THROWS_WITH(opt->load_state_dict(bad_count), Catch::Contains("group.0.num_params"));

  auto extra_group = sd;
  extra_group["group.2.num_params"] = nn::Tensor::scalar(1, nn::DType::F64);
  CHECK_THROWS_WITH(opt->load_state_dict(extra_group), Catch::Contains("unexpected key 'group.2.num_params'"));

  // An SGD state does not load into Adam: its momentum buffers are not Adam keys.
  OptCase s("optim_groups_sgd.safetensors");
  auto sgd = s.make();
  s.run(*sgd, 0, 1, kRtol64, kAtol64);
  CHECK_THROWS_WITH(opt->load_state_dict(sgd->state_dict()), Catch::Contains("missing key 'state.0.0.exp_avg'"));

  // The failed loads left the optimiser as it was: it still continues the reference run.
  c.run(*opt, 2, c.n_steps, kRtol64, kAtol64);
}

// ---------------------------------------------------------------------------------------------
// Schedules and warm-up

TEST_CASE("LR lambdas: YOLOv5 one_cycle (cosine) and linear", "[optim]") {
  const int epochs = 10;
  const double lrf = 0.01;
  auto cos_lf = nn::lr::cosine(epochs, lrf);
  auto lin_lf = nn::lr::linear(epochs, lrf);
  // Hand-computed: cosine(0) = 1, cosine(E) = lrf, cosine(E/2) = (1 + lrf) / 2;
  // linear(e) = (1 - e/E)(1 - lrf) + lrf, e.g. linear(3) = 0.7 * 0.99 + 0.01 = 0.703.
  CHECK(cos_lf(0) == 1.0);
  CHECK(close(cos_lf(epochs), lrf));
  CHECK(close(cos_lf(5), 0.505));
  CHECK(close(cos_lf(2.5), ((1 - std::sqrt(0.5)) / 2) * (lrf - 1) + 1));
  CHECK(lin_lf(0) == 1.0);
  CHECK(close(lin_lf(epochs), lrf));
  CHECK(close(lin_lf(3), 0.703));

  const auto f = nn::load_safetensors(fixture("optim_warmup.safetensors"));
  const nn::Tensor& tab = f.get("schedules", {epochs + 1, 3});
  for (int e = 0; e <= epochs; ++e) {
    INFO("epoch " << e);
    CHECK(close(cos_lf(e), tab.at({e, 1})));
    CHECK(close(lin_lf(e), tab.at({e, 2})));
  }
  CHECK_THROWS_AS(nn::lr::cosine(0, 0.1), nn::Error);
}

TEST_CASE("np_interp - warm-up iterations and accumulate follow numpy / Python rounding", "[optim]") {
  CHECK(nn::np_interp(0, 0, 100, 0.1, 0.01) == 0.1);
  CHECK(nn::np_interp(100, 0, 100, 0.1, 0.01) == 0.01);
  CHECK(nn::np_interp(150, 0, 100, 0.1, 0.01) == 0.01);
  CHECK(nn::np_interp(-1, 0, 100, 0.1, 0.01) == 0.1);
  CHECK(nn::np_interp(25, 0, 100, 0.0, 4.0) == 1.0);

  const auto f = nn::load_safetensors(fixture("optim_warmup.safetensors"));
  const nn::Tensor& cases = f.get("nw_cases");
  const nn::Tensor& nws = f.get("nw_expected");
  for (int64_t i = 0; i < cases.size(0); ++i) {
    nn::WarmupConfig cfg;
    cfg.warmup_epochs = cases.at({i, 0});
    INFO("warmup_epochs " << cfg.warmup_epochs << " nb " << cases.at({i, 1}));
    CHECK(nn::warmup_iterations(cfg, static_cast<int64_t>(cases.at({i, 1}))) == nws.at({i}));
  }
  const nn::Tensor& acc = f.get("accumulate_cases");
  for (int64_t i = 0; i < acc.size(0); ++i) {
    INFO("nbs " << acc.at({i, 0}) << " batch " << acc.at({i, 1}));
    CHECK(nn::GradAccumulator::nominal_steps(int(acc.at({i, 0})), int(acc.at({i, 1}))) == acc.at({i, 2}));
  }
}

TEST_CASE("YOLOv5 warm-up: lr - momentum - accumulate and optimizer-step pattern per iteration", "[optim]") {
  const auto f = nn::load_safetensors(fixture("optim_warmup.safetensors"));
  const int epochs = int(meta_num(f, "epochs")), nb = int(meta_num(f, "nb")), bs = int(meta_num(f, "batch_size"));
  const int nbs = int(meta_num(f, "nbs")), run_epochs = int(meta_num(f, "run_epochs"));
  const double lrf = meta_num(f, "lrf");
  nn::WarmupConfig cfg;
  cfg.warmup_epochs = meta_num(f, "warmup_epochs");
  cfg.warmup_bias_lr = meta_num(f, "warmup_bias_lr");
  cfg.warmup_momentum = meta_num(f, "warmup_momentum");
  cfg.momentum = meta_num(f, "momentum");
  const nn::Tensor& want_lr = f.get("lr", {run_epochs * nb, 3});
  const nn::Tensor& want_m = f.get("momentum", {run_epochs * nb, 3});
  const nn::Tensor& want_acc = f.get("accumulate", {run_epochs * nb});
  const nn::Tensor& want_step = f.get("stepped", {run_epochs * nb});

  // Three SGD groups like YOLOv5's (biases first), with different initial lrs.
  const double init_lr[3] = {0.01, 0.02, 0.005};
  std::vector<nn::ParamGroup> gs(3);
  for (int j = 0; j < 3; ++j) {
    gs[j].params = {nn::Var(nn::Tensor::zeros({2}, nn::DType::F64), true)};
    gs[j].lr = init_lr[j];
    gs[j].momentum = cfg.momentum;
    gs[j].nesterov = true;
  }
  gs[0].is_bias_group = true;
  gs[0].name = "bias";
  nn::SGD opt(gs);
  auto lf = nn::lr::cosine(epochs, lrf);
  nn::LambdaLR sched(opt, lf);
  const int64_t nw = nn::warmup_iterations(cfg, nb);
  CHECK(nw == int64_t(meta_num(f, "nw")));
  nn::GradAccumulator acc(nn::GradAccumulator::nominal_steps(nbs, bs));
  CHECK(acc.accumulate_steps() == 4);

  int checked_warm = 0, checked_after = 0;
  for (int epoch = 0; epoch < run_epochs; ++epoch) {
    for (int i = 0; i < nb; ++i) {
      const int64_t ni = i + int64_t(nb) * epoch;
      const bool warm = nn::apply_warmup(opt, ni, nw, epoch, lf, cfg);
      CHECK(warm == (ni <= nw));
      if (warm) acc.set_accumulate_steps(nn::warmup_accumulate(ni, nw, nbs, bs));
      (warm ? checked_warm : checked_after)++;
      INFO("ni " << ni << " epoch " << epoch);
      for (int j = 0; j < 3; ++j) {
        CHECK(close(opt.groups()[j].lr, want_lr.at({ni, j})));
        CHECK(close(opt.groups()[j].momentum, want_m.at({ni, j})));
      }
      CHECK(acc.accumulate_steps() == want_acc.at({ni}));
      CHECK(acc.ready_after_backward() == (want_step.at({ni}) != 0));
    }
    sched.step();
  }
  CHECK(checked_warm == nw + 1);
  CHECK(checked_after > 0);
  CHECK(sched.last_epoch() == run_epochs);
  // Spot values by hand: ni = 0 -> bias lr 0.1, others 0, momentum 0.8; ni = nw -> initial_lr * lf(epoch).
  CHECK(want_lr.at({0, 0}) == 0.1);
  CHECK(want_lr.at({0, 1}) == 0.0);
  CHECK(want_m.at({0, 2}) == 0.8);
  CHECK(close(want_lr.at({nw, 1}), 0.02 * lf(double(nw / nb))));
}

TEST_CASE("warm-up with Adam leaves beta1 alone unless asked (YOLOv5 has no 'momentum' key)", "[optim]") {
  nn::Var w(nn::Tensor::zeros({2}, nn::DType::F64), true);
  nn::Adam opt({w}, 0.01, 0.937, 0.999);
  nn::WarmupConfig cfg;
  auto lf = nn::lr::linear(100, 0.1);
  CHECK(nn::apply_warmup(opt, 50, 100, 0, lf, cfg));
  CHECK(opt.groups()[0].beta1 == 0.937);
  CHECK(close(opt.groups()[0].lr, 0.005));  // interp(50, [0,100], [0, 0.01 * lf(0)])
  cfg.warmup_adam_beta1 = true;
  nn::apply_warmup(opt, 50, 100, 0, lf, cfg);
  CHECK(close(opt.groups()[0].beta1, 0.8685));
  CHECK_FALSE(nn::apply_warmup(opt, 101, 100, 0, lf, cfg));
  nn::set_epoch_lr(opt, lf, 50);
  CHECK(close(opt.groups()[0].lr, 0.01 * lf(50)));
}

TEST_CASE("GradAccumulator stepping pattern", "[optim]") {
  nn::GradAccumulator acc(4);
  std::string pattern;
  for (int i = 0; i < 12; ++i) pattern += acc.ready_after_backward() ? 'S' : '.';
  CHECK(pattern == "...S...S...S");
  CHECK(acc.backward_count() == 12);
  CHECK(acc.last_step_index() == 11);
  acc.set_accumulate_steps(2);
  pattern.clear();
  for (int i = 0; i < 5; ++i) pattern += acc.ready_after_backward() ? 'S' : '.';
  CHECK(pattern == ".S.S.");
  acc.reset();
  acc.set_accumulate_steps(1);
  CHECK(acc.ready_after_backward());
  CHECK(acc.ready_after_backward());
  CHECK(nn::GradAccumulator::nominal_steps(64, 16) == 4);
  CHECK(nn::GradAccumulator::nominal_steps(64, 128) == 1);
  CHECK_THROWS_AS(nn::GradAccumulator(0), nn::Error);

  // Grads are summed over micro-batches (Var::accumulate_grad / Tensor::add_), then one step:
  // equivalent to one SGD step with the summed gradient.
  nn::Var p(nn::Tensor::from_data({2}, std::vector<double>{1, 1}), true);
  nn::SGD opt({p}, 0.1);
  nn::GradAccumulator two(2);
  const double g[3] = {0.5, 0.25, 4.0};
  for (int k = 0; k < 3; ++k) {
    nn::Tensor gk = nn::Tensor::full({2}, g[k], nn::DType::F64);
    if (p.grad().defined())
      p.mutable_grad().add_(gk);
    else
      p.mutable_grad() = gk;
    if (two.ready_after_backward()) {
      opt.step();
      opt.zero_grad();
    }
  }
  CHECK(p.value().at({0}) == 1 - 0.1 * 0.75);
  CHECK(p.grad().at({0}) == 4.0);  // third micro-batch still pending
}

// ---------------------------------------------------------------------------------------------
// EMA

TEST_CASE("ModelEMA matches YOLOv5 ModelEMA.update (float64 weight - float32 buffer)", "[optim]") {
  const auto f = nn::load_safetensors(fixture("optim_ema.safetensors"));
  const int n = int(meta_num(f, "n_updates"));
  const char* names[2] = {"w", "bn.running_mean"};
  for (const char* tag : {"tau2000", "tau3"}) {
    INFO(tag);
    const double tau = meta_num(f, tag);
    nn::ModelEMA::NamedTensors model;
    for (const char* nm : names) model.emplace_back(nm, f.get(std::string(tag) + ".init." + nm).clone());
    nn::ModelEMA ema(model, 0.9999, tau);
    CHECK(ema.updates() == 0);
    CHECK(ema.get("bn.running_mean").dtype() == nn::DType::F32);
    for (int u = 0; u < n; ++u) {
      const std::string p = std::string(tag) + "." ;
      // current state in reverse order: update() matches by name
      nn::ModelEMA::NamedTensors cur;
      for (int k = 1; k >= 0; --k) cur.emplace_back(names[k], f.get(p + "cur." + std::to_string(u) + "." + names[k]));
      ema.update(cur);
      CHECK(ema.updates() == u + 1);
      CHECK(close(ema.decay_at(u + 1), f.get(p + "d." + std::to_string(u)).item()));
      CHECK(close(ema.decay_at(u + 1), 0.9999 * (1 - std::exp(-(u + 1) / tau))));
      CHECK(worst_ratio(ema.get("w"), f.get(p + "ema." + std::to_string(u) + ".w"), kRtol64, kAtol64) <= 1);
      CHECK(worst_ratio(ema.get("bn.running_mean"), f.get(p + "ema." + std::to_string(u) + ".bn.running_mean"),
                        kRtol32, kAtol32) <= 1);
    }
    // The model tensors given at construction were copied, not aliased.
    CHECK(model[0].second.to_vector() == f.get(std::string(tag) + ".init.w").to_vector());
  }
  // Hand check of the decay ramp with the defaults: d(1) = 0.9999 (1 - e^{-1/2000}) ~ 4.9988e-4.
  nn::ModelEMA e(nn::ModelEMA::NamedTensors{{"x", nn::Tensor::zeros({1}, nn::DType::F64)}});
  CHECK(e.decay() == 0.9999);
  CHECK(e.tau() == 2000);
  CHECK(close(e.decay_at(1), 0.9999 * -std::expm1(-1.0 / 2000), 1e-14));
  e.update(nn::ModelEMA::NamedTensors{{"x", nn::Tensor::full({1}, 2.0, nn::DType::F64)}});
  CHECK(close(e.get("x").item(), 2.0 * (1 - e.decay_at(1))));
}

TEST_CASE("ModelEMA state round trip and errors", "[optim]") {
  std::map<std::string, nn::Tensor> model{{"a", nn::Tensor::full({2, 2}, 1.0, nn::DType::F32)},
                                          {"b", nn::Tensor::full({3}, -1.0, nn::DType::F64)}};
  nn::ModelEMA e1(model, 0.9999, 5.0);
  auto cur = model;
  cur["a"] = nn::Tensor::full({2, 2}, 3.0, nn::DType::F32);
  cur["b"] = nn::Tensor::full({3}, 2.0, nn::DType::F64);
  e1.update(cur);
  e1.update(cur);
  const auto sd = e1.state_dict();
  CHECK(sd.at("updates").item() == 2);
  CHECK(sd.count("ema.a"));

  nn::ModelEMA e2(model, 0.9999, 5.0);
  e2.load_state_dict(sd);
  CHECK(e2.updates() == 2);
  e1.update(cur);
  e2.update(cur);
  CHECK(e1.get("a").to_vector() == e2.get("a").to_vector());
  CHECK(e1.get("b").to_vector() == e2.get("b").to_vector());

  auto missing = sd;
  missing.erase("ema.b");
  CHECK_THROWS_WITH(e2.load_state_dict(missing), Catch::Contains("missing key 'ema.b'"));
  missing = sd;
  missing.erase("updates");
  CHECK_THROWS_WITH(e2.load_state_dict(missing), Catch::Contains("missing key 'updates'"));
  auto bad = sd;
  bad["ema.a"] = nn::Tensor::zeros({4}, nn::DType::F32);
  CHECK_THROWS_WITH(e2.load_state_dict(bad), Catch::Contains("'ema.a'"));
  CHECK(e2.updates() == 3);  // unchanged by the failed loads

  auto wrong = cur;
  wrong.erase("b");
  CHECK_THROWS_WITH(e2.update(wrong), Catch::Contains("'b' is missing") || Catch::Contains("got 1 tensors"));
  wrong = cur;
  wrong["c"] = nn::Tensor::zeros({1});
  CHECK_THROWS_WITH(e2.update(wrong), Catch::Contains("'c'"));
  wrong = cur;
  wrong["a"] = nn::Tensor::zeros({4});
  CHECK_THROWS_WITH(e2.update(wrong), Catch::Contains("'a'"));
  CHECK(e2.updates() == 3);
}
