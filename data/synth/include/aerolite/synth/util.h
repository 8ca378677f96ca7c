// Output helpers: progress lines, JSON number rounding (atomic writes: nn/atomic_file.h).
#pragma once

#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>
#include <mutex>
#include <string>

#include "nn/atomic_file.h"

namespace aerolite::synth {

// The project's one atomic write (temporary file, fsync, rename): readers never see a partial file.
using nn::write_file_atomic;

// Rounds to `digits` decimals (stable JSON output).
inline double rnd(double v, int digits) {
  const double s = std::pow(10.0, digits);
  const double r = std::round(v * s) / s;
  return r == 0 ? 0.0 : r;  // no "-0"
}

// Thread-safe progress reporting to stderr: "label: done/total, rate unit/s, ETA".
class Progress {
 public:
  Progress(std::string label, long total, std::string unit, bool quiet);
  void add(long n = 1, long frames = 0);
  void finish();
  double seconds() const;

 private:
  std::string label_, unit_;
  long total_, done_ = 0, frames_ = 0;
  bool quiet_;
  std::chrono::steady_clock::time_point start_, last_;
  std::mutex mu_;
};

std::string format_duration(double seconds);

}  // namespace aerolite::synth
