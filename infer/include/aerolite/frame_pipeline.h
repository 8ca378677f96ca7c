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
  cv::Mat crop;               // RGB, model input
  std::vector<cv::Mat> class_masks;  // 8UC1 0/1 per class (seg head)
};

class FramePipeline {
 public:
  FramePipeline(const InferModel& model, NmsConfig nms, DeviationConfig dc, int imgsz, int threads);
  // frame_bgr: any size (OpenCV BGR). Center crop of imgsz x imgsz (padding 114 where smaller).
  FrameResult process(const cv::Mat& frame_bgr, int64_t index, double time_s);

 private:
  const InferModel& model_;
  NmsConfig nms_;
  DeviationConfig dc_;
  int imgsz_;
  nn::Context ctx_;
  AlertConfirmer confirm_;
};

cv::Mat center_crop_or_pad(const cv::Mat& bgr, int size);
std::string frame_json(const FrameResult& r, const std::vector<std::string>& names, const std::string& source);
// BGR overlay: masks, boxes, vision-center crosshair, target, state and d/l.
cv::Mat annotate(const FrameResult& r, const std::vector<std::string>& names);

}  // namespace aerolite
