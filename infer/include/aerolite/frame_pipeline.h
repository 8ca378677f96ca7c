// One frame through the warning system: center crop to the model size (letterbox when smaller),
// inference, decoding + NMS, instance masks, Algorithm 1 and alert confirmation; plus the JSON line
// and the annotated frame. OpenCV-based (video/camera/stream I/O); the embedded build will use the
// decision code without this file.
#pragma once

#include <string>

#include <opencv2/core.hpp>

#include "aerolite/deviation.h"
#include "aerolite/infer_model.h"
#include "aerolite/postprocess.h"

namespace aerolite {

struct FrameResult {
  int64_t index = 0;
  double time_s = 0;
  std::vector<Detection> dets;
  FrameObservation obs;
  Decision decision;
  bool alert = false;         // an alert fires on this frame
  bool alert_active = false;
  double latency_ms = 0;
  int64_t dropped = 0;        // frames the capture skipped before this one (real-time sources)
  double scale = 1;           // crop pixels per model-input pixel (crop size / imgsz)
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
  void reset_alerts() { confirm_.reset(); }
  int imgsz() const { return imgsz_; }
  int crop() const { return crop_; }

 private:
  const InferModel& model_;
  NmsConfig nms_;
  DeviationConfig dc_;
  int imgsz_, crop_;
  nn::Context ctx_;
  AlertConfirmer confirm_;
};

cv::Mat center_crop_or_pad(const cv::Mat& bgr, int size);
// Boxes, polygons and the target in crop pixels (model-input pixels times r.scale).
std::string frame_json(const FrameResult& r, const std::vector<std::string>& names, const std::string& source);
// BGR overlay: masks, boxes, vision-center crosshair, target, state and d/l.
cv::Mat annotate(const FrameResult& r, const std::vector<std::string>& names);

}  // namespace aerolite
