// Training losses against the PyTorch / YOLOv5 reference (tests/reference/make_loss_fixtures.py):
// target assignment (same cells, anchors, boxes, classes, same order), loss values and gradients.
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>

#include "test_util.h"
#include <cmath>
#include <cstring>

#include "aerolite/train/loss.h"
#include "nn/kernels.h"
#include "nn/safetensors.h"

using namespace aerolite;

namespace {
const std::string kFixtures = AEROLITE_FIXTURE_DIR;

using testutil::rel_error;

struct DetFixture {
  nn::TensorFile f;
  nlohmann::json params;
  ModelConfig cfg;
};
DetFixture det_fixture(const std::string& name) {
  DetFixture d{nn::load_safetensors(kFixtures + "/" + name + ".safetensors"), {}, {}};
  d.params = nlohmann::json::parse(d.f.metadata.at("params"));
  d.cfg.nc = d.params["nc"];
  d.cfg.names.assign(d.cfg.nc, "c");
  auto a = d.params["anchors"];
  for (int l = 0; l < 3; ++l)
    for (int k = 0; k < 6; ++k) d.cfg.anchors[l][k] = a[l].is_array() && a[l][0].is_array() ? a[l][k / 2][k % 2].get<double>() : a[l][k].get<double>();
  return d;
}
}  // namespace

TEST_CASE("detection loss: YOLOv5 target assignment - loss parts and gradients", "[loss][torch]") {
  for (const char* name : {"loss_det_basic", "loss_det_empty", "loss_det_nc1"})
    for (nn::DType dt : {nn::DType::F64, nn::DType::F32}) {
      DYNAMIC_SECTION(name << " " << nn::dtype_name(dt)) {
        DetFixture d = det_fixture(name);
        const double tol = dt == nn::DType::F64 ? 1e-10 : 1e-4, gtol = dt == nn::DType::F64 ? 1e-9 : 1e-3;
        nn::GradContext ctx(2);
        std::vector<nn::Var> p;
        for (int i = 0; i < 3; ++i) p.emplace_back(d.f.get("p." + std::to_string(i)).to(dt).clone(), true);
        const nn::Tensor targets = d.f.get("targets").to(dt);
        DetectionLoss L = detection_loss(ctx, p, targets.numel() ? targets : nn::Tensor::zeros({0, 6}, dt), d.cfg,
                                         d.params["imgsz"].get<int>());
        for (int i = 0; i < 3; ++i) {
          const std::string m = "match." + std::to_string(i) + ".";
          const LevelMatch& lm = L.matches[i];
          const auto b = d.f.get(m + "b").to_vector(), a = d.f.get(m + "a").to_vector(),
                     gj = d.f.get(m + "gj").to_vector(), gi = d.f.get(m + "gi").to_vector(),
                     tc = d.f.get(m + "tcls").to_vector(), tb = d.f.get(m + "tbox").to_vector(),
                     an = d.f.get(m + "anchor").to_vector();
          INFO("level " << i);
          REQUIRE(lm.b.size() == b.size());
          for (size_t k = 0; k < b.size(); ++k) {
            INFO("match " << k);
            CHECK(lm.b[k] == b[k]);
            CHECK(lm.a[k] == a[k]);
            CHECK(lm.gj[k] == gj[k]);
            CHECK(lm.gi[k] == gi[k]);
            CHECK(lm.tcls[k] == tc[k]);
            for (int j = 0; j < 4; ++j) CHECK(lm.tbox[k][j] == Approx(tb[4 * k + j]).epsilon(1e-6));
            CHECK(lm.anchor[k][0] == Approx(an[2 * k]).epsilon(1e-12));
            CHECK(lm.anchor[k][1] == Approx(an[2 * k + 1]).epsilon(1e-12));
          }
        }
        CHECK(rel_error(nn::Tensor::scalar(L.box, nn::DType::F64), d.f.get("loss.box")) <= tol);
        CHECK(rel_error(nn::Tensor::scalar(L.obj, nn::DType::F64), d.f.get("loss.obj")) <= tol);
        CHECK(rel_error(nn::Tensor::scalar(L.cls, nn::DType::F64), d.f.get("loss.cls")) <= tol);
        CHECK(rel_error(L.total.value(), d.f.get("loss.total")) <= tol);
        ctx.backward(L.total);
        for (int i = 0; i < 3; ++i) {
          INFO("grad.p." << i);
          REQUIRE(p[i].grad().defined());
          CHECK(rel_error(p[i].grad(), d.f.get("grad.p." + std::to_string(i))) <= gtol);
        }
      }
    }
}

