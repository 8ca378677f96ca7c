#include "aerolite/train/validator.h"

#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>
#include <map>

namespace aerolite {

double ValResult::fitness() const {
  const ApResult& a = has_mask ? mask : box;
  return 0.1 * a.map50 + 0.9 * a.map;
}

namespace {
float sigmoid(float x) { return x >= 0 ? 1.f / (1.f + std::exp(-x)) : std::exp(x) / (1.f + std::exp(x)); }

// Pixel IoU of two 0/1 masks restricted to their boxes' union.
double mask_iou(const cv::Mat& a, const cv::Mat& b) {
  const double inter = cv::countNonZero(a & b), uni = cv::countNonZero(a | b);
  return uni > 0 ? inter / uni : 0.0;
}

cv::Mat crop_to_box(const cv::Mat& m, float x1, float y1, float x2, float y2) {
  cv::Mat out = cv::Mat::zeros(m.size(), CV_8UC1);
  const cv::Rect r = cv::Rect(cv::Point(std::max(0, static_cast<int>(std::floor(x1))), std::max(0, static_cast<int>(std::floor(y1)))),
                              cv::Point(std::min(m.cols, static_cast<int>(std::ceil(x2))), std::min(m.rows, static_cast<int>(std::ceil(y2))))) &
                     cv::Rect(0, 0, m.cols, m.rows);
  if (r.area() > 0) m(r).copyTo(out(r));
  return out;
}
}  // namespace

ValResult validate(nn::Context& ctx, const InferModel& model, const data::Pipeline& val, const ValOptions& opt,
                   const std::function<void(int, int)>& progress) {
  const auto t0 = std::chrono::steady_clock::now();
  const ModelConfig& cfg = model.graph().config;
  const int nc = cfg.nc, S = val.config().imgsz;
  const bool seg = cfg.seg;
  int total = static_cast<int>(val.size());
  if (opt.max_images > 0) total = std::min(total, opt.max_images);
  ValResult R;
  // predictions.json is in the COCO results format: category ids of the annotation file, not the
  // model's class indices. A class without any instance in the split falls back to index + 1
  // (aerolite-synth's and UAVLandData's numbering).
  std::map<int, int64_t> category_of;
  for (const auto& im : val.dataset().images)
    for (const auto& in : im.instances) category_of.emplace(in.class_id, in.category_id);
  auto category_id = [&](int cls) {
    const auto it = category_of.find(cls);
    return it != category_of.end() ? it->second : static_cast<int64_t>(cls) + 1;
  };
  R.confusion = ConfusionMatrix(nc);
  R.has_mask = seg;
  IouAccumulator ious(nc);
  std::vector<std::array<bool, kIouThresholds>> tp_box, tp_mask;
  std::vector<double> conf;
  std::vector<int> pred_cls, target_cls;
  NmsConfig nms;
  nms.conf = opt.conf;
  nms.iou = opt.iou;
  nms.multi_label = true;
  for (int start = 0; start < total; start += opt.batch) {
    const int n = std::min(opt.batch, total - start);
    std::vector<data::Sample> samples;
    for (int i = 0; i < n; ++i) samples.push_back(val.val_sample(start + i));
    nn::Tensor x = nn::Tensor::empty({n, 3, S, S});
    for (int i = 0; i < n; ++i) {
      const cv::Mat& im = samples[i].image;
      float* p = x.data<float>() + static_cast<int64_t>(i) * 3 * S * S;
      for (int y = 0; y < S; ++y) {
        const uint8_t* row = im.ptr<uint8_t>(y);
        for (int xx = 0; xx < S; ++xx)
          for (int c = 0; c < 3; ++c) p[(static_cast<int64_t>(c) * S + y) * S + xx] = row[3 * xx + c] / 255.f;
      }
    }
    auto outs = model.run(ctx, x);
    auto dets = postprocess({outs[0], outs[1], outs[2]}, cfg, nms);
    for (int i = 0; i < n; ++i) {
      const data::Sample& s = samples[i];
      std::vector<cv::Mat> pred_masks;
      if (seg) {
        const float* lp = outs[3].data<float>() + static_cast<int64_t>(i) * nc * S * S;
        std::vector<float> prob(static_cast<size_t>(nc) * S * S), tgt(static_cast<size_t>(nc) * S * S);
        for (int c = 0; c < nc; ++c) {
          cv::Mat pm(S, S, CV_8UC1);
          for (int64_t k = 0; k < static_cast<int64_t>(S) * S; ++k) {
            prob[c * S * S + k] = sigmoid(lp[c * S * S + k]);
            pm.data[k] = prob[c * S * S + k] > 0.5f;
            tgt[c * S * S + k] = s.class_masks[c].data[k] ? 1.f : 0.f;
          }
          pred_masks.push_back(pm);
        }
        ious.add(prob.data(), tgt.data(), static_cast<int64_t>(S) * S);
      }
      std::vector<int> pc, lc;
      for (const auto& d : dets[i]) pc.push_back(d.cls);
      for (const auto& b : s.boxes) lc.push_back(b.class_id);
      auto tpb = match_predictions(pc, lc, [&](size_t d, size_t l) {
        const auto& a = dets[i][d];
        const auto& b = s.boxes[l];
        return box_iou(LabelBox{b.class_id, b.x1, b.y1, b.x2, b.y2}, PredBox{a.cls, a.score, a.x1, a.y1, a.x2, a.y2});
      });
      tp_box.insert(tp_box.end(), tpb.begin(), tpb.end());
      if (seg) {
        // Instance masks: the class's predicted mask cropped to the detection box (SPEC section 1);
        // ground truth: the class mask cropped to the label box.
        std::vector<cv::Mat> pm(dets[i].size()), lm(s.boxes.size());
        for (size_t d = 0; d < dets[i].size(); ++d) {
          const auto& a = dets[i][d];
          pm[d] = crop_to_box(pred_masks[a.cls], a.x1, a.y1, a.x2, a.y2);
        }
        for (size_t l = 0; l < s.boxes.size(); ++l) {
          const auto& b = s.boxes[l];
          lm[l] = crop_to_box(s.class_masks[b.class_id], b.x1, b.y1, b.x2, b.y2);
        }
        auto tpm = match_predictions(pc, lc, [&](size_t d, size_t l) {
          // Cheap reject: disjoint boxes have zero mask IoU.
          const auto& a = dets[i][d];
          const auto& b = s.boxes[l];
          if (a.x2 <= b.x1 || b.x2 <= a.x1 || a.y2 <= b.y1 || b.y2 <= a.y1) return 0.0;
          return mask_iou(pm[d], lm[l]);
        });
        tp_mask.insert(tp_mask.end(), tpm.begin(), tpm.end());
      }
      std::vector<PredBox> pb;
      std::vector<LabelBox> lb;
      for (const auto& d : dets[i]) {
        conf.push_back(d.score);
        pred_cls.push_back(d.cls);
        pb.push_back({d.cls, d.score, d.x1, d.y1, d.x2, d.y2});
        if (opt.collect_predictions) {
          nlohmann::json j = {{"image_id", s.image_id},
                              {"category_id", category_id(d.cls)},
                              {"bbox", {d.x1, d.y1, d.x2 - d.x1, d.y2 - d.y1}},
                              {"score", d.score}};
          R.predictions_json.push_back(j.dump());
        }
      }
      for (const auto& b : s.boxes) {
        target_cls.push_back(b.class_id);
        lb.push_back({b.class_id, b.x1, b.y1, b.x2, b.y2});
      }
      R.confusion.add(pb, lb);
      if (static_cast<int>(R.kept.size()) < opt.keep_images) {
        ValImage vi;
        vi.image = s.image.clone();
        for (const auto& d : dets[i])
          if (d.score >= 0.25f) vi.dets.push_back(d);
        vi.labels = s.boxes;
        vi.pred_masks = pred_masks;
        R.kept.push_back(std::move(vi));
      }
    }
    R.images += n;
    if (progress) progress(R.images, total);
  }
  R.labels = static_cast<int>(target_cls.size());
  R.box = ap_per_class(tp_box, conf, pred_cls, target_cls, nc);
  if (seg) {
    R.mask = ap_per_class(tp_mask, conf, pred_cls, target_cls, nc);
    R.class_iou = ious.iou();
    R.miou = ious.miou();
  }
  R.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return R;
}

}  // namespace aerolite
