// One frame through the warning system without OpenCV: the part of the per-frame pipeline that
// the embedded build runs as is (docs/EMBEDDED.md).
//
//   RGB8 frame -> center_crop_or_pad_rgb (crop x crop, 114 padding) -> resize_area_rgb (to imgsz
//   when it differs) -> FrameCore::process: float tensor, InferModel::run, postprocess (YOLOv5
//   decode + NMS), sigmoid of the seg logits, observe_predictions, LandingMemory::decide
//   (Algorithm 1, with memory of the landing unless dc.rule is Paper), AlertConfirmer ->
//   FrameOutput -> frame_json (one JSON line).
//
// Plain buffers only (interleaved 8-bit, 3 channels, rows without padding). The OpenCV pipeline
// (frame_pipeline.h) crops and resizes with OpenCV and calls FrameCore::process, so both builds
// share the model, decoding, decision and JSON code. resize_area_rgb reproduces OpenCV 4.6's
// cv::resize(..., INTER_AREA) on 8-bit images bit for bit (tested against OpenCV), so the
// embedded build sees the same pixels as the OpenCV build for the same decoded frame.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "aerolite/deviation.h"
#include "aerolite/infer_model.h"
#include "aerolite/landing_memory.h"
#include "aerolite/postprocess.h"

namespace aerolite {

struct FrameOutput {
  int64_t index = 0;
  double time_s = 0;
  std::vector<Detection> dets;  // model-input pixels
  FrameObservation obs;
  Decision decision;
  bool alert = false;         // an alert fires on this frame
  bool alert_active = false;
  double latency_ms = 0;
  int64_t dropped = 0;        // frames the capture skipped before this one (real-time sources)
  double scale = 1;           // crop pixels per model-input pixel (crop size / imgsz)
  int input_size = 0;         // side of the model input (imgsz); the crop side is scale * input_size
  // Binary class masks (0/1), (nc, input_size, input_size), only when FrameCore::keep_class_masks
  // is on and the model has a segmentation head; otherwise empty.
  std::vector<uint8_t> class_mask_planes;
};

// size x size window centered on the frame (the same origin rule as the OpenCV pipeline:
// x0 = (width - size) / 2, y0 likewise, truncated); pixels outside the frame are `pad`.
// src: width x height x 3 interleaved. Returns size x size x 3.
std::vector<uint8_t> center_crop_or_pad_rgb(const uint8_t* src, int width, int height, int size, uint8_t pad = 114);

// Area-average resize of a 3-channel 8-bit image: the same arithmetic as OpenCV 4.6
// cv::resize(src, dst, {dst_w, dst_h}, 0, 0, cv::INTER_AREA) (integer factors: block means; 2x
// rounds half up like OpenCV's fast path; other factors: fractional-coverage weights in float;
// enlarging: OpenCV's INTER_AREA bilinear variant in 11-bit fixed point).
std::vector<uint8_t> resize_area_rgb(const uint8_t* src, int src_w, int src_h, int dst_w, int dst_h);
// rgb: S x S x 3 interleaved RGB8 -> the model input (1,3,S,S) float32 in [0,1] (value / 255).
nn::Tensor rgb_to_input(const uint8_t* rgb, int S);

class FrameCore {
 public:
  // crop: side of the center crop taken from each frame by process_frame (0 = imgsz); the crop is
  // resized to imgsz (resize_area_rgb) when they differ. threads: kernel threads.
  FrameCore(const InferModel& model, NmsConfig nms, DeviationConfig dc, int imgsz, int threads, int crop = 0);

  // rgb: imgsz x imgsz x 3 interleaved RGB8, the model input. Latency is measured from the call.
  FrameOutput process(const uint8_t* rgb, int64_t index, double time_s);
  // A whole frame (any size, RGB8 interleaved): center crop to crop(), resize to imgsz(), process.
  // Latency includes the crop and the resize.
  FrameOutput process_frame(const uint8_t* rgb, int width, int height, int64_t index, double time_s);

  void set_keep_class_masks(bool on) { keep_masks_ = on; }
  // A new landing: forgets the target (LandingMemory) and the alert state.
  void reset_landing() {
    memory_.reset();
    confirm_.reset();
  }
  int imgsz() const { return imgsz_; }
  int crop() const { return crop_; }

 private:
  const InferModel& model_;
  NmsConfig nms_;
  DeviationConfig dc_;
  int imgsz_, crop_;
  nn::Context ctx_;
  LandingMemory memory_;  // dc.rule Paper: decide() as is
  AlertConfirmer confirm_;
  bool keep_masks_ = false;
};

// The frame's JSON line. Boxes, polygons and the target in crop pixels (model-input pixels times
// r.scale); "crop" is round(r.scale * r.input_size).
std::string frame_json(const FrameOutput& r, const std::vector<std::string>& names, const std::string& source);

}  // namespace aerolite
