#include "aerolite/train/plots.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include <opencv2/imgproc.hpp>

#include "aerolite/plot_axis.h"
#include "nn/tensor.h"

namespace aerolite {

namespace {
const cv::Scalar kColors[] = {{31, 119, 180}, {255, 127, 14}, {44, 160, 44}, {214, 39, 40},
                              {148, 103, 189}, {140, 86, 75}, {227, 119, 194}, {127, 127, 127}};
cv::Scalar color(size_t i) {  // RGB -> BGR
  const cv::Scalar c = kColors[i % 8];
  return {c[2], c[1], c[0]};
}

std::string fmt(double v) {
  char b[32];
  if (std::abs(v) >= 100 || v == std::floor(v)) std::snprintf(b, sizeof b, "%.0f", v);
  else if (std::abs(v) >= 1) std::snprintf(b, sizeof b, "%.2f", v);
  else std::snprintf(b, sizeof b, "%.3f", v);
  return b;
}

void text(cv::Mat& img, const std::string& s, cv::Point p, double scale = 0.4, cv::Scalar c = {40, 40, 40}, int th = 1) {
  cv::putText(img, s, p, cv::FONT_HERSHEY_SIMPLEX, scale, c, th, cv::LINE_AA);
}

// One line-plot panel into `roi` of img.
void draw_panel(cv::Mat& img, cv::Rect roi, const Panel& p, double xmin_fixed = NAN, double xmax_fixed = NAN,
                double ymin_fixed = NAN, double ymax_fixed = NAN, bool legend = true) {
  cv::rectangle(img, roi, {255, 255, 255}, cv::FILLED);
  text(img, p.title, {roi.x + 8, roi.y + 16}, 0.45, {0, 0, 0}, 1);
  const cv::Rect area(roi.x + 46, roi.y + 26, roi.width - 58, roi.height - 50);
  double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY;
  for (const auto& s : p.series)
    for (size_t i = 0; i < s.x.size(); ++i)
      if (std::isfinite(s.y[i])) {
        x0 = std::min(x0, s.x[i]), x1 = std::max(x1, s.x[i]);
        y0 = std::min(y0, s.y[i]), y1 = std::max(y1, s.y[i]);
      }
  if (!std::isfinite(x0)) {
    text(img, "no data", {area.x + area.width / 2 - 25, area.y + area.height / 2});
    return;
  }
  if (!std::isnan(xmin_fixed)) x0 = xmin_fixed;
  if (!std::isnan(xmax_fixed)) x1 = xmax_fixed;
  if (!std::isnan(ymin_fixed)) y0 = ymin_fixed;
  if (!std::isnan(ymax_fixed)) y1 = ymax_fixed;
  if (x1 <= x0) x1 = x0 + 1;
  if (y1 <= y0) {
    const double d = std::max(std::abs(y0) * 0.1, 1e-3);
    y0 -= d, y1 += d;
  }
  // Nice ticks: x stays the data range (epochs), y widens to whole steps unless it is fixed.
  const AxisTicks xt = nice_ticks(x0, x1, 5, /*expand=*/false);
  const AxisTicks yt = nice_ticks(y0, y1, 4, /*expand=*/std::isnan(ymin_fixed) && std::isnan(ymax_fixed));
  y0 = yt.lo, y1 = yt.hi;
  auto px = [&](double x) { return area.x + static_cast<int>((x - x0) / (x1 - x0) * area.width); };
  auto py = [&](double y) { return area.y + area.height - static_cast<int>((y - y0) / (y1 - y0) * area.height); };
  cv::rectangle(img, area, {200, 200, 200}, 1);
  for (double yv : yt.values) {
    cv::line(img, {area.x, py(yv)}, {area.x + area.width, py(yv)}, {235, 235, 235}, 1);
    text(img, yt.label(yv), {roi.x + 2, py(yv) + 4}, 0.33);
  }
  for (double xv : xt.values) text(img, xt.label(xv), {px(xv) - 8, area.y + area.height + 14}, 0.33);
  for (size_t si = 0; si < p.series.size(); ++si) {
    const Series& s = p.series[si];
    std::vector<cv::Point> pts;
    for (size_t i = 0; i < s.x.size(); ++i)
      if (std::isfinite(s.y[i])) pts.push_back({px(s.x[i]), py(std::min(std::max(s.y[i], y0), y1))});
    if (pts.size() == 1) cv::circle(img, pts[0], 3, color(si), cv::FILLED, cv::LINE_AA);
    else cv::polylines(img, pts, false, color(si), 2, cv::LINE_AA);
    if (legend && p.series.size() > 1)
      text(img, s.name, {area.x + area.width - 110, area.y + 14 + 14 * static_cast<int>(si)}, 0.38, color(si), 1);
  }
}
}  // namespace

void plot_panels(const std::string& path, const std::vector<Panel>& panels, int cols) {
  const int w = 300, h = 220, rows = static_cast<int>((panels.size() + cols - 1) / cols);
  cv::Mat img(rows * h, cols * w, CV_8UC3, cv::Scalar(245, 245, 245));
  for (size_t i = 0; i < panels.size(); ++i)
    draw_panel(img, cv::Rect(static_cast<int>(i % cols) * w + 2, static_cast<int>(i / cols) * h + 2, w - 4, h - 4), panels[i]);
  write_png_atomic(path, img);
}

void plot_pr_curves(const std::string& path, const ApResult& ap, const std::vector<std::string>& names) {
  Panel p{"Precision-recall at IoU 0.5 (mAP50 " + fmt(ap.map50) + ")", {}};
  std::vector<double> grid(1000), mean(1000, 0.0);
  for (int i = 0; i < 1000; ++i) grid[i] = i / 999.0;
  for (size_t c = 0; c < ap.classes.size(); ++c) {
    const int k = ap.classes[c];
    p.series.push_back({(k < static_cast<int>(names.size()) ? names[k] : std::to_string(k)) + " " + fmt(ap.ap[c][0]), grid,
                        ap.pr_curve[c]});
    for (int i = 0; i < 1000; ++i) mean[i] += ap.pr_curve[c][i] / ap.classes.size();
  }
  if (!ap.classes.empty()) p.series.push_back({"all " + fmt(ap.map50), grid, mean});
  cv::Mat img(480, 560, CV_8UC3, cv::Scalar(245, 245, 245));
  draw_panel(img, cv::Rect(4, 4, 552, 472), p, 0, 1, 0, 1.02);
  write_png_atomic(path, img);
}

void plot_confusion(const std::string& path, const ConfusionMatrix& cm, const std::vector<std::string>& names) {
  const int n = cm.nc() + 1, cell = 90, pad = 110;
  cv::Mat img(pad + n * cell + 20, pad + n * cell + 20, CV_8UC3, cv::Scalar(255, 255, 255));
  const auto& m = cm.matrix();
  std::vector<double> colsum(n, 0.0);
  for (int t = 0; t < n; ++t)
    for (int p = 0; p < n; ++p) colsum[t] += m[p][t];
  auto label = [&](int i) { return i < cm.nc() ? (i < static_cast<int>(names.size()) ? names[i] : std::to_string(i)) : "background"; };
  for (int p = 0; p < n; ++p)
    for (int t = 0; t < n; ++t) {
      const double v = colsum[t] > 0 ? m[p][t] / colsum[t] : 0;  // normalised per true class (column)
      const cv::Rect r(pad + t * cell, pad + p * cell, cell - 2, cell - 2);
      cv::rectangle(img, r, cv::Scalar(255 - 200 * v, 255 - 120 * v, 255 - 30 * v), cv::FILLED);
      text(img, fmt(v), {r.x + 26, r.y + 42}, 0.5, v > 0.6 ? cv::Scalar(255, 255, 255) : cv::Scalar(0, 0, 0));
      text(img, "(" + fmt(m[p][t]) + ")", {r.x + 24, r.y + 62}, 0.38, v > 0.6 ? cv::Scalar(255, 255, 255) : cv::Scalar(80, 80, 80));
    }
  for (int i = 0; i < n; ++i) {
    text(img, label(i), {pad + i * cell + 6, pad - 10}, 0.42);
    text(img, label(i), {6, pad + i * cell + 46}, 0.42);
  }
  text(img, "true", {pad + n * cell / 2 - 10, 24}, 0.55, {0, 0, 0});
  text(img, "predicted", {6, 24}, 0.55, {0, 0, 0});
  write_png_atomic(path, img);
}

void plot_val_images(const std::string& path, const std::vector<ValImage>& images, const std::vector<std::string>& names) {
  if (images.empty()) return;
  const int tile = 320, cols = std::min<int>(4, static_cast<int>(images.size()));
  const int rows = (static_cast<int>(images.size()) + cols - 1) / cols;
  cv::Mat grid(rows * tile, cols * tile, CV_8UC3, cv::Scalar(114, 114, 114));
  for (size_t i = 0; i < images.size(); ++i) {
    const ValImage& v = images[i];
    cv::Mat bgr;
    cv::cvtColor(v.image, bgr, cv::COLOR_RGB2BGR);
    for (size_t c = 0; c < v.pred_masks.size(); ++c) {
      cv::Mat tint(bgr.size(), CV_8UC3, color(c));
      cv::Mat blended;
      cv::addWeighted(bgr, 0.6, tint, 0.4, 0, blended);
      blended.copyTo(bgr, v.pred_masks[c]);
    }
    // Draw at the tile's resolution so text stays legible whatever the input size.
    cv::Mat small;
    cv::resize(bgr, small, cv::Size(tile, tile), 0, 0, cv::INTER_AREA);
    const double k = static_cast<double>(tile) / bgr.cols;
    auto P = [k](float x, float y) { return cv::Point(static_cast<int>(x * k), static_cast<int>(y * k)); };
    for (const auto& b : v.labels) cv::rectangle(small, P(b.x1, b.y1), P(b.x2, b.y2), {255, 255, 255}, 1, cv::LINE_AA);
    for (const auto& d : v.dets) {
      cv::rectangle(small, P(d.x1, d.y1), P(d.x2, d.y2), color(d.cls), 2, cv::LINE_AA);
      const std::string s = (d.cls < static_cast<int>(names.size()) ? names[d.cls] : std::to_string(d.cls)) + " " + fmt(d.score);
      const cv::Point at = P(d.x1, d.y1);
      text(small, s, {at.x + 2, std::max(12, at.y - 4)}, 0.42, color(d.cls), 1);
    }
    small.copyTo(grid(cv::Rect(static_cast<int>(i % cols) * tile, static_cast<int>(i / cols) * tile, tile, tile)));
  }
  text(grid, "white: labels; colour: predictions (score >= 0.25) and predicted masks", {6, grid.rows - 8}, 0.45,
       {255, 255, 255});
  write_png_atomic(path, grid);
}

}  // namespace aerolite
