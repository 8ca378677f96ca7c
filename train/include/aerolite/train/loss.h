// Training losses of AeroLite-MDNet (SPEC section 2): YOLOv5 detection loss with the SPEC's focal
// objectness/class terms, and the segmentation loss 0.5*Dice + 0.25*weighted BCE + 0.25*Focal.
#pragma once

#include <array>
#include <vector>

#include "aerolite/model_config.h"
#include "nn/ops.h"

namespace aerolite {

struct LossConfig {
  double box = 0.05, obj = 1.0, cls = 0.5;  // YOLOv5 gains before the 3/nl, nc/80, (imgsz/640)^2 scaling
  double anchor_t = 4.0;                    // anchor-target wh ratio limit
  double fl_gamma = 1.5, fl_alpha = 0.25;   // focal BCE for objectness and classes
  std::array<double, 3> balance{4.0, 1.0, 0.4};
  double lambda_seg = 1.0;
  double seg_dice = 0.5, seg_wbce = 0.25, seg_focal = 0.25;
  double seg_gamma = 2.0, seg_alpha = 0.25;
};

// Targets matched to one level (YOLOv5 build_targets output order).
struct LevelMatch {
  std::vector<int64_t> b, a, gj, gi;        // image, anchor, cell row, cell column
  std::vector<std::array<double, 4>> tbox;  // (x, y) offset from the cell corner, (w, h), grid units
  std::vector<int64_t> tcls;
  std::vector<std::array<double, 2>> anchor;  // grid units
};

// targets (M,6): image index, class, cx, cy, w, h normalised to [0,1]; grid[i] = (ny, nx).
std::array<LevelMatch, 3> build_targets(const nn::Tensor& targets, const ModelConfig& cfg,
                                        const std::array<std::array<int64_t, 2>, 3>& grid, double anchor_t);

struct DetectionLoss {
  nn::Var total;            // (lbox + lobj + lcls) * batch
  double box = 0, obj = 0, cls = 0;  // after gains, before * batch
  std::array<LevelMatch, 3> matches;
};
// p: the three raw head outputs (B, 3*(5+nc), ny, nx); imgsz: the training image size.
DetectionLoss detection_loss(nn::Context& ctx, const std::vector<nn::Var>& p, const nn::Tensor& targets,
                             const ModelConfig& cfg, int imgsz, const LossConfig& lc = {});

struct SegmentationLoss {
  nn::Var total;  // seg_dice*Dice + seg_wbce*wBCE + seg_focal*Focal
  double dice = 0, wbce = 0, focal = 0;
};
// logits (B,nc,H,W), masks (B,nc,H,W) 0/1.
SegmentationLoss segmentation_loss(nn::Context& ctx, const nn::Var& logits, const nn::Tensor& masks,
                                   const LossConfig& lc = {});

struct TotalLoss {
  nn::Var total;  // L_det + lambda_seg * L_seg * batch
  DetectionLoss det;
  SegmentationLoss seg;
};
// outputs: det.0..2[, seg] as the model returns them.
TotalLoss total_loss(nn::Context& ctx, const std::vector<nn::Var>& outputs, const nn::Tensor& targets,
                     const nn::Tensor& masks, const ModelConfig& cfg, int imgsz, const LossConfig& lc = {});

}  // namespace aerolite
