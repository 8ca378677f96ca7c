#include "aerolite/frame_core.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

#include "nn/tensor.h"

// This file is compiled with -ffp-contract=off (infer/CMakeLists.txt): the float arithmetic of the
// resize must not be fused into FMAs on aarch64, so the x86-64 and aarch64 builds (and OpenCV)
// produce the same pixels.

namespace aerolite {

namespace {
constexpr int kCn = 3;

// OpenCV's cvRound for float / double: round half to even (the default rounding mode).
inline int round_even(double v) { return static_cast<int>(std::nearbyint(v)); }
inline uint8_t sat_u8(int v) { return static_cast<uint8_t>(v < 0 ? 0 : v > 255 ? 255 : v); }
inline int16_t sat_s16(float v) {
  const int i = round_even(v);
  return static_cast<int16_t>(i < -32768 ? -32768 : i > 32767 ? 32767 : i);
}

struct AreaTap {
  int si, di;   // source / destination index (times channels for x)
  float alpha;  // coverage weight
};

// Fractional-coverage taps of an area resize along one axis (OpenCV computeResizeAreaTab).
std::vector<AreaTap> area_taps(int ssize, int dsize, int cn, double scale) {
  std::vector<AreaTap> tab;
  tab.reserve(static_cast<size_t>(ssize) * 2);
  for (int dx = 0; dx < dsize; ++dx) {
    const double fsx1 = dx * scale, fsx2 = fsx1 + scale;
    const double cell = std::min(scale, ssize - fsx1);
    int sx1 = static_cast<int>(std::ceil(fsx1)), sx2 = static_cast<int>(std::floor(fsx2));
    sx2 = std::min(sx2, ssize - 1);
    sx1 = std::min(sx1, sx2);
    if (sx1 - fsx1 > 1e-3) tab.push_back({(sx1 - 1) * cn, dx * cn, static_cast<float>((sx1 - fsx1) / cell)});
    for (int sx = sx1; sx < sx2; ++sx) tab.push_back({sx * cn, dx * cn, static_cast<float>(1.0 / cell)});
    if (fsx2 - sx2 > 1e-3) tab.push_back({sx2 * cn, dx * cn, static_cast<float>(std::min(std::min(fsx2 - sx2, 1.), cell) / cell)});
  }
  return tab;
}

// Integer factors: block means (OpenCV resizeAreaFast; the 2x2 case rounds half up, the others
// multiply by the float reciprocal of the block area and round half to even).
void resize_area_fast(const uint8_t* src, int sw, int dw, int dh, int fx, int fy, uint8_t* dst) {
  const int area = fx * fy;
  const float inv = 1.f / static_cast<float>(area);
  const size_t sstep = static_cast<size_t>(sw) * kCn;
  for (int dy = 0; dy < dh; ++dy) {
    const uint8_t* s0 = src + static_cast<size_t>(dy) * fy * sstep;
    uint8_t* d = dst + static_cast<size_t>(dy) * dw * kCn;
    for (int dx = 0; dx < dw; ++dx)
      for (int c = 0; c < kCn; ++c) {
        const uint8_t* s = s0 + static_cast<size_t>(dx) * fx * kCn + c;
        int sum = 0;
        for (int ky = 0; ky < fy; ++ky)
          for (int kx = 0; kx < fx; ++kx) sum += s[ky * sstep + static_cast<size_t>(kx) * kCn];
        d[dx * kCn + c] = fx == 2 && fy == 2 ? static_cast<uint8_t>((sum + 2) >> 2)
                                             : sat_u8(round_even(static_cast<float>(sum) * inv));
      }
  }
}

// Other shrinking factors: per destination pixel the coverage-weighted mean (OpenCV ResizeArea_Invoker:
// a float row buffer per source row, accumulated into the destination row with the row weight).
void resize_area_general(const uint8_t* src, int sw, int sh, int dw, int dh, double scale_x, double scale_y, uint8_t* dst) {
  const std::vector<AreaTap> xtab = area_taps(sw, dw, kCn, scale_x), ytab = area_taps(sh, dh, 1, scale_y);
  const int W = dw * kCn;
  std::vector<float> buf(W), sum(W, 0.f);
  int prev_dy = ytab.empty() ? 0 : ytab[0].di;
  for (const AreaTap& yt : ytab) {
    const float beta = yt.alpha;
    const uint8_t* S = src + static_cast<size_t>(yt.si) * sw * kCn;
    std::fill(buf.begin(), buf.end(), 0.f);
    for (const AreaTap& xt : xtab) {
      const float a = xt.alpha;
      const float t0 = buf[xt.di] + S[xt.si] * a;
      const float t1 = buf[xt.di + 1] + S[xt.si + 1] * a;
      const float t2 = buf[xt.di + 2] + S[xt.si + 2] * a;
      buf[xt.di] = t0, buf[xt.di + 1] = t1, buf[xt.di + 2] = t2;
    }
    if (yt.di != prev_dy) {
      uint8_t* D = dst + static_cast<size_t>(prev_dy) * W;
      for (int x = 0; x < W; ++x) {
        D[x] = sat_u8(round_even(sum[x]));
        sum[x] = beta * buf[x];
      }
      prev_dy = yt.di;
    } else {
      for (int x = 0; x < W; ++x) sum[x] += beta * buf[x];
    }
  }
  uint8_t* D = dst + static_cast<size_t>(prev_dy) * W;
  for (int x = 0; x < W; ++x) D[x] = sat_u8(round_even(sum[x]));
}

// Enlarging (either axis): OpenCV's INTER_AREA fallback, bilinear with the "area" coefficient rule
// in 11-bit fixed point (HResizeLinear / VResizeLinear for 8-bit).
void resize_area_enlarge(const uint8_t* src, int sw, int sh, int dw, int dh, double inv_sx, double inv_sy, double scale_x,
                         double scale_y, uint8_t* dst) {
  constexpr float kOne = 2048.f;
  std::vector<int> xofs(dw), yofs(dh);
  std::vector<int16_t> ax(2 * dw), by(2 * dh);
  for (int dx = 0; dx < dw; ++dx) {
    int sx = static_cast<int>(std::floor(dx * scale_x));
    float f = static_cast<float>((dx + 1) - (sx + 1) * inv_sx);
    f = f <= 0 ? 0.f : f - std::floor(f);
    if (sx < 0) f = 0, sx = 0;
    if (sx >= sw - 1) f = 0, sx = sw - 1;
    xofs[dx] = sx;
    ax[2 * dx] = sat_s16((1.f - f) * kOne);
    ax[2 * dx + 1] = sat_s16(f * kOne);
  }
  for (int dy = 0; dy < dh; ++dy) {
    const int sy = static_cast<int>(std::floor(dy * scale_y));
    float f = static_cast<float>((dy + 1) - (sy + 1) * inv_sy);
    f = f <= 0 ? 0.f : f - std::floor(f);
    yofs[dy] = sy;
    by[2 * dy] = sat_s16((1.f - f) * kOne);
    by[2 * dy + 1] = sat_s16(f * kOne);
  }
  auto hrow = [&](int sy, std::vector<int>& out) {
    const uint8_t* S = src + static_cast<size_t>(std::clamp(sy, 0, sh - 1)) * sw * kCn;
    for (int dx = 0; dx < dw; ++dx) {
      const int sx = xofs[dx] * kCn;
      const bool edge = xofs[dx] + 1 >= sw;  // OpenCV's xmax: the right neighbour is not read
      for (int c = 0; c < kCn; ++c)
        out[dx * kCn + c] = edge ? S[sx + c] * 2048 : S[sx + c] * ax[2 * dx] + S[sx + kCn + c] * ax[2 * dx + 1];
    }
  };
  const int W = dw * kCn;
  std::vector<int> r0(W), r1(W);
  for (int dy = 0; dy < dh; ++dy) {
    hrow(yofs[dy], r0);
    hrow(yofs[dy] + 1, r1);
    const int b0 = by[2 * dy], b1 = by[2 * dy + 1];
    uint8_t* D = dst + static_cast<size_t>(dy) * W;
    for (int x = 0; x < W; ++x) D[x] = static_cast<uint8_t>((((b0 * (r0[x] >> 4)) >> 16) + ((b1 * (r1[x] >> 4)) >> 16) + 2) >> 2);
  }
}
}  // namespace

std::vector<uint8_t> center_crop_or_pad_rgb(const uint8_t* src, int width, int height, int size, uint8_t pad) {
  if (size <= 0 || width <= 0 || height <= 0)
    throw nn::Error("center_crop_or_pad_rgb: bad sizes " + std::to_string(width) + "x" + std::to_string(height) + " -> " +
                    std::to_string(size));
  std::vector<uint8_t> out(static_cast<size_t>(size) * size * kCn, pad);
  const int x0 = (width - size) / 2, y0 = (height - size) / 2;
  const int sx0 = std::max(x0, 0), sy0 = std::max(y0, 0);
  const int sx1 = std::min(x0 + size, width), sy1 = std::min(y0 + size, height);
  if (sx1 <= sx0 || sy1 <= sy0) return out;
  for (int y = sy0; y < sy1; ++y)
    std::memcpy(out.data() + (static_cast<size_t>(y - y0) * size + (sx0 - x0)) * kCn,
                src + (static_cast<size_t>(y) * width + sx0) * kCn, static_cast<size_t>(sx1 - sx0) * kCn);
  return out;
}

std::vector<uint8_t> resize_area_rgb(const uint8_t* src, int sw, int sh, int dw, int dh) {
  if (sw <= 0 || sh <= 0 || dw <= 0 || dh <= 0)
    throw nn::Error("resize_area_rgb: bad sizes " + std::to_string(sw) + "x" + std::to_string(sh) + " -> " +
                    std::to_string(dw) + "x" + std::to_string(dh));
  std::vector<uint8_t> out(static_cast<size_t>(dw) * dh * kCn);
  if (sw == dw && sh == dh) {
    std::memcpy(out.data(), src, out.size());
    return out;
  }
  // The same scale arithmetic as cv::resize (inv_scale = dst/src, scale = 1/inv_scale).
  const double inv_sx = static_cast<double>(dw) / sw, inv_sy = static_cast<double>(dh) / sh;
  const double scale_x = 1. / inv_sx, scale_y = 1. / inv_sy;
  const int isx = round_even(scale_x), isy = round_even(scale_y);
  const bool fast = std::abs(scale_x - isx) < 2.220446049250313e-16 && std::abs(scale_y - isy) < 2.220446049250313e-16;
  if (scale_x >= 1 && scale_y >= 1) {
    if (fast) resize_area_fast(src, sw, dw, dh, isx, isy, out.data());
    else resize_area_general(src, sw, sh, dw, dh, scale_x, scale_y, out.data());
  } else {
    resize_area_enlarge(src, sw, sh, dw, dh, inv_sx, inv_sy, scale_x, scale_y, out.data());
  }
  return out;
}

nn::Tensor rgb_to_input(const uint8_t* rgb, int S) {
  nn::Tensor x = nn::Tensor::empty({1, 3, S, S});
  float* px = x.data<float>();
  for (int y = 0; y < S; ++y) {
    const uint8_t* row = rgb + static_cast<size_t>(y) * S * kCn;
    for (int xx = 0; xx < S; ++xx)
      for (int c = 0; c < 3; ++c) px[(static_cast<int64_t>(c) * S + y) * S + xx] = row[3 * xx + c] / 255.f;
  }
  return x;
}

FrameCore::FrameCore(const InferModel& model, NmsConfig nms, DeviationConfig dc, int imgsz, int threads, int crop)
    : model_(model), nms_(nms), dc_(dc), imgsz_(imgsz), crop_(crop > 0 ? crop : imgsz), ctx_(threads),
      memory_(dc), confirm_(dc.confirm_frames) {}

FrameOutput FrameCore::process(const uint8_t* rgb, int64_t index, double time_s) {
  const auto t0 = std::chrono::steady_clock::now();
  FrameOutput r;
  r.index = index;
  r.time_s = time_s;
  r.scale = static_cast<double>(crop_) / imgsz_;
  r.input_size = imgsz_;
  const int S = imgsz_;
  auto outs = model_.run(ctx_, rgb_to_input(rgb, S));
  r.dets = postprocess({outs[0], outs[1], outs[2]}, model_.graph().config, nms_)[0];
  const int nc = model_.graph().config.nc;
  std::vector<float> prob;
  if (outs.size() > 3) {
    const float* lp = outs[3].data<float>();
    prob.resize(static_cast<size_t>(nc) * S * S);
    for (size_t k = 0; k < prob.size(); ++k) prob[k] = 1.f / (1.f + std::exp(-lp[k]));
    if (keep_masks_) {
      r.class_mask_planes.resize(prob.size());
      for (size_t k = 0; k < prob.size(); ++k) r.class_mask_planes[k] = prob[k] > 0.5f;
    }
  }
  r.obs = observe_predictions(r.dets, S, S, prob.empty() ? nullptr : prob.data(), nc);
  r.decision = memory_.decide(r.obs, time_s);
  r.alert = confirm_.update(r.decision.deviating);
  r.alert_active = confirm_.alert_active();
  r.latency_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

FrameOutput FrameCore::process_frame(const uint8_t* rgb, int width, int height, int64_t index, double time_s) {
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<uint8_t> crop = center_crop_or_pad_rgb(rgb, width, height, crop_);
  if (crop_ != imgsz_) crop = resize_area_rgb(crop.data(), crop_, crop_, imgsz_, imgsz_);
  FrameOutput r = process(crop.data(), index, time_s);
  r.latency_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

std::string frame_json(const FrameOutput& r, const std::vector<std::string>& names, const std::string& source) {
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
  const char* rule = case_name(d.rule);
  nlohmann::json j = {{"type", "frame"},
                      {"source", source},
                      {"frame", r.index},
                      {"time", r.time_s},
                      {"detections", dets},
                      {"deviating", d.deviating},
                      {"rule", rule},
                      {"d_over_l", has_ratio(d) ? nlohmann::json(d.ratio) : nlohmann::json(nullptr)},
                      {"target", {px(d.target[0]), px(d.target[1])}},
                      {"crop", static_cast<int>(std::lround(s * r.input_size))},
                      {"dropped", r.dropped},
                      {"reason", d.reason},
                      {"alert", r.alert},
                      {"alert_active", r.alert_active},
                      {"latency_ms", std::round(r.latency_ms * 10) / 10}};
  return j.dump();
}

}  // namespace aerolite
