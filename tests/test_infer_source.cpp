// aerolite-infer --source: frames from a folder of images and from a video file go through the
// warning pipeline and come out as one JSON line per frame, plus an annotated video.
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>
#include <sys/wait.h>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <thread>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "aerolite/frame_pipeline.h"
#include "aerolite/frame_source.h"
#include "aerolite/weights.h"

using namespace aerolite;
namespace fs = std::filesystem;

namespace {
std::vector<nlohmann::json> read_lines(const fs::path& p) {
  std::vector<nlohmann::json> v;
  std::ifstream f(p);
  for (std::string line; std::getline(f, line);) v.push_back(nlohmann::json::parse(line));
  return v;
}
}  // namespace

TEST_CASE("aerolite-infer --source writes one JSON line per frame and an annotated video", "[infer][cli]") {
  const fs::path dir = fs::temp_directory_path() / "aerolite_infer_source";
  fs::remove_all(dir);
  fs::create_directories(dir / "frames");
  ModelConfig cfg;
  cfg.width_multiple = 0.0625;
  cfg.imgsz = 128;
  Graph g = build_graph(cfg);
  nn::Context ctx(1, 9);
  save_weights((dir / "w.safetensors").string(), g, init_weights(g, ctx));
  // 5 frames of 200x150 (larger than the 128 crop: center-cropped) as PNGs and as a video.
  cv::VideoWriter vw((dir / "in.avi").string(), cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 10, cv::Size(200, 150));
  REQUIRE(vw.isOpened());
  for (int i = 0; i < 5; ++i) {
    cv::Mat f(150, 200, CV_8UC3, cv::Scalar(60, 120, 60));
    cv::rectangle(f, cv::Rect(70 + 5 * i, 60, 40, 20), cv::Scalar(245, 245, 245), cv::FILLED);
    char name[32];
    std::snprintf(name, sizeof name, "%03d.png", i);
    cv::imwrite((dir / "frames" / name).string(), f);
    vw.write(f);
  }
  vw.release();
  const std::string bin = AEROLITE_INFER_BIN;
  for (const char* src : {"frames", "in.avi"}) {
    INFO("source " << src);
    const fs::path jl = dir / (std::string(src) + ".jsonl"), av = dir / (std::string(src) + ".annotated.mp4");
    const std::string cmd = bin + " --weights " + (dir / "w.safetensors").string() + " --source " + (dir / src).string() +
                            " --crop 128 --imgsz 128 --json-lines " + jl.string() + " --save-video " + av.string() +
                            " --confirm 2 --threads 1 2>/dev/null";
    REQUIRE(std::system(cmd.c_str()) == 0);
    auto lines = read_lines(jl);
    REQUIRE(lines.size() == 5);
    int alerts = 0;
    for (size_t i = 0; i < lines.size(); ++i) {
      const auto& l = lines[i];
      CHECK(l["frame"] == static_cast<int>(i));
      CHECK(l["type"] == "frame");
      for (const char* k : {"dropped", "crop", "detections", "deviating", "rule", "target", "alert", "alert_active", "latency_ms", "time"})
        CHECK(l.contains(k));
      alerts += l["alert"].get<bool>();
      // Untrained weights find nothing above 0.25: Algorithm 1 says deviating, and the confirmed
      // alert fires once, on the second frame (confirm 2).
      CHECK(l["rule"] == "nothing");
      CHECK(l["deviating"] == true);
      CHECK(l["alert"] == (i == 1));
    }
    CHECK(alerts == 1);
    cv::VideoCapture cap(av.string());
    REQUIRE(cap.isOpened());
    CHECK(static_cast<int>(cap.get(cv::CAP_PROP_FRAME_COUNT)) == 5);
    CHECK(static_cast<int>(cap.get(cv::CAP_PROP_FRAME_WIDTH)) == 128);
  }
  // A source that does not exist is refused by name.
  const std::string bad = bin + " --weights " + (dir / "w.safetensors").string() + " --source " + (dir / "nope.mp4").string() +
                          " > " + (dir / "err.txt").string() + " 2>&1";
  CHECK(std::system(bad.c_str()) != 0);
  std::ifstream e(dir / "err.txt");
  std::string msg((std::istreambuf_iterator<char>(e)), std::istreambuf_iterator<char>());
  CHECK(msg.find("nope.mp4") != std::string::npos);
  fs::remove_all(dir);
}

