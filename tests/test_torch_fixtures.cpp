// Forward and backward agreement with PyTorch 1.13 / torchvision 0.14 on committed fixtures
// (tests/reference/make_fixtures.py). Fixture inputs are float32; references were computed in
// float64 from those inputs. Our float32 results must match with
//   relative error = max|ours - ref| / max|ref| <= 1e-4        (forward and gradients)
// and our float64 results much tighter (1e-9), which separates real bugs from float32 rounding.
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>

#include "test_util.h"
#include <cmath>
#include <map>
#include <set>

#include "nn/ops.h"
#include "nn/optim.h"
#include "nn/safetensors.h"

using namespace nn;

namespace {

constexpr double kTolF32 = 1e-4;
constexpr double kTolF64 = 1e-9;

TensorFile fixture(const std::string& name) {
  return load_safetensors(std::string(AEROLITE_FIXTURE_DIR) + "/" + name + ".safetensors");
}
nlohmann::json params_of(const TensorFile& f) { return nlohmann::json::parse(f.metadata.at("params")); }

using testutil::rel_error;

#define CHECK_CLOSE(ours, ref, tol)                                   \
  do {                                                                \
    const double e_ = rel_error((ours), (ref));                       \
    INFO(#ours << " vs " << #ref << ": relative error " << e_);        \
    CHECK(e_ <= (tol));                                               \
  } while (0)

// Input from a fixture as a Var of dtype dt.
Var in(const TensorFile& f, const std::string& name, DType dt, bool grad = true) {
  return Var(f.get(name).to(dt).clone(), grad);
}
Tensor seed_of(const TensorFile& f, DType dt) { return f.get("grad_output").to(dt); }

std::array<int64_t, 2> pair(const nlohmann::json& j) { return {j[0].get<int64_t>(), j[1].get<int64_t>()}; }

const DType kDtypes[] = {DType::F32, DType::F64};
double tol(DType dt) { return dt == DType::F32 ? kTolF32 : kTolF64; }

}  // namespace

TEST_CASE("conv2d matches PyTorch", "[torch][conv2d]") {
  for (const char* name : {"conv2d_basic", "conv2d_strided_dilated_groups", "conv2d_1x1", "conv2d_stem", "conv2d_asym"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        auto j = params_of(f);
        Conv2dParams p;
        p.stride = pair(j["stride"]);
        p.padding = pair(j["padding"]);
        p.dilation = pair(j["dilation"]);
        p.groups = j["groups"];
        GradContext c(2);
        Var x = in(f, "input", dt), w = in(f, "weight", dt);
        Var b = f.has("bias") ? in(f, "bias", dt) : Var();
        Var y = conv2d(c, x, w, b, p);
        CHECK_CLOSE(y.value(), f.get("output"), tol(dt));
        c.backward(y, seed_of(f, dt));
        CHECK_CLOSE(x.grad(), f.get("grad_input"), tol(dt));
        CHECK_CLOSE(w.grad(), f.get("grad_weight"), tol(dt));
        if (b.defined()) CHECK_CLOSE(b.grad(), f.get("grad_bias"), tol(dt));
      }
    }
}

TEST_CASE("deform_conv2d matches torchvision", "[torch][deform_conv2d]") {
  for (const char* name :
       {"deform_conv2d_modulated", "deform_conv2d_unmodulated", "deform_conv2d_stride2", "deform_conv2d_dilated"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        auto j = params_of(f);
        DeformConv2dParams p;
        p.stride = pair(j["stride"]);
        p.padding = pair(j["padding"]);
        p.dilation = pair(j["dilation"]);
        const bool modulated = j["modulated"];
        REQUIRE(modulated == f.has("mask"));
        GradContext c(2);
        Var x = in(f, "input", dt), off = in(f, "offset", dt), w = in(f, "weight", dt), b = in(f, "bias", dt);
        Var m = modulated ? in(f, "mask", dt) : Var();
        Var y = deform_conv2d(c, x, off, m, w, b, p);
        CHECK_CLOSE(y.value(), f.get("output"), tol(dt));
        c.backward(y, seed_of(f, dt));
        CHECK_CLOSE(x.grad(), f.get("grad_input"), tol(dt));
        CHECK_CLOSE(off.grad(), f.get("grad_offset"), tol(dt));
        if (modulated) CHECK_CLOSE(m.grad(), f.get("grad_mask"), tol(dt));
        CHECK_CLOSE(w.grad(), f.get("grad_weight"), tol(dt));
        CHECK_CLOSE(b.grad(), f.get("grad_bias"), tol(dt));
      }
    }
}

TEST_CASE("batch_norm2d matches PyTorch in training and eval", "[torch][batch_norm2d]") {
  for (const char* name : {"batch_norm2d_train", "batch_norm2d_eval"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        auto j = params_of(f);
        BatchNormParams p;
        p.eps = j["eps"];
        p.momentum = j["momentum"];
        const bool training = j["training"];
        GradContext c(2);
        Var x = in(f, "input", dt), g = in(f, "weight", dt), b = in(f, "bias", dt);
        Tensor rm = f.get("running_mean_in").to(dt).clone(), rv = f.get("running_var_in").to(dt).clone();
        Var y = batch_norm2d(c, x, g, b, rm, rv, p, training);
        CHECK_CLOSE(y.value(), f.get("output"), tol(dt));
        CHECK_CLOSE(rm, f.get("running_mean_out"), tol(dt));
        CHECK_CLOSE(rv, f.get("running_var_out"), tol(dt));
        c.backward(y, seed_of(f, dt));
        CHECK_CLOSE(x.grad(), f.get("grad_input"), tol(dt));
        CHECK_CLOSE(g.grad(), f.get("grad_weight"), tol(dt));
        CHECK_CLOSE(b.grad(), f.get("grad_bias"), tol(dt));
      }
    }
}

TEST_CASE("max_pool2d matches PyTorch", "[torch][max_pool2d]") {
  for (const char* name : {"max_pool2d_sppf", "max_pool2d_k3s2"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        auto j = params_of(f);
        Pool2dParams p{pair(j["kernel"]), pair(j["stride"]), pair(j["padding"])};
        GradContext c(2);
        Var x = in(f, "input", dt);
        Var y = max_pool2d(c, x, p);
        CHECK_CLOSE(y.value(), f.get("output"), tol(dt));
        c.backward(y, seed_of(f, dt));
        CHECK_CLOSE(x.grad(), f.get("grad_input"), tol(dt));
      }
    }
}

TEST_CASE("upsample_nearest matches PyTorch", "[torch][upsample_nearest]") {
  for (const char* name : {"upsample_nearest2x", "upsample_nearest3x"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        GradContext c;
        Var x = in(f, "input", dt);
        Var y = upsample_nearest(c, x, params_of(f)["scale"].get<int64_t>());
        CHECK_CLOSE(y.value(), f.get("output"), tol(dt));
        c.backward(y, seed_of(f, dt));
        CHECK_CLOSE(x.grad(), f.get("grad_input"), tol(dt));
      }
    }
}

TEST_CASE("focal BCE and BCE with pos_weight match PyTorch", "[torch][focal_bce][bce_with_logits]") {
  for (const char* name : {"focal_bce_g15", "focal_bce_g20"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        auto j = params_of(f);
        GradContext c;
        Var x = in(f, "logits", dt);
        Var l = focal_bce(c, x, f.get("targets").to(dt), j["gamma"], j["alpha"], Reduction::Mean);
        CHECK_CLOSE(l.value(), f.get("loss"), tol(dt));
        c.backward(l);
        CHECK_CLOSE(x.grad(), f.get("grad_logits"), tol(dt));
      }
    }
  for (DType dt : kDtypes) {
    DYNAMIC_SECTION("bce_with_logits_pos_weight " << dtype_name(dt)) {
      TensorFile f = fixture("bce_with_logits_pos_weight");
      GradContext c;
      Var x = in(f, "logits", dt);
      Var l = bce_with_logits(c, x, f.get("targets").to(dt), f.get("weight").to(dt), f.get("pos_weight").to(dt),
                              Reduction::Mean);
      CHECK_CLOSE(l.value(), f.get("loss"), tol(dt));
      c.backward(l);
      CHECK_CLOSE(x.grad(), f.get("grad_logits"), tol(dt));
    }
  }
}

TEST_CASE("CIoU matches YOLOv5's bbox_iou", "[torch][ciou]") {
  for (const char* name : {"ciou", "ciou_full_alpha"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        GradContext c;
        Var a = in(f, "pred", dt), b = in(f, "target", dt);
        Var y = ciou(c, a, b, /*detach_alpha=*/std::string(name) == "ciou");
        CHECK_CLOSE(y.value(), f.get("ciou"), tol(dt));
        c.backward(y, seed_of(f, dt));
        CHECK_CLOSE(a.grad(), f.get("grad_pred"), tol(dt));
        CHECK_CLOSE(b.grad(), f.get("grad_target"), tol(dt));
      }
    }
}

TEST_CASE("Dice loss matches the reference", "[torch][dice_loss]") {
  for (const char* name : {"dice", "dice_predicted_only"})
    for (DType dt : kDtypes) {
      DYNAMIC_SECTION(name << " " << dtype_name(dt)) {
        TensorFile f = fixture(name);
        GradContext c;
        Var x = in(f, "logits", dt);
        Var l = dice_loss(c, x, f.get("targets").to(dt));
        CHECK_CLOSE(l.value(), f.get("loss"), tol(dt));
        c.backward(l);
        CHECK_CLOSE(x.grad(), f.get("grad_logits"), tol(dt));
      }
    }
}

namespace {
// The fixture's net: conv-bn-silu, conv(s2)-bn-silu, global average pool, linear; BCE loss.
struct SmallNet {
  std::map<std::string, Var> p;
  std::map<std::string, Tensor> buffers;
  SmallNet(const TensorFile& f, DType dt) {
    for (auto& [k, t] : f.tensors) {
      if (k.rfind("init.", 0) != 0) continue;
      const std::string n = k.substr(5);
      if (n.find("running_") != std::string::npos) buffers[n] = t.to(dt).clone();
      else p[n] = Var(t.to(dt).clone(), true);
    }
  }
  Var forward(Context& c, const Var& x) {
    Conv2dParams s1, s2;
    s1.padding = {1, 1};
    s2.stride = {2, 2};
    s2.padding = {1, 1};
    BatchNormParams bn{1e-3, 0.03};
    Var h = conv2d(c, x, p["conv1.weight"], Var(), s1);
    h = silu(c, batch_norm2d(c, h, p["bn1.weight"], p["bn1.bias"], buffers["bn1.running_mean"], buffers["bn1.running_var"], bn, true));
    h = conv2d(c, h, p["conv2.weight"], Var(), s2);
    h = silu(c, batch_norm2d(c, h, p["bn2.weight"], p["bn2.bias"], buffers["bn2.running_mean"], buffers["bn2.running_var"], bn, true));
    h = mean(c, h, {2, 3});
    return linear(c, h, p["fc.weight"], p["fc.bias"]);
  }
};

void run_e2e(const std::string& name, DType dt, double loss_tol, double weight_tol) {
  TensorFile f = fixture(name);
  auto j = params_of(f);
  SmallNet net(f, dt);
  std::unique_ptr<Optimizer> opt;
  if (j["optimizer"] == "Adam") {
    std::vector<Var> all;
    for (auto& [k, v] : net.p) all.push_back(v);
    opt = std::make_unique<Adam>(all, j["lr"].get<double>(), 0.9, 0.999, 1e-8, 0.0);
  } else {
    std::vector<ParamGroup> groups;
    for (auto& g : j["param_groups"]) {
      ParamGroup pg;
      pg.lr = j["lr"];
      pg.weight_decay = g["weight_decay"];
      for (auto& n : g["names"]) pg.params.push_back(net.p.at(n.get<std::string>()));
      groups.push_back(pg);
    }
    opt = std::make_unique<AdamW>(groups);
  }
  GradContext c(2);
  const Tensor x = f.get("x").to(dt), target = f.get("target").to(dt);
  const auto losses = f.get("losses").to_vector();
  for (size_t step = 0; step < losses.size(); ++step) {
    opt->zero_grad();
    Var loss = bce_with_logits(c, net.forward(c, Var(x)), target);
    INFO(name << " " << dtype_name(dt) << " step " << step << ": loss " << loss.item() << " vs PyTorch " << losses[step]);
    CHECK(std::abs(loss.item() - losses[step]) <= loss_tol * std::abs(losses[step]));
    c.backward(loss);
    opt->step();
  }
  for (auto& [n, v] : net.p) {
    INFO("final." << n);
    CHECK_CLOSE(v.value(), f.get("final." + n), weight_tol);
  }
  for (auto& [n, t] : net.buffers) {
    INFO("final." << n);
    CHECK_CLOSE(t, f.get("final." + n), weight_tol);
  }
}
}  // namespace

TEST_CASE("a small conv net trained with Adam follows PyTorch step for step", "[torch][e2e]") {
  // float64: the fixture stores float64 references, so agreement is to float64 rounding.
  SECTION("Adam float64") { run_e2e("e2e_adam", DType::F64, 1e-9, 1e-9); }
  SECTION("AdamW with two param groups float64") { run_e2e("e2e_adam_wd", DType::F64, 1e-9, 1e-9); }
  // float32: six Adam steps amplify rounding slightly; 1e-4 relative as for single ops.
  SECTION("Adam float32") { run_e2e("e2e_adam", DType::F32, 1e-4, 1e-4); }
}

// Every op of ops.def is either checked against PyTorch here or says why not. A new op added to
// ops.def without an entry fails this test (the gradient-check registry does the same for
// GRADCHECK cases): the place to decide whether it needs a fixture.
TEST_CASE("every op in ops.def has a PyTorch fixture or a stated reason", "[torch][registry]") {
  const std::string elementwise = "elementwise: float64 gradient check and the forward formulas in test_tensor";
  const std::string shape = "shape / view op: float64 gradient check and the layout tests in test_tensor";
  const std::map<std::string, std::string> coverage = {
      {"add", elementwise}, {"sub", elementwise}, {"mul", elementwise}, {"div", elementwise}, {"neg", elementwise},
      {"exp", elementwise}, {"log", elementwise}, {"pow", elementwise}, {"clamp", elementwise},
      {"atan", elementwise}, {"affine", elementwise}, {"sigmoid", elementwise},
      {"silu", "fixture: the e2e conv net (silu after batch_norm2d), and float32 vs float64 in test_tensor"},
      {"relu", elementwise},
      {"sum", "reduction: float64 gradient check, exact naive loops in test_tensor"},
      {"mean", "fixture: the e2e conv net (spatial mean), and exact naive loops in test_tensor"},
      {"max", "reduction: float64 gradient check, exact naive loops in test_tensor"},
      {"softmax", "reduction: float64 gradient check and forward values in test_tensor"},
      {"log_softmax", "reduction: float64 gradient check and forward values in test_tensor"},
      {"reshape", shape}, {"permute", shape}, {"slice", shape}, {"concat", shape}, {"index_select", shape},
      {"upsample_nearest", "fixture: upsample_nearest matches PyTorch"},
      {"max_pool2d", "fixture: max_pool2d matches PyTorch"},
      {"conv2d", "fixture: conv2d matches PyTorch"},
      {"deform_conv2d", "fixture: deform_conv2d matches torchvision"},
      {"batch_norm2d", "fixture: batch_norm2d matches PyTorch in training and eval"},
      {"batch_norm2d_silu", "bit-equal to batch_norm2d then silu (test_tensor), both checked against PyTorch"},
      {"linear", "fixture: the e2e conv net's classifier"},
      {"matmul", "float64 gradient check and forward values in test_tensor"},
      {"bce_with_logits", "fixture: focal BCE and BCE with pos_weight match PyTorch"},
      {"focal_bce", "fixture: focal BCE and BCE with pos_weight match PyTorch"},
      {"ciou", "fixture: CIoU matches YOLOv5's bbox_iou"},
      {"dice_loss", "fixture: Dice loss matches the reference"}};
  std::set<std::string> known;
  for (const auto& op : op_registry()) {
    known.insert(op.name);
    INFO("op " << op.name << " (" << op.description
               << ") is not in this test's coverage table: add its PyTorch fixture or the reason it has none");
    CHECK(coverage.count(op.name) == 1);
  }
  for (const auto& [name, why] : coverage) {
    INFO("the coverage table names " << name << ", which is not an op of ops.def");
    CHECK(known.count(name) == 1);
  }
}
