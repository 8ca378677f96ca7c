// Where frames come from: an image, a folder of images, a video file, a camera or a network
// stream (RTSP/HTTP through OpenCV's FFmpeg backend). OpenCV-based, part of aerolite_stream.
//
// Two ways to consume a source:
// - every frame in order (images, and video files by default): offline evaluation, nothing dropped;
// - real time (cameras and streams always; video files with `realtime`): a capture thread reads
//   frames as they arrive and keeps only the newest one; inference always takes the newest frame,
//   and the frames it never saw are counted as dropped (the paper's protocol, SPEC section 4).
//   A stalled or broken stream is reopened with backoff until frames flow again or `give_up_s`
//   passes without one.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>

#include "aerolite/source_kind.h"

namespace aerolite {

struct SourceOptions {
  bool realtime = false;         // video files: emulate a live stream (paced at the file's fps, newest frame wins)
  double stall_timeout_s = 5.0;  // no frame for this long: the stream is stalled; reopen it
  double give_up_s = 60.0;       // no frame for this long despite reconnecting: the source has ended
  std::function<void(const std::string&)> log;  // reconnect / stall messages (default: stderr)
};

struct CapturedFrame {
  cv::Mat bgr;
  int64_t index = 0;      // capture index: frames read from the source so far, starting at 0
  double time_s = 0;      // media time: index / fps for files and images; seconds since start for live sources
  int64_t dropped = 0;    // frames captured since the previous handoff that inference never saw
};


class FrameSource {
 public:
  // Throws nn::Error naming the source when it cannot be opened.
  FrameSource(const std::string& src, SourceOptions opt = {});
  ~FrameSource();
  FrameSource(const FrameSource&) = delete;
  FrameSource& operator=(const FrameSource&) = delete;

  // The next frame to process: in order for offline sources, the newest one for real-time sources
  // (blocking until one arrives). False when the source has ended or stop becomes true.
  bool next(CapturedFrame& out, const std::atomic<bool>& stop);

  SourceKind kind() const { return kind_; }
  bool realtime() const { return realtime_; }
  double fps() const { return fps_; }
  int64_t captured() const { return captured_.load(); }
  int64_t dropped() const { return dropped_total_.load(); }
  int reconnects() const { return reconnects_.load(); }

 private:
  bool open_capture();
  void capture_loop();
  void log(const std::string& m) const;

  std::string src_;
  SourceOptions opt_;
  SourceKind kind_;
  bool realtime_ = false;
  std::vector<std::string> images_;
  size_t next_image_ = 0;
  cv::VideoCapture cap_;
  double fps_ = 25;

  // Real-time handoff: the capture thread overwrites `latest_`; next() takes it.
  std::thread thread_;
  std::mutex mu_;
  std::condition_variable cv_;
  CapturedFrame latest_;
  bool has_new_ = false, ended_ = false;
  std::atomic<bool> quit_{false};
  std::atomic<int64_t> captured_{0}, dropped_total_{0};
  std::atomic<int> reconnects_{0};
  int64_t unseen_ = 0;  // frames captured since the last handoff, minus the one handed out
};

}  // namespace aerolite
