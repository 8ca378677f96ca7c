// Validation of a model on a COCO dataset: the metrics of SPEC / paper Table "Detection results".
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "aerolite/data/pipeline.h"
#include "aerolite/infer_model.h"
#include "aerolite/postprocess.h"
#include "aerolite/train/metrics.h"

namespace aerolite {

struct ValOptions {
  int batch = 8;
  float conf = 0.001f, iou = 0.6f;  // YOLOv5 val settings
  int max_images = 0;               // 0: all
  bool collect_predictions = false;  // COCO-format predictions for predictions.json
  int keep_images = 0;               // this many images kept with their predictions, for plots
};

struct ValImage {
  cv::Mat image;  // RGB sample
  std::vector<Detection> dets;
  std::vector<data::Box> labels;
  cv::Mat seg_prob;  // per-pixel max class probability is not kept; class masks instead:
  std::vector<cv::Mat> pred_masks;  // one 8UC1 0/1 mask per class (seg head), empty without it
};

struct ValResult {
  int images = 0, labels = 0;
  ApResult box;
  ApResult mask;   // from segmentation masks (instance = class mask cropped to the box); empty without seg
  bool has_mask = false;
  std::vector<double> class_iou;  // semantic IoU per class (seg head)
  double miou = 0;
  ConfusionMatrix confusion{1};
  std::vector<std::string> predictions_json;  // one COCO result object per entry (JSON text)
  std::vector<ValImage> kept;
  double seconds = 0;
  // YOLOv5 fitness: 0.1 * mAP50 + 0.9 * mAP50:95 (of the masks when the model segments).
  double fitness() const;
};

ValResult validate(nn::Context& ctx, const InferModel& model, const data::Pipeline& val, const ValOptions& opt,
                   const std::function<void(int done, int total)>& progress = {});

}  // namespace aerolite
