#include "aerolite/frame_source.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>

#include <opencv2/imgcodecs.hpp>

#include "nn/tensor.h"

namespace aerolite {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }
}  // namespace

FrameSource::FrameSource(const std::string& src, SourceOptions opt) : src_(src), opt_(std::move(opt)), kind_(classify_source(src)) {
  switch (kind_) {
    case SourceKind::Folder:
    case SourceKind::Image:
      images_ = list_source_images(src);
      fps_ = 1;
      return;
    case SourceKind::VideoFile:
    case SourceKind::Camera:
      if (!open_capture()) throw nn::Error("--source " + src + ": cannot open as a " + source_kind_name(kind_));
      break;
    case SourceKind::Stream:
      // A stream may come up after us (camera booting, network): keep trying in the capture thread.
      if (!open_capture()) log("cannot open " + src + " yet; retrying for up to " + std::to_string(static_cast<int>(opt_.give_up_s)) + " s");
      break;
  }
  realtime_ = kind_ == SourceKind::Camera || kind_ == SourceKind::Stream || opt_.realtime;
  if (realtime_) thread_ = std::thread([this] { capture_loop(); });
}

FrameSource::~FrameSource() {
  quit_ = true;
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void FrameSource::log(const std::string& m) const {
  if (opt_.log) opt_.log(m);
  else std::fprintf(stderr, "aerolite-infer: %s\n", m.c_str());
}

bool FrameSource::open_capture() {
  cap_.release();
  bool ok = false;
  if (kind_ == SourceKind::Camera) {
    ok = cap_.open(std::stoi(src_));
  } else if (kind_ == SourceKind::Stream) {
    // FFmpeg's own timeouts make a stalled read return instead of blocking forever.
    const int ms = static_cast<int>(opt_.stall_timeout_s * 1000);
    ok = cap_.open(src_, cv::CAP_FFMPEG, {cv::CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv::CAP_PROP_READ_TIMEOUT_MSEC, ms});
  } else {
    ok = cap_.open(src_);
  }
  if (ok) {
    const double f = cap_.get(cv::CAP_PROP_FPS);
    fps_ = f > 0 && f < 1000 ? f : 25;
  }
  return ok;
}

bool FrameSource::next(CapturedFrame& out, const std::atomic<bool>& stop) {
  if (stop) return false;
  if (!images_.empty()) {
    if (next_image_ >= images_.size()) return false;
    const std::string& p = images_[next_image_];
    out.bgr = cv::imread(p, cv::IMREAD_COLOR);
    if (out.bgr.empty()) throw nn::Error(p + ": cannot decode the image");
    out.index = static_cast<int64_t>(next_image_++);
    out.time_s = static_cast<double>(out.index);
    out.dropped = 0;
    ++captured_;
    return true;
  }
  if (!realtime_) {
    if (!cap_.read(out.bgr) || out.bgr.empty()) return false;
    out.index = captured_++;
    out.time_s = static_cast<double>(out.index) / fps_;
    out.dropped = 0;
    return true;
  }
  std::unique_lock<std::mutex> lk(mu_);
  // Short waits so a signal (stop) is noticed even when no frame arrives.
  while (!has_new_ && !ended_ && !stop) cv_.wait_for(lk, std::chrono::milliseconds(100));
  if (!has_new_) return false;
  out = latest_;  // shallow copy of the Mat: the capture thread writes each frame into a fresh Mat
  out.dropped = unseen_;
  unseen_ = 0;
  has_new_ = false;
  return true;
}

void FrameSource::capture_loop() {
  const auto start = Clock::now();
  auto last_frame = start;
  double backoff = 0.5;
  int64_t index = 0;
  auto sleep_interruptible = [this](double s) {
    std::unique_lock<std::mutex> lk(mu_);
    cv_.wait_for(lk, std::chrono::duration<double>(s), [this] { return quit_.load(); });
  };
  while (!quit_) {
    if (!cap_.isOpened()) {
      if (std::chrono::duration<double>(Clock::now() - last_frame).count() >= opt_.give_up_s) {
        log(src_ + ": no frame for " + std::to_string(static_cast<int>(opt_.give_up_s)) + " s; giving up");
        break;
      }
      sleep_interruptible(backoff);
      backoff = std::min(backoff * 2, 5.0);
      if (quit_) break;
      ++reconnects_;
      if (open_capture()) {
        log("reconnected to " + src_ + " (attempt " + std::to_string(reconnects_.load()) + ")");
        backoff = 0.5;
      }
      continue;
    }
    cv::Mat frame;  // fresh buffer each time: the consumer may still hold the previous one
    if (!cap_.read(frame) || frame.empty()) {
      if (kind_ == SourceKind::VideoFile) break;  // end of the file
      log(src_ + ": stream stalled or closed; reconnecting");
      cap_.release();
      continue;
    }
    last_frame = Clock::now();
    double t;
    if (kind_ == SourceKind::VideoFile) {
      // Pace the file like a camera: frame i is "captured" at i / fps.
      t = static_cast<double>(index) / fps_;
      const double wait = t - seconds_since(start);
      if (wait > 0) sleep_interruptible(wait);
    } else {
      t = seconds_since(start);
    }
    ++captured_;
    std::lock_guard<std::mutex> lk(mu_);
    if (has_new_) {
      ++unseen_;
      ++dropped_total_;
    }
    latest_.bgr = frame;
    latest_.index = index++;
    latest_.time_s = t;
    has_new_ = true;
    cv_.notify_all();
  }
  std::lock_guard<std::mutex> lk(mu_);
  ended_ = true;
  cv_.notify_all();
}

}  // namespace aerolite