#ifdef AEROLITE_INFER_HAS_ALERTS
TEST_CASE("aerolite-infer with only --mqtt or only --webhook reports that sink and exits 1 when it took no alert", "[infer][cli][alerts]") {
  // Used to fail after the run ("no sink named 'webhook'"): the summary asked for both sinks' stats. With the
  // sink unreachable the alert reaches nobody: exit 1 with the reason (issue 23), the alert spooled.
  const fs::path dir = fs::temp_directory_path() / "aerolite_infer_one_sink";
  fs::remove_all(dir);
  fs::create_directories(dir / "frames");
  ModelConfig cfg;
  cfg.width_multiple = 0.0625;
  cfg.imgsz = 64;
  Graph g = build_graph(cfg);
  nn::Context ctx(1, 9);
  save_weights((dir / "w.safetensors").string(), g, init_weights(g, ctx));
  for (int i = 0; i < 3; ++i) cv::imwrite((dir / "frames" / (std::to_string(i) + ".png")).string(), cv::Mat(64, 64, CV_8UC3, cv::Scalar(90, 90, 90)));
  // Nothing listens on port 9 of 127.0.0.1: delivery fails at once and the alert stays spooled.
  for (const std::string sink : {"--mqtt mqtt://127.0.0.1:9/aerolite", "--webhook http://127.0.0.1:9/hook"}) {
    INFO(sink);
    const fs::path spool = dir / "spool.jsonl", err = dir / "err.txt";
    fs::remove(spool);
    const std::string cmd = std::string(AEROLITE_INFER_BIN) + " --weights " + (dir / "w.safetensors").string() + " --source " +
                            (dir / "frames").string() + " --crop 64 --confirm 2 --threads 1 --json-lines " +
                            (dir / "out.jsonl").string() + " " + sink + " --alert-spool " + spool.string() +
                            " --alert-drain 0 > /dev/null 2> " + err.string();
    const int rc = std::system(cmd.c_str());
    std::ifstream e(err);
    const std::string msg((std::istreambuf_iterator<char>(e)), std::istreambuf_iterator<char>());
    INFO(msg);
    CHECK(WIFEXITED(rc));
    CHECK(WEXITSTATUS(rc) == 1);
    CHECK(msg.find("no sink named") == std::string::npos);
    CHECK(msg.find("no alert reached any sink (1 posted, 0 delivered") != std::string::npos);
    CHECK(msg.find("1 posted") != std::string::npos);  // the one alert (untrained weights: "nothing", confirm 2)
    CHECK(fs::exists(spool));                         // undelivered, kept for the next run
  }
  // A source without a single frame did nothing useful: exit 1 naming it.
  fs::create_directories(dir / "empty");
  const std::string cmd = std::string(AEROLITE_INFER_BIN) + " --weights " + (dir / "w.safetensors").string() + " --source " +
                          (dir / "empty").string() + " --crop 64 --threads 1 --json-lines " + (dir / "none.jsonl").string() +
                          " > /dev/null 2> " + (dir / "err.txt").string();
  const int rc = std::system(cmd.c_str());
  std::ifstream e(dir / "err.txt");
  const std::string msg((std::istreambuf_iterator<char>(e)), std::istreambuf_iterator<char>());
  INFO(msg);
  CHECK(WIFEXITED(rc));
  CHECK(WEXITSTATUS(rc) == 1);
  CHECK(msg.find((dir / "empty").string()) != std::string::npos);
  fs::remove_all(dir);
}
#endif

TEST_CASE("center crop for frames larger and smaller than the model input", "[infer]") {
  cv::Mat big(720, 1280, CV_8UC3, cv::Scalar(0, 0, 0));
  big.at<cv::Vec3b>(360, 640) = cv::Vec3b(255, 255, 255);  // the frame's center pixel
  cv::Mat c = center_crop_or_pad(big, 640);
  CHECK(c.size() == cv::Size(640, 640));
  CHECK(c.at<cv::Vec3b>(320, 320) == cv::Vec3b(255, 255, 255));
  cv::Mat small(100, 200, CV_8UC3, cv::Scalar(10, 20, 30));
  cv::Mat p = center_crop_or_pad(small, 128);
  CHECK(p.at<cv::Vec3b>(0, 64) == cv::Vec3b(114, 114, 114));  // padded rows
  CHECK(p.at<cv::Vec3b>(64, 64) == cv::Vec3b(10, 20, 30));
}

TEST_CASE("real-time source hands out the newest frame and counts the dropped ones", "[infer][stream]") {
  // A 30 fps video file played with realtime=true behaves like a camera; a consumer that needs
  // 100 ms per frame can take only every third or fourth frame, the rest are dropped.
  const fs::path dir = fs::temp_directory_path() / "aerolite_realtime_source";
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string video = (dir / "v.avi").string();
  {
    cv::VideoWriter vw(video, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 30, cv::Size(64, 48));
    REQUIRE(vw.isOpened());
    for (int i = 0; i < 30; ++i) vw.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar(i * 8, 0, 0)));
  }
  SourceOptions so;
  so.realtime = true;
  so.log = [](const std::string&) {};
  FrameSource src(video, so);
  REQUIRE(src.realtime());
  std::atomic<bool> stop{false};
  CapturedFrame f;
  std::vector<int64_t> idx;
  int64_t dropped_sum = 0;
  while (src.next(f, stop)) {
    idx.push_back(f.index);
    dropped_sum += f.dropped;
    // The pixel identifies the frame: the handed-out image is the one the index says.
    CHECK(static_cast<int>(f.bgr.at<cv::Vec3b>(24, 32)[0]) == Approx(f.index * 8).margin(6));
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  REQUIRE(idx.size() >= 5);
  CHECK(idx.size() <= 15);  // 1 s of video at 100 ms per frame: about 10 processed
  for (size_t i = 1; i < idx.size(); ++i) CHECK(idx[i] > idx[i - 1]);
  CHECK(src.captured() == 30);
  CHECK(dropped_sum == src.dropped());
  CHECK(static_cast<int64_t>(idx.size()) + src.dropped() == src.captured());
  CHECK(src.dropped() >= 10);
  fs::remove_all(dir);
}

TEST_CASE("offline video source hands out every frame in order", "[infer][stream]") {
  const fs::path dir = fs::temp_directory_path() / "aerolite_offline_source";
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string video = (dir / "v.avi").string();
  {
    cv::VideoWriter vw(video, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 30, cv::Size(64, 48));
    REQUIRE(vw.isOpened());
    for (int i = 0; i < 12; ++i) vw.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar(i * 20, 0, 0)));
  }
  FrameSource src(video);
  CHECK_FALSE(src.realtime());
  std::atomic<bool> stop{false};
  CapturedFrame f;
  int64_t n = 0;
  while (src.next(f, stop)) {
    CHECK(f.index == n);
    CHECK(f.dropped == 0);
    CHECK(f.time_s == Approx(n / 30.0));
    ++n;
  }
  CHECK(n == 12);
  CHECK_THROWS_WITH(FrameSource((dir / "missing.mp4").string()), Catch::Contains("missing.mp4"));
  fs::remove_all(dir);
}
