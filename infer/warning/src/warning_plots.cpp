#include "aerolite/warning_plots.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>

#include "aerolite/plot_axis.h"
#include "nn/tensor.h"

namespace aerolite {

namespace {
const cv::Scalar kInk(40, 40, 40), kGrid(215, 215, 215), kAcc(180, 120, 40), kFpr(60, 60, 210), kAwd(60, 160, 60);

void text(cv::Mat& img, const std::string& s, cv::Point p, double scale = 0.45, cv::Scalar col = kInk, int thick = 1) {
  cv::putText(img, s, p, cv::FONT_HERSHEY_SIMPLEX, scale, col, thick, cv::LINE_AA);
}

std::string fmt(double v, const char* f) {
  if (!std::isfinite(v)) return "-";
  char b[32];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

struct BarSeries {
  std::string name;
  cv::Scalar color;
  std::vector<double> values;  // one per group; NaN = no bar ("-")
  const char* label_fmt;
};

// Grouped bar chart in `area`; y from 0 to the data maximum `ymax` rounded up to a nice tick.
void bar_panel(cv::Mat& img, cv::Rect area, const std::string& title, const std::vector<std::string>& groups,
               const std::vector<BarSeries>& series, double ymax, const std::string& ylabel) {
  const int L = area.x + 55, R = area.x + area.width - 10, T = area.y + 62, B = area.y + area.height - 40;
  text(img, title, {area.x + 10, area.y + 20}, 0.55, kInk, 1);
  const AxisTicks yt = nice_ticks(0, ymax, 5);
  ymax = yt.hi;
  for (double v : yt.values) {
    const int y = B - static_cast<int>(std::lround((B - T) * v / ymax));
    cv::line(img, {L, y}, {R, y}, kGrid, 1);
    text(img, yt.label(v), {area.x + 8, y + 4}, 0.4);
  }
  text(img, ylabel, {area.x + 8, T - 12}, 0.4);
  const double gw = static_cast<double>(R - L) / groups.size();
  const double bw = gw * 0.8 / series.size();
  for (size_t g = 0; g < groups.size(); ++g) {
    const int gx = static_cast<int>(L + g * gw);
    text(img, groups[g], {gx + static_cast<int>(gw / 2) - 12, B + 18}, 0.45);
    for (size_t s = 0; s < series.size(); ++s) {
      const double v = series[s].values[g];
      const int x0 = static_cast<int>(gx + gw * 0.1 + s * bw), x1 = static_cast<int>(x0 + bw) - 2;
      if (!std::isfinite(v)) {
        text(img, "-", {x0 + 2, B - 4}, 0.4);
        continue;
      }
      const int y = B - static_cast<int>((B - T) * std::min(v, ymax) / ymax);
      cv::rectangle(img, cv::Point(x0, y), cv::Point(x1, B), series[s].color, cv::FILLED);
      text(img, fmt(v, series[s].label_fmt), {x0, y - 4}, 0.33);
    }
  }
  cv::line(img, {L, B}, {R, B}, kInk, 1);
  int lx = R - 90 * static_cast<int>(series.size());
  for (const auto& s : series) {
    cv::rectangle(img, cv::Rect(lx, area.y + 30, 12, 12), s.color, cv::FILLED);
    text(img, s.name, {lx + 16, area.y + 41}, 0.42);
    lx += 90;
  }
}
}  // namespace

void plot_stage_compare(const std::string& path, const WarningMetrics& m, const std::string& title) {
  std::vector<std::string> groups = {"P1", "P2", "P3", "P4", "P5", "all"};
  BarSeries acc{"ACC %", kAcc, {}, "%.1f"}, fpr{"FPR %", kFpr, {}, "%.1f"}, awd{"AWD s", kAwd, {}, "%.2f"};
  double awd_max = 0;
  for (int s = 1; s <= 5; ++s) {
    acc.values.push_back(100 * m.stage[s].acc());
    fpr.values.push_back(100 * m.stage[s].fpr());
    awd.values.push_back(m.stage_awd_landings[s] ? m.stage_awd_s[s] : NAN);
  }
  acc.values.push_back(100 * m.overall.acc());
  fpr.values.push_back(100 * m.overall.fpr());
  awd.values.push_back(m.awd_s);
  for (double v : awd.values)
    if (std::isfinite(v)) awd_max = std::max(awd_max, v);
  awd_max = awd_max > 0 ? awd_max * 1.1 : 1.0;  // room for the value labels; bar_panel rounds up to a tick
  cv::Mat img(400, 1100, CV_8UC3, cv::Scalar(250, 250, 250));
  text(img, title, {12, 22}, 0.6, kInk, 2);
  bar_panel(img, cv::Rect(0, 30, 640, 370), "Accuracy and false-positive rate per landing stage", groups, {acc, fpr}, 100, "%");
  bar_panel(img, cv::Rect(640, 30, 460, 370), "Average warning delay (by stage of the onset)", groups, {awd}, awd_max, "s");
  write_png_atomic(path, img);
}

void plot_timelines(const std::string& path, const std::vector<LandingRecord>& landings) {
  const int row_h = 46, left = 130, right = 20, W = 1100;
  double tmax = 1;
  for (const auto& l : landings)
    if (!l.frames.empty()) tmax = std::max(tmax, l.frames.back().time_s);
  cv::Mat img(static_cast<int>(landings.size()) * row_h + 60, W, CV_8UC3, cv::Scalar(250, 250, 250));
  text(img, "Per landing: ground truth deviating (top band), predicted (bottom band), onset (black), alerts (red)", {10, 20}, 0.5);
  auto X = [&](double t) { return left + static_cast<int>((W - left - right) * t / tmax); };
  for (size_t i = 0; i < landings.size(); ++i) {
    const auto& l = landings[i];
    const int y = 34 + static_cast<int>(i) * row_h;
    text(img, l.name, {8, y + 22}, 0.42);
    cv::rectangle(img, cv::Rect(left, y, W - left - right, 14), cv::Scalar(220, 235, 220), cv::FILLED);
    cv::rectangle(img, cv::Rect(left, y + 16, W - left - right, 14), cv::Scalar(220, 235, 220), cv::FILLED);
    FramePrediction last = FramePrediction::Skipped;
    for (size_t f = 0; f < l.frames.size(); ++f) {
      const auto& fr = l.frames[f];
      const double t1 = f + 1 < l.frames.size() ? l.frames[f + 1].time_s : fr.time_s + 0.05;
      if (fr.predicted != FramePrediction::Skipped) last = fr.predicted;
      if (fr.gt_deviating) cv::rectangle(img, cv::Point(X(fr.time_s), y), cv::Point(X(t1), y + 14), kFpr, cv::FILLED);
      if (last == FramePrediction::Deviating)
        cv::rectangle(img, cv::Point(X(fr.time_s), y + 16), cv::Point(X(t1), y + 30), cv::Scalar(80, 140, 240), cv::FILLED);
      if (fr.alert_fired) {
        const cv::Point p(X(fr.time_s), y + 31);
        std::vector<cv::Point> tri = {p, p + cv::Point(-5, 9), p + cv::Point(5, 9)};
        cv::fillConvexPoly(img, tri, cv::Scalar(0, 0, 220), cv::LINE_AA);
      }
    }
    if (l.onset_s) cv::line(img, {X(*l.onset_s), y - 2}, {X(*l.onset_s), y + 32}, kInk, 2);
  }
  const int yb = static_cast<int>(landings.size()) * row_h + 40;
  const AxisTicks tt = nice_ticks(0, tmax, 10, /*expand=*/false);
  for (double t : tt.values) {
    cv::line(img, {X(t), yb - 6}, {X(t), yb}, kInk, 1);
    text(img, tt.label(t) + " s", {X(t) - 12, yb + 14}, 0.38);
  }
  write_png_atomic(path, img);
}

}  // namespace aerolite
