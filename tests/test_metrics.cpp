// Validation metrics against a numpy port of YOLOv5 v7.0 (tests/reference/make_metric_fixtures.py):
// detection matching, AP / P / R / F1 / mAP, compute_ap and the confusion matrix.
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>
#include <algorithm>
#include <fstream>

#include "aerolite/train/metrics.h"

using namespace aerolite;

namespace {
nlohmann::json fixture() {
  std::ifstream f(std::string(AEROLITE_FIXTURE_DIR) + "/metrics_cases.json");
  REQUIRE(f);
  return nlohmann::json::parse(f);
}
}  // namespace

TEST_CASE("compute_ap equals YOLOv5's 101-point interpolation", "[metrics]") {
  const nlohmann::json fx = fixture();
  for (auto& c : fx["compute_ap"]) {
    INFO(c.dump());
    CHECK(compute_ap(c["recall"].get<std::vector<double>>(), c["precision"].get<std::vector<double>>()) ==
          Approx(c["ap"].get<double>()).margin(1e-12));
  }
}

TEST_CASE("matching - AP - P/R/F1 and confusion matrix equal YOLOv5's on every case", "[metrics]") {
  const nlohmann::json fx = fixture();
  for (auto& cs : fx["cases"]) {
    DYNAMIC_SECTION(cs["name"].get<std::string>()) {
      const int nc = cs["nc"];
      std::vector<std::array<bool, kIouThresholds>> tp;
      std::vector<double> conf;
      std::vector<int> pred_cls, target_cls;
      ConfusionMatrix cm(nc);
      int image = 0;
      for (auto& im : cs["images"]) {
        std::vector<PredBox> preds;
        std::vector<LabelBox> labels;
        for (auto& p : im["preds"]) preds.push_back({p[0].get<int>(), p[1], p[2], p[3], p[4], p[5]});
        for (auto& l : im["labels"]) labels.push_back({l[0].get<int>(), l[1], l[2], l[3], l[4]});
        std::vector<int> pc, lc;
        for (auto& p : preds) pc.push_back(p.cls);
        for (auto& l : labels) lc.push_back(l.cls);
        auto correct = match_predictions(pc, lc, [&](size_t d, size_t l) { return box_iou(labels[l], preds[d]); });
        REQUIRE(correct.size() == im["correct"].size());
        for (size_t d = 0; d < correct.size(); ++d)
          for (int k = 0; k < kIouThresholds; ++k) {
            INFO("image " << image << " pred " << d << " threshold " << k);
            CHECK(correct[d][k] == im["correct"][d][k].get<bool>());
          }
        tp.insert(tp.end(), correct.begin(), correct.end());
        for (auto& p : preds) conf.push_back(p.score), pred_cls.push_back(p.cls);
        for (auto& l : labels) target_cls.push_back(l.cls);
        cm.add(preds, labels);
        ++image;
      }
      ApResult r = ap_per_class(tp, conf, pred_cls, target_cls, nc);
      const auto& ref = cs["ap"];
      REQUIRE(r.classes == ref["classes"].get<std::vector<int>>());
      REQUIRE(r.labels.size() == r.classes.size());
      for (size_t c = 0; c < r.classes.size(); ++c) {
        INFO("class " << r.classes[c]);
        CHECK(r.labels[c] == std::count(target_cls.begin(), target_cls.end(), r.classes[c]));
        CHECK(r.p[c] == Approx(ref["p"][c].get<double>()).margin(1e-12));
        CHECK(r.r[c] == Approx(ref["r"][c].get<double>()).margin(1e-12));
        CHECK(r.f1[c] == Approx(ref["f1"][c].get<double>()).margin(1e-12));
        for (int k = 0; k < kIouThresholds; ++k) CHECK(r.ap[c][k] == Approx(ref["ap"][c][k].get<double>()).margin(1e-12));
      }
      CHECK(r.mp == Approx(ref["mp"].get<double>()).margin(1e-12));
      CHECK(r.mr == Approx(ref["mr"].get<double>()).margin(1e-12));
      CHECK(r.mf1 == Approx(ref["mf1"].get<double>()).margin(1e-12));
      CHECK(r.map50 == Approx(ref["map50"].get<double>()).margin(1e-12));
      CHECK(r.map == Approx(ref["map"].get<double>()).margin(1e-12));
      const auto& m = cm.matrix();
      for (int p = 0; p <= nc; ++p)
        for (int t = 0; t <= nc; ++t) {
          INFO("confusion[" << p << "][" << t << "]");
          CHECK(m[p][t] == cs["confusion"][p][t].get<double>());
        }
    }
  }
}

TEST_CASE("semantic IoU accumulates intersection and union per class", "[metrics]") {
  IouAccumulator acc(2);
  // 2 classes, 4 pixels: class 0 pred {1,1,0,0} target {1,0,0,0}; class 1 pred {0,0,0,0} target {0,0,0,0}.
  const float pred[8] = {0.9f, 0.7f, 0.2f, 0.1f, 0.1f, 0.1f, 0.1f, 0.1f};
  const float tgt[8] = {1, 0, 0, 0, 0, 0, 0, 0};
  acc.add(pred, tgt, 4);
  auto iou = acc.iou();
  CHECK(iou[0] == Approx(0.5));
  CHECK(iou[1] == 1.0);  // absent in both: not an error
  CHECK(acc.miou() == Approx(0.75));
}
