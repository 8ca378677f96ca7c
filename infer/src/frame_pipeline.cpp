#include "aerolite/frame_pipeline.h"

#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>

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

FramePipeline::FramePipeline(const InferModel& model, NmsConfig nms, DeviationConfig dc, int imgsz, int threads, int crop)
    : model_(model), nms_(nms), dc_(dc), imgsz_(imgsz), crop_(crop > 0 ? crop : imgsz), ctx_(threads),
      confirm_(dc.confirm_frames) {}

FrameResult FramePipeline::process(const cv::Mat& frame_bgr, int64_t index, double time_s) {
  const auto t0 = std::chrono::steady_clock::now();
  FrameResult r;
  r.index = index;
  r.time_s = time_s;
  cv::Mat crop = center_crop_or_pad(frame_bgr, crop_);
  if (crop_ != imgsz_) cv::resize(crop, crop, cv::Size(imgsz_, imgsz_), 0, 0, cv::INTER_AREA);
  r.scale = static_cast<double>(crop_) / imgsz_;
  cv::cvtColor(crop, r.crop, cv::COLOR_BGR2RGB);
  const int S = imgsz_;
  nn::Tensor x = nn::Tensor::empty({1, 3, S, S});
  float* px = x.data<float>();
  for (int y = 0; y < S; ++y) {
    const uint8_t* row = r.crop.ptr<uint8_t>(y);
    for (int xx = 0; xx < S; ++xx)
      for (int c = 0; c < 3; ++c) px[(static_cast<int64_t>(c) * S + y) * S + xx] = row[3 * xx + c] / 255.f;
  }
  auto outs = model_.run(ctx_, x);
  r.dets = postprocess({outs[0], outs[1], outs[2]}, model_.graph().config, nms_)[0];
  const int nc = model_.graph().config.nc;
  std::vector<float> prob;
  if (outs.size() > 3) {
    const float* lp = outs[3].data<float>();
    prob.resize(static_cast<size_t>(nc) * S * S);
    for (size_t k = 0; k < prob.size(); ++k) prob[k] = 1.f / (1.f + std::exp(-lp[k]));
    for (int c = 0; c < nc; ++c) {
      cv::Mat m(S, S, CV_8UC1);
      for (int64_t k = 0; k < static_cast<int64_t>(S) * S; ++k) m.data[k] = prob[c * S * S + k] > 0.5f;
      r.class_masks.push_back(m);
    }
  }
  r.obs = observe_predictions(r.dets, S, S, prob.empty() ? nullptr : prob.data(), nc);
  r.decision = decide(r.obs, dc_);
  r.alert = confirm_.update(r.decision.deviating);
  r.alert_active = confirm_.alert_active();
  r.latency_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

std::string frame_json(const FrameResult& r, const std::vector<std::string>& names, const std::string& source) {
  const double s = r.scale;
  auto px = [s](double v) { return std::round(v * s * 100) / 100; };
  nlohmann::json dets = nlohmann::json::array();
  for (size_t i = 0; i < r.dets.size(); ++i) {
    const Detection& d = r.dets[i];
    nlohmann::json o = {{"class", d.cls < static_cast<int>(names.size()) ? names[d.cls] : std::to_string(d.cls)},
                        {"score", std::round(d.score * 1e4) / 1e4},
                        {"box", {px(d.x1), px(d.y1), px(d.x2), px(d.y2)}}};
    nlohmann::json poly = nlohmann::json::array();
    if (i < r.obs.objects.size())
      for (const auto& p : r.obs.objects[i].mask_polygon) poly.push_back({px(p[0]), px(p[1])});
    o["mask_polygon"] = poly;
    dets.push_back(o);
  }
  const Decision& d = r.decision;
  const char* rule = d.rule == Decision::Case::NestOrQr ? "nest_or_qr" : d.rule == Decision::Case::HousesOnly ? "houses_only" : "nothing";
  nlohmann::json j = {{"type", "frame"},
                      {"source", source},
                      {"frame", r.index},
                      {"time", r.time_s},
                      {"detections", dets},
                      {"deviating", d.deviating},
                      {"rule", rule},
                      {"d_over_l", d.rule == Decision::Case::NestOrQr ? nlohmann::json(d.ratio) : nlohmann::json(nullptr)},
                      {"target", {px(d.target[0]), px(d.target[1])}},
                      {"crop", static_cast<int>(std::lround(s * r.crop.cols))},
                      {"dropped", r.dropped},
                      {"reason", d.reason},
                      {"alert", r.alert},
                      {"alert_active", r.alert_active},
                      {"latency_ms", std::round(r.latency_ms * 10) / 10}};
  return j.dump();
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
  if (r.decision.rule == Decision::Case::NestOrQr) {
    const cv::Point t(static_cast<int>(r.decision.target[0]), static_cast<int>(r.decision.target[1]));
    cv::circle(img, t, 6, {0, 0, 255}, 2, cv::LINE_AA);
    cv::line(img, c, t, {0, 0, 255}, 1, cv::LINE_AA);
  }
  const cv::Scalar state = r.decision.deviating ? cv::Scalar(0, 0, 255) : cv::Scalar(0, 200, 0);
  char s[128];
  if (r.decision.rule == Decision::Case::NestOrQr)
    std::snprintf(s, sizeof s, "%s  d/l %.2f%s", r.decision.deviating ? "DEVIATING" : "ON TARGET", r.decision.ratio,
                  r.alert_active ? "  ALERT" : "");
  else
    std::snprintf(s, sizeof s, "%s (%s)%s", r.decision.deviating ? "DEVIATING" : "ON TARGET",
                  r.decision.rule == Decision::Case::HousesOnly ? "houses only" : "nothing found", r.alert_active ? "  ALERT" : "");
  cv::rectangle(img, cv::Rect(0, 0, img.cols, 28), {0, 0, 0}, cv::FILLED);
  cv::putText(img, s, {8, 20}, cv::FONT_HERSHEY_SIMPLEX, 0.6, state, 2, cv::LINE_AA);
  return img;
}

}  // namespace aerolite
