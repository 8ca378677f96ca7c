// One frame through the warning system: center crop to the model size (letterbox when smaller),
// inference, decoding + NMS, instance masks, Algorithm 1 and alert confirmation; plus the JSON line
// and the annotated frame. OpenCV-based (video/camera/stream I/O): the crop, the resize and the
// drawing use OpenCV; everything from the model input on is FrameCore (frame_core.h), which the
// embedded build (no OpenCV) runs as is.
#pragma once

#include <string>

#include <opencv2/core.hpp>

#include "aerolite/frame_core.h"

namespace aerolite {

// FrameOutput (index, time_s, dets, obs, decision, alert, alert_active, latency_ms, dropped, scale,
// input_size) plus the OpenCV images. class_mask_planes is left empty: the masks are in class_masks.
struct FrameResult : FrameOutput {
  cv::Mat crop;               // RGB, model input (the center crop, resized to imgsz when they differ)
  std::vector<cv::Mat> class_masks;  // 8UC1 0/1 per class (seg head)
};

class FramePipeline {
 public:
  // crop: side of the center crop taken from each frame (the paper's 640); 0 = imgsz. When it
  // differs from imgsz the crop is resized to imgsz (INTER_AREA) before the model, e.g. to run a
  // model trained at 320 on the paper's 640 crop.
  FramePipeline(const InferModel& model, NmsConfig nms, DeviationConfig dc, int imgsz, int threads, int crop = 0);
  // frame_bgr: any size (OpenCV BGR). Center crop of crop x crop (padding 114 where smaller).
  FrameResult process(const cv::Mat& frame_bgr, int64_t index, double time_s);
  void reset_landing() { core_.reset_landing(); }
  int imgsz() const { return core_.imgsz(); }
  int crop() const { return core_.crop(); }

 private:
  FrameCore core_;
};

cv::Mat center_crop_or_pad(const cv::Mat& bgr, int size);
// What the model sees of a BGR frame: center crop (or pad) to crop_side, area resize to imgsz, RGB
// (imgsz x imgsz x 3, continuous; rgb_to_input makes it the model input).
cv::Mat model_input_rgb(const cv::Mat& frame_bgr, int crop_side, int imgsz);
// Boxes, polygons and the target in crop pixels (model-input pixels times r.scale).
std::string frame_json(const FrameResult& r, const std::vector<std::string>& names, const std::string& source);
// BGR overlay: masks, boxes, vision-center crosshair, target, state and d/l.
cv::Mat annotate(const FrameResult& r, const std::vector<std::string>& names);

}  // namespace aerolite
