// Validation metrics as YOLOv5's val.py computes them: detections matched to labels at IoU
// thresholds 0.50:0.05:0.95, precision / recall / F1 at the confidence of maximum mean F1, AP by
// COCO-style 101-point interpolation, mAP50 and mAP50:95; the same for masks (mask IoU), and
// semantic per-class IoU / mIoU of the segmentation head.
#pragma once

#include <array>
#include <functional>
#include <string>
#include <vector>

namespace aerolite {

constexpr int kIouThresholds = 10;  // 0.50, 0.55, ..., 0.95
double iou_threshold(int k);

struct LabelBox {
  int cls;
  float x1, y1, x2, y2;
};
struct PredBox {
  int cls;
  float score;
  float x1, y1, x2, y2;
};

// For one image: correct[d][k] = detection d matches a label of its class at IoU >= threshold k,
// each label used at most once per threshold (YOLOv5 process_batch: each detection keeps its
// highest-IoU label, then each label keeps the lowest-index detection among those).
// iou(d, l) gives the IoU of detection d and label l (boxes or masks).
std::vector<std::array<bool, kIouThresholds>> match_predictions(
    const std::vector<int>& pred_cls, const std::vector<int>& label_cls,
    const std::function<double(size_t, size_t)>& iou);

struct ApResult {
  std::vector<int> classes;          // classes with labels, ascending
  std::vector<int> labels;           // per class, how many labels it has
  std::vector<double> p, r, f1;      // per class, at the best mean-F1 confidence
  std::vector<std::array<double, kIouThresholds>> ap;  // per class
  double mp = 0, mr = 0, mf1 = 0, map50 = 0, map = 0;  // means over classes
  // Precision-recall curve per class at IoU 0.5 (recall grid 0..1, 1000 points) for plots.
  std::vector<std::vector<double>> pr_curve;
};

// tp[i][k], conf[i], pred_cls[i] over all detections of the dataset; target_cls over all labels.
ApResult ap_per_class(const std::vector<std::array<bool, kIouThresholds>>& tp, const std::vector<double>& conf,
                      const std::vector<int>& pred_cls, const std::vector<int>& target_cls, int nc);

// Area under the precision envelope with 101-point interpolation (recall and precision in order
// of decreasing confidence).
double compute_ap(const std::vector<double>& recall, const std::vector<double>& precision);

// Accumulates semantic segmentation intersection / union per class (prediction: probability > 0.5).
class IouAccumulator {
 public:
  explicit IouAccumulator(int nc) : inter_(nc, 0), uni_(nc, 0) {}
  // pred_prob and target: (nc, H, W) row-major for one image.
  void add(const float* pred_prob, const float* target, int64_t hw);
  std::vector<double> iou() const;  // per class; NaN-free: a class absent in both counts as 1
  double miou() const;

 private:
  std::vector<double> inter_, uni_;
};

// YOLOv5 ConfusionMatrix (conf 0.25, IoU 0.45): (nc+1) x (nc+1), last row/column background.
class ConfusionMatrix {
 public:
  explicit ConfusionMatrix(int nc, double conf = 0.25, double iou = 0.45);
  void add(const std::vector<PredBox>& preds, const std::vector<LabelBox>& labels);
  const std::vector<std::vector<double>>& matrix() const { return m_; }  // [predicted][true]
  int nc() const { return nc_; }

 private:
  int nc_;
  double conf_, iou_;
  std::vector<std::vector<double>> m_;
};

double box_iou(const LabelBox& l, const PredBox& p);

}  // namespace aerolite