TEST_CASE("segmentation loss: 0.5 Dice + 0.25 weighted BCE + 0.25 focal", "[loss][torch]") {
  for (const char* name : {"loss_seg_basic", "loss_seg_absent_class"})
    for (nn::DType dt : {nn::DType::F64, nn::DType::F32}) {
      DYNAMIC_SECTION(name << " " << nn::dtype_name(dt)) {
        nn::TensorFile f = nn::load_safetensors(kFixtures + "/" + std::string(name) + ".safetensors");
        const double tol = dt == nn::DType::F64 ? 1e-10 : 1e-4, gtol = dt == nn::DType::F64 ? 1e-9 : 1e-3;
        nn::GradContext ctx;
        nn::Var x(f.get("seg.logits").to(dt).clone(), true);
        SegmentationLoss L = segmentation_loss(ctx, x, f.get("seg.masks").to(dt));
        CHECK(rel_error(nn::Tensor::scalar(L.dice, nn::DType::F64), f.get("seg.dice")) <= tol);
        CHECK(rel_error(nn::Tensor::scalar(L.wbce, nn::DType::F64), f.get("seg.wbce")) <= tol);
        CHECK(rel_error(nn::Tensor::scalar(L.focal, nn::DType::F64), f.get("seg.focal")) <= tol);
        CHECK(rel_error(L.total.value(), f.get("seg.total")) <= tol);
        ctx.backward(L.total);
        CHECK(rel_error(x.grad(), f.get("grad.seg.logits")) <= gtol);
      }
    }
}

TEST_CASE("total loss = L_det + lambda_seg * L_seg * batch", "[loss]") {
  DetFixture d = det_fixture("loss_det_basic");
  nn::GradContext ctx;
  std::vector<nn::Var> outs;
  for (int i = 0; i < 3; ++i) outs.emplace_back(d.f.get("p." + std::to_string(i)).clone(), true);
  const int64_t B = outs[0].size(0), S = d.params["imgsz"];
  nn::Var seg(ctx.uniform({B, 3, S, S}, -3, 3, nn::DType::F64), true);
  outs.push_back(seg);
  nn::Tensor masks = ctx.uniform({B, 3, S, S}, 0, 1, nn::DType::F64);
  for (int64_t i = 0; i < masks.numel(); ++i) masks.data<double>()[i] = masks.data<double>()[i] > 0.7;
  LossConfig lc;
  lc.lambda_seg = 0.7;
  TotalLoss T = total_loss(ctx, outs, d.f.get("targets"), masks, d.cfg, static_cast<int>(S), lc);
  CHECK(T.total.item() == Approx(T.det.total.item() + 0.7 * T.seg.total.item() * B).epsilon(1e-12));
  CHECK(T.det.total.item() == Approx(d.f.get("loss.total").item()).epsilon(1e-10));
}

// The loss kernels split large inputs over threads (elementwise losses element by element, Dice
// plane by plane with the plane sums combined in order): values and gradients equal one thread's
// bit for bit, at a size above the threading threshold (8 x 3 x 128 x 128 = 393,216 elements;
// tiling::kElementwiseParallelMin is 262,144).
TEST_CASE("loss kernels give the same values on 1 and 2 threads", "[loss]") {
  nn::Context c1(1, 91), c2(2, 91);
  const nn::Tensor x = c1.uniform({8, 3, 128, 128}, -6, 6), t = c1.uniform({8, 3, 128, 128}, 0, 1);
  nn::Tensor hard = t.contiguous();
  for (int64_t i = 0; i < hard.numel(); ++i) hard.data<float>()[i] = hard.data<float>()[i] > 0.7f ? 1.0f : 0.0f;
  const nn::Tensor w = c1.uniform({8, 3, 128, 128}, 0.5, 2), gy = c1.uniform({8, 3, 128, 128}, -1, 1);
  auto same = [](const nn::Tensor& a, const nn::Tensor& b) {
    return a.shape() == b.shape() && std::memcmp(a.raw_data(), b.raw_data(), a.numel() * nn::dtype_size(a.dtype())) == 0;
  };
  namespace k = nn::kernels;
  for (double g : {1.5, 2.0, 0.7}) {
    INFO("gamma " << g);
    CHECK(same(k::focal_bce(c1, x, t, g, 0.25), k::focal_bce(c2, x, t, g, 0.25)));
    CHECK(same(k::focal_bce_backward(c1, x, t, g, 0.25, gy), k::focal_bce_backward(c2, x, t, g, 0.25, gy)));
  }
  CHECK(same(k::bce_with_logits(c1, x, t, w, nn::Tensor()), k::bce_with_logits(c2, x, t, w, nn::Tensor())));
  CHECK(same(k::bce_with_logits_backward(c1, x, t, w, nn::Tensor(), gy),
             k::bce_with_logits_backward(c2, x, t, w, nn::Tensor(), gy)));
  CHECK(same(k::dice_loss(c1, x, hard), k::dice_loss(c2, x, hard)));
  CHECK(same(k::dice_loss_backward(c1, x, hard, 0.7), k::dice_loss_backward(c2, x, hard, 0.7)));
  // and the focal loss is what its formula says at a few points (gamma 2 and 1.5 take no pow call)
  const nn::Tensor f2 = k::focal_bce(c2, x, t, 2.0, 0.25), f15 = k::focal_bce(c2, x, t, 1.5, 0.25);
  for (int64_t i : {int64_t(0), int64_t(777), x.numel() - 1}) {
    const double v = x.data<float>()[i], tt = t.data<float>()[i], p = 1 / (1 + std::exp(-v));
    const double bce = -(tt * std::log(p) + (1 - tt) * std::log(1 - p));
    const double q = 1 - (tt * p + (1 - tt) * (1 - p)), af = tt * 0.25 + (1 - tt) * 0.75;
    CHECK(f2.data<float>()[i] == Approx(bce * af * q * q).epsilon(1e-5));
    CHECK(f15.data<float>()[i] == Approx(bce * af * std::pow(q, 1.5)).epsilon(1e-5));
  }
}
