#include "aerolite/frame_pipeline.h"

#include <chrono>
#include <cmath>
#include <cstring>

#include <opencv2/imgproc.hpp>

namespace aerolite {

cv::Mat center_crop_or_pad(const cv::Mat& bgr, int size) {
  cv::Mat out(size, size, CV_8UC3, cv::Scalar(114, 114, 114));
  // The part of the frame that falls inside a size x size window centered on the frame.
  const int x0 = (bgr.cols - size) / 2, y0 = (bgr.rows - size) / 2;
  const cv::Rect src = cv::Rect(x0, y0, size, size) & cv::Rect(0, 0, bgr.cols, bgr.rows);
  bgr(src).copyTo(out(cv::Rect(src.x - x0, src.y - y0, src.width, src.height)));
  return out;
}

cv::Mat model_input_rgb(const cv::Mat& frame_bgr, int crop_side, int imgsz) {
  cv::Mat crop = center_crop_or_pad(frame_bgr, crop_side);
  if (crop_side != imgsz) cv::resize(crop, crop, cv::Size(imgsz, imgsz), 0, 0, cv::INTER_AREA);
  cv::Mat rgb;
  cv::cvtColor(crop, rgb, cv::COLOR_BGR2RGB);  // a new, continuous S x S x 3 image
  return rgb;
}

FramePipeline::FramePipeline(const InferModel& model, NmsConfig nms, DeviationConfig dc, int imgsz, int threads, int crop)
    : core_(model, nms, dc, imgsz, threads, crop) {
  core_.set_keep_class_masks(true);
}

FrameResult FramePipeline::process(const cv::Mat& frame_bgr, int64_t index, double time_s) {
  const auto t0 = std::chrono::steady_clock::now();
  const int S = core_.imgsz(), C = core_.crop();
  FrameResult r;
  r.crop = model_input_rgb(frame_bgr, C, S);
  static_cast<FrameOutput&>(r) = core_.process(r.crop.data, index, time_s);
  const size_t plane = static_cast<size_t>(S) * S;
  for (size_t c = 0; c < r.class_mask_planes.size() / plane; ++c) {
    cv::Mat m(S, S, CV_8UC1);
    std::memcpy(m.data, r.class_mask_planes.data() + c * plane, plane);
    r.class_masks.push_back(m);
  }
  r.class_mask_planes = {};
  r.latency_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

std::string frame_json(const FrameResult& r, const std::vector<std::string>& names, const std::string& source) {
  // "crop" is derived from the crop image, as before (it equals input_size for pipeline results).
  if (r.crop.cols == r.input_size) return frame_json(static_cast<const FrameOutput&>(r), names, source);
  FrameOutput o = r;
  o.input_size = r.crop.cols;
  return frame_json(o, names, source);
}

cv::Mat annotate(const FrameResult& r, const std::vector<std::string>& names) {
  cv::Mat img;
  cv::cvtColor(r.crop, img, cv::COLOR_RGB2BGR);
  const cv::Scalar colors[3] = {{0, 140, 255}, {255, 255, 0}, {80, 200, 80}};  // nest, qrcode, house (BGR)
  for (size_t c = 0; c < r.class_masks.size(); ++c) {
    cv::Mat tint(img.size(), CV_8UC3, colors[c % 3]), blended;
    cv::addWeighted(img, 0.55, tint, 0.45, 0, blended);
    blended.copyTo(img, r.class_masks[c]);
  }
  for (const auto& d : r.dets) {
    const cv::Scalar col = colors[d.cls % 3];
    cv::rectangle(img, cv::Point(d.x1, d.y1), cv::Point(d.x2, d.y2), col, 2, cv::LINE_AA);
    char t[64];
    std::snprintf(t, sizeof t, "%s %.2f", d.cls < static_cast<int>(names.size()) ? names[d.cls].c_str() : "?", d.score);
    cv::putText(img, t, cv::Point(d.x1 + 2, std::max(14.f, d.y1 - 4)), cv::FONT_HERSHEY_SIMPLEX, 0.5, col, 1, cv::LINE_AA);
  }
  const cv::Point c(img.cols / 2, img.rows / 2);
  cv::line(img, c - cv::Point(20, 0), c + cv::Point(20, 0), {255, 255, 255}, 2);
  cv::line(img, c - cv::Point(0, 20), c + cv::Point(0, 20), {255, 255, 255}, 2);
  if (has_ratio(r.decision)) {
    const cv::Point t(static_cast<int>(r.decision.target[0]), static_cast<int>(r.decision.target[1]));
    cv::circle(img, t, 6, {0, 0, 255}, 2, cv::LINE_AA);
    cv::line(img, c, t, {0, 0, 255}, 1, cv::LINE_AA);
  }
  const cv::Scalar state = r.decision.deviating ? cv::Scalar(0, 0, 255) : cv::Scalar(0, 200, 0);
  char s[128];
  const Decision::Case rule = r.decision.rule;
  if (has_ratio(r.decision))
    std::snprintf(s, sizeof s, "%s  d/l %.2f%s%s", r.decision.deviating ? "DEVIATING" : "ON TARGET", r.decision.ratio,
                  rule == Decision::Case::Coasting ? " (coasting)" : "", r.alert_active ? "  ALERT" : "");
  else
    std::snprintf(s, sizeof s, "%s (%s)%s", r.decision.deviating ? "DEVIATING" : "ON TARGET",
                  rule == Decision::Case::HousesOnly ? "houses only" : rule == Decision::Case::TargetLost ? "target lost" : "nothing found",
                  r.alert_active ? "  ALERT" : "");
  cv::rectangle(img, cv::Rect(0, 0, img.cols, 28), {0, 0, 0}, cv::FILLED);
  cv::putText(img, s, {8, 20}, cv::FONT_HERSHEY_SIMPLEX, 0.6, state, 2, cv::LINE_AA);
  return img;
}

}  // namespace aerolite
