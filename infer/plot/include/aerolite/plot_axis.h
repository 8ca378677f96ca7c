// The one plotting helper of the PNG plots (training: train/src/plots.cpp; warning metrics:
// infer/warning/src/warning_plots.cpp): nice-number axis ticks with labels that have enough digits, and
// the atomic PNG write. OpenCV (imgcodecs) for the write only; part of aerolite_plot.
#pragma once

#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace aerolite {

struct AxisTicks {
  double lo = 0, hi = 1;       // the axis range (expanded to whole steps when asked)
  double step = 1;             // 1, 2 or 5 x 10^k
  int decimals = 0;            // digits after the point that tell every tick apart
  std::vector<double> values;  // the ticks in [lo, hi], ascending, each an integer multiple of step
  std::string label(double v) const;  // v with `decimals` digits ("-0" printed as "0")
};

// Ticks for the data range [lo, hi]: the smallest step 1, 2 or 5 x 10^k that needs at most
// `max_intervals` steps to cover the range (at least 2 for a range across zero, which no single
// step covers from multiples). expand: the axis becomes [floor(lo / step), ceil(hi /
// step)] * step, so it starts and ends on a tick (for value axes); otherwise it stays [lo, hi] and
// only the multiples of step inside it are ticks (for a fixed range such as epochs or time).
// lo == hi is widened (by 1 around 0, else by 10 % of |lo|); non-finite bounds, hi < lo or
// max_intervals < 1 throw std::invalid_argument.
AxisTicks nice_ticks(double lo, double hi, int max_intervals = 5, bool expand = true);

// cv::imwrite to a temporary file and rename: a crash never leaves half a PNG.
void write_png_atomic(const std::string& path, const cv::Mat& bgr);

}  // namespace aerolite
