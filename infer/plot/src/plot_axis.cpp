#include "aerolite/plot_axis.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <stdexcept>

#include <opencv2/imgcodecs.hpp>

#include "nn/atomic_file.h"
#include "nn/tensor.h"

namespace aerolite {

namespace {
// Intervals of `step` needed to cover [lo, hi] from whole multiples of step. The small tolerance
// keeps a bound that is a multiple up to rounding (0.3 / 0.1) from adding an interval.
long intervals(double lo, double hi, double step) {
  const double a = std::floor(lo / step + 1e-9), b = std::ceil(hi / step - 1e-9);
  return static_cast<long>(b - a);
}
}  // namespace

std::string AxisTicks::label(double v) const {
  if (std::abs(v) < step * 1e-6) v = 0;  // no "-0" from rounding
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", decimals, v);
  return b;
}

AxisTicks nice_ticks(double lo, double hi, int max_intervals, bool expand) {
  if (!std::isfinite(lo) || !std::isfinite(hi) || hi < lo)
 throw std::invalid_argument("nice_ticks: bad range [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  if (max_intervals < 1) throw std::invalid_argument("nice_ticks: max_intervals must be >= 1");
  if (hi == lo) {
    const double d = lo == 0 ? 1.0 : 0.1 * std::abs(lo);
    lo -= d, hi += d;
  }
  // A range across zero needs two intervals whatever the step (a tick at 0 lies inside it).
  if (lo < 0 && hi > 0) max_intervals = std::max(max_intervals, 2);
  // Start one decade below the range / max_intervals and walk up 1, 2, 5, 10, 20, ...
  double mag = std::pow(10.0, std::floor(std::log10((hi - lo) / max_intervals)) - 1);
  AxisTicks t;
  for (int k = 0;; ++k) {
    const double step = mag * (k % 3 == 0 ? 1 : k % 3 == 1 ? 2 : 5);
    if (k % 3 == 2) mag *= 10;
    if (intervals(lo, hi, step) <= max_intervals) {
      t.step = step;
      break;
    }
  }
  const double first = std::floor(lo / t.step + 1e-9), last = std::ceil(hi / t.step - 1e-9);
  if (expand) {
    t.lo = first * t.step;
    t.hi = last * t.step;
  } else {
    t.lo = lo;
    t.hi = hi;
  }
  for (double k = first; k <= last; ++k) {
    const double v = k * t.step;  // a multiple, not a running sum: no drift
    if (v >= t.lo - 1e-9 * t.step && v <= t.hi + 1e-9 * t.step) t.values.push_back(v);
  }
  t.decimals = std::max(0, static_cast<int>(-std::floor(std::log10(t.step) + 1e-9)));
  return t;
}

void write_png_atomic(const std::string& path, const cv::Mat& bgr) {
  nn::write_file_atomic_with(path, [&](const std::string& tmp) { return cv::imwrite(tmp, bgr); }, "write_png");
}

}  // namespace aerolite
