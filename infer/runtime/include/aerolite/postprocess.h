// Detection post-processing (SPEC section 1, YOLOv5 semantics): decode the three raw head maps,
// score = obj * cls, confidence threshold, class-aware NMS, max detections; instance masks as the
// class's mask probability cropped to the box.
#pragma once

#include <array>
#include <vector>

#include "aerolite/model_config.h"
#include "nn/tensor.h"

namespace aerolite {

struct Detection {
  float x1, y1, x2, y2;  // input pixels
  float score;           // obj * cls
  int cls;
  int image;             // index in the batch
};

struct NmsConfig {
  float conf = 0.25f;     // inference default; validation uses 0.001
  float iou = 0.45f;      // inference default; validation uses 0.6
  int max_det = 300;
  bool multi_label = false;  // one candidate per class above conf (YOLOv5 val) instead of the best class
  int max_candidates = 30000;
};

// det[i]: (B, 3*(5+nc), ny, nx) raw outputs of level i. Returns per-image detections, best first.
std::vector<std::vector<Detection>> postprocess(const std::vector<nn::Tensor>& det, const ModelConfig& cfg,
                                                const NmsConfig& nms);

float box_iou(const Detection& a, const Detection& b);

// Indices kept by greedy NMS over boxes sorted by descending score (boxes of different classes never
// suppress each other).
std::vector<int> nms(const std::vector<Detection>& sorted, float iou_threshold, int max_keep);

}  // namespace aerolite
