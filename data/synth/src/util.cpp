#include "aerolite/synth/util.h"

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <stdexcept>

namespace aerolite::synth {

std::string format_duration(double s) {
  if (!(s >= 0) || s > 1e7) return "?";
  char buf[32];
  const long t = static_cast<long>(s + 0.5);
  if (t >= 3600) std::snprintf(buf, sizeof buf, "%ldh%02ldm", t / 3600, (t / 60) % 60);
  else if (t >= 60) std::snprintf(buf, sizeof buf, "%ldm%02lds", t / 60, t % 60);
  else std::snprintf(buf, sizeof buf, "%lds", t);
  return buf;
}

Progress::Progress(std::string label, long total, std::string unit, bool quiet)
    : label_(std::move(label)), unit_(std::move(unit)), total_(total), quiet_(quiet) {
  start_ = last_ = std::chrono::steady_clock::now();
}

double Progress::seconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void Progress::add(long n, long frames) {
  std::lock_guard<std::mutex> lock(mu_);
  done_ += n;
  frames_ += frames;
  const auto now = std::chrono::steady_clock::now();
  if (quiet_ || (std::chrono::duration<double>(now - last_).count() < 2.0 && done_ < total_)) return;
  last_ = now;
  const double el = std::chrono::duration<double>(now - start_).count();
  const double rate = el > 0 ? done_ / el : 0;
  const double eta = rate > 0 ? (total_ - done_) / rate : -1;
  if (frames_ > 0)
    std::fprintf(stderr, "[%s] %ld/%ld %s, %.1f frames/s, elapsed %s, ETA %s\n", label_.c_str(), done_, total_, unit_.c_str(),
                 el > 0 ? frames_ / el : 0.0, format_duration(el).c_str(), format_duration(eta).c_str());
  else
    std::fprintf(stderr, "[%s] %ld/%ld %s, %.1f %s/s, elapsed %s, ETA %s\n", label_.c_str(), done_, total_, unit_.c_str(), rate,
                 unit_.c_str(), format_duration(el).c_str(), format_duration(eta).c_str());
}

void Progress::finish() {
  if (quiet_) return;
  const double el = seconds();
  std::fprintf(stderr, "[%s] done: %ld %s in %s\n", label_.c_str(), done_, unit_.c_str(), format_duration(el).c_str());
}

}  // namespace aerolite::synth
