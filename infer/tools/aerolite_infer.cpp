// aerolite-infer: the lean inference binary (links nn_core and the model definition only).
//   aerolite-infer --weights W.safetensors --input-tensor X.safetensors --dump-raw OUT.safetensors
//                  [--config CFG.json] [--threads T] [--no-fuse-bn]
//   aerolite-infer --weights W.safetensors --source IMAGE|FOLDER|VIDEO|CAMERA_INDEX|URL
//                  [--json-lines OUT.jsonl|-] [--save-video OUT.mp4] [--crop 640] [--imgsz N] [--delta D]
//                  [--confirm N] [--conf C] [--iou I] [--rule memory|paper] [--realtime] [--webhook URL] ...
//                  (the landing deviation warning on every frame; see --help). The minimal build
//                  (no OpenCV, e.g. the embedded preset; docs/EMBEDDED.md) takes images and folders
//                  of images only, decoded with stb_image, with the same crop, model, decision and JSON.
// Reads the tensor named "input" (B,3,H,W) and writes the raw head outputs "det.0", "det.1",
// "det.2" and (with the segmentation head) "seg". The model config comes from the weights file's
// metadata ("config"), or from --config.
#include <algorithm>
#include <cstdio>
#include <iostream>
#include <string>

#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <ctime>
#include <fstream>
#include <memory>

#include <nlohmann/json.hpp>

#include "aerolite/cli.h"
#include "aerolite/frame_core.h"
#include "aerolite/infer_model.h"
#include "aerolite/source_kind.h"
#include "nn/alloc_tuning.h"
#include "nn/omp_wait.h"
#include "nn/safetensors.h"
#ifdef AEROLITE_WITH_OPENCV
#include <opencv2/videoio.hpp>

#include "aerolite/frame_pipeline.h"
#include "aerolite/frame_source.h"
#endif
#ifdef AEROLITE_WITH_ALERTS
#include "aerolite/alerts.h"
#endif
#ifdef AEROLITE_WITH_CONSOLE
#include <mutex>
#include <thread>

#include "aerolite/console.h"
#include "aerolite/landing_truth.h"
#ifndef AEROLITE_WITH_ALERTS
namespace aerolite {
class AlertDispatcher;  // the console without the alert sinks (no libcurl/libmosquitto): acknowledgements stay local
}
#endif
#endif
#if !defined(AEROLITE_WITH_OPENCV) && defined(AEROLITE_WITH_STB)
#include <filesystem>

// The one translation unit with the stb_image implementation (JPEG, PNG, BMP only).
#define STB_IMAGE_IMPLEMENTATION
#define STBI_ONLY_JPEG
#define STBI_ONLY_PNG
#define STBI_ONLY_BMP
#define STBI_FAILURE_USERMSG
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wsign-compare"
#pragma GCC diagnostic ignored "-Wimplicit-fallthrough"
#pragma GCC diagnostic ignored "-Wunused-but-set-variable"
#include <stb_image.h>
#pragma GCC diagnostic pop
#endif

using namespace aerolite;

namespace {
const char* const kAbout =
    "The landing deviation warning on every frame of a source, or the raw model outputs of a tensor.\n"
    "  aerolite-infer --weights W.safetensors --source IMAGE|FOLDER|VIDEO|CAMERA_INDEX|URL [options]\n"
    "  aerolite-infer --weights W.safetensors --input-tensor X.safetensors --dump-raw OUT.safetensors";
const char* const kFooter =
    "--source: center-crops every frame (--crop, the paper's 640; resized to the model's --imgsz when it differs),\n"
    "detects and segments nest / QR code / houses, decides whether the landing deviates (paper Algorithm 1) and\n"
    "writes one JSON line per frame. --rule memory (the default) remembers the landing: once the nest or its QR\n"
    "code was seen, a frame without it is coasted on the target's track for up to --coast s, then the target is\n"
    "lost (a deviation); the memory is forgotten after --landing-reset-after s without the target (0 = never)\n"
    "and at the start of every source. --rule paper: Algorithm 1 frame by frame. Cameras and streams (and video\n"
    "files with --realtime) run in real time: the newest frame is processed, stale ones are dropped and counted;\n"
    "a stalled stream is reopened until --give-up seconds pass without a frame. Alerts go to stderr, to stdout as\n"
    "JSON (when frames go to a file), and to the webhook and MQTT broker without blocking inference; each is\n"
    "journaled to --alert-spool until delivered. SIGINT/SIGTERM stop cleanly (the video is finalised, pending\n"
    "alerts are flushed).\n"
    "--input-tensor: runs the model on the tensor \"input\" (B,3,H,W; H, W multiples of 32) and writes the raw\n"
    "outputs det.0, det.1, det.2 and seg (when the model has a segmentation head)."
#ifndef AEROLITE_WITH_OPENCV
#ifdef AEROLITE_WITH_STB
    "\nThis is the minimal build (no OpenCV): --source takes an image (.jpg .jpeg .png .bmp, decoded with\n"
    "stb_image) or a folder of them; videos, cameras, streams, --save-video and --webhook/--mqtt need the\n"
    "OpenCV build."
#else
    "\nThis is the minimal build without an image decoder: tensor mode only (no --source)."
#endif
#endif
    ;

#if defined(AEROLITE_WITH_OPENCV) || defined(AEROLITE_WITH_STB)
std::atomic<bool> g_stop{false};  // set by SIGINT/SIGTERM; the only state a signal handler may touch
extern "C" void on_signal(int) { g_stop = true; }

std::string utc_now_iso() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  const int ms = static_cast<int>(std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[64];
  std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday,
                tm.tm_hour, tm.tm_min, tm.tm_sec, ms);
  return buf;
}

// The alert event sent to stdout, the webhook and MQTT (docs/ALERTS.md).
std::string alert_json(const char* type, const FrameOutput& r, const std::string& source) {
  const Decision& d = r.decision;
  nlohmann::json j = {{"type", type},         {"source", source},   {"frame", r.index},
                      {"time", r.time_s},     {"wall_time", utc_now_iso()}, {"rule", case_name(d.rule)},
                      {"d_over_l", has_ratio(d) && std::isfinite(d.ratio) ? nlohmann::json(d.ratio) : nlohmann::json(nullptr)},
                      {"reason", d.reason},   {"latency_ms", std::round(r.latency_ms * 10) / 10}};
  return j.dump();
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[static_cast<size_t>(std::min<double>(v.size() - 1, std::floor(q * (v.size() - 1) + 0.5)))];
}
#endif

struct SourceArgs {
  std::string source, json_out = "-", video_out;
  int imgsz = 0, crop = 640;  // imgsz 0: the model config's (the training size)
  double delta = 0.5, conf = 0.25, iou = 0.45;
  int confirm = 3, threads = 2;
  WarningRule rule = WarningRule::Memory;
  double coast_s = 0.5, landing_reset_after_s = 30;
  bool realtime = false;
  double stall_timeout_s = 5, give_up_s = 60;
  std::string webhook, mqtt;  // "" = off
  std::string spool = "aerolite-undelivered-alerts.jsonl";
  double alert_drain_s = 5;
  std::string serve, serve_token, truth;  // the operator console; "" = off
  double serve_linger_s = 0;
};

#if defined(AEROLITE_WITH_OPENCV) || defined(AEROLITE_WITH_STB)
// What both --source paths (OpenCV and stb_image) set up the same way.
struct SourceSetup {
  int imgsz = 0;
  NmsConfig nms;
  DeviationConfig dc;
};
SourceSetup source_setup(const ModelConfig& cfg, const SourceArgs& a) {
  SourceSetup s;
  s.imgsz = a.imgsz > 0 ? a.imgsz : cfg.imgsz;  // default: the size the weights were trained at
  if (s.imgsz <= 0 || s.imgsz % 32) throw nn::Error("--imgsz " + std::to_string(s.imgsz) + " is not a positive multiple of 32");
  if (a.crop <= 0) throw nn::Error("--crop must be positive");
  s.nms.conf = static_cast<float>(a.conf);
  s.nms.iou = static_cast<float>(a.iou);
  s.dc.delta = a.delta;
  s.dc.confirm_frames = a.confirm;
  s.dc.min_score = static_cast<float>(a.conf);  // one threshold: what NMS keeps is what the rule sees
  if (a.coast_s < 0) throw nn::Error("--coast: must be >= 0 seconds");
  if (a.landing_reset_after_s < 0)
    throw nn::Error("--landing-reset-after: must be >= 0 seconds (0 = never)");
  s.dc.rule = a.rule;
  s.dc.coast_s = a.coast_s;
  s.dc.landing_reset_after_s = a.landing_reset_after_s;
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  return s;
}

// The frame JSON lines: to a file, or to stdout with "-".
class JsonLinesOut {
 public:
  explicit JsonLinesOut(const std::string& path) : to_stdout_(path == "-") {
    if (to_stdout_) return;
    file_.open(path);
    if (!file_) throw nn::Error("--json-lines " + path + ": cannot write");
  }
  std::ostream& stream() { return to_stdout_ ? std::cout : file_; }
  bool to_stdout() const { return to_stdout_; }

 private:
  bool to_stdout_;
  std::ofstream file_;
};
#endif

#if !defined(AEROLITE_WITH_OPENCV) && defined(AEROLITE_WITH_STB)
// The minimal build's --source: an image or a folder of images (the same files, order, frame
// index and time as FrameSource), decoded to RGB with stb_image, then FrameCore::process_frame
// (center crop, area resize, model, NMS, masks, Algorithm 1, alert confirmation) and the same
// JSON lines. Everything that needs OpenCV (or the alert clients) is refused by name.
std::vector<std::string> list_image_source(const std::string& src) {
  const SourceKind kind = classify_source(src);
  if (kind != SourceKind::Image && kind != SourceKind::Folder)
    throw nn::Error("--source " + src + ": a " + source_kind_name(kind) +
                    " needs the OpenCV build (this binary is the minimal one: images .jpg .jpeg .png .bmp and folders of them)");
  return list_source_images(src);
}

int run_source_images(const InferModel& model, const ModelConfig& cfg, const SourceArgs& a) {
  if (!a.video_out.empty())
    throw nn::Error("--save-video " + a.video_out + ": needs the OpenCV build (this binary is the minimal one: JSON lines only)");
  if (!a.webhook.empty() || !a.mqtt.empty())
    throw nn::Error("--webhook/--mqtt need the OpenCV build with libcurl and libmosquitto (this binary is the minimal one)");
  if (!a.serve.empty() || !a.truth.empty())
    throw nn::Error("--serve/--truth need the OpenCV build with cpp-httplib (this binary is the minimal one)");
  const std::vector<std::string> images = list_image_source(a.source);
  const SourceSetup setup = source_setup(cfg, a);
  const int imgsz = setup.imgsz;
  FrameCore core(model, setup.nms, setup.dc, imgsz, a.threads, a.crop);
  JsonLinesOut lines(a.json_out);
  std::ostream& out = lines.stream();
  std::fprintf(stderr, "aerolite-infer: %s %s (every frame; minimal build, stb_image), crop %d -> model %d, delta %.2f, confirm %d frames, rule %s\n",
               images.size() == 1 && !std::filesystem::is_directory(a.source) ? "image" : "folder", a.source.c_str(), a.crop,
               imgsz, a.delta, a.confirm, warning_rule_name(a.rule));
  int64_t n = 0, alerts_fired = 0;
  std::vector<double> lat;
  bool was_active = false;
  for (size_t i = 0; i < images.size() && !g_stop; ++i) {
    int w = 0, h = 0, comp = 0;
    std::unique_ptr<stbi_uc, void (*)(void*)> px(stbi_load(images[i].c_str(), &w, &h, &comp, 3), stbi_image_free);
    if (!px) throw nn::Error(images[i] + ": cannot decode the image (" + stbi_failure_reason() + ")");
    const int64_t index = static_cast<int64_t>(i);
    FrameOutput r = core.process_frame(px.get(), w, h, index, static_cast<double>(index));
    out << frame_json(r, cfg.names, a.source) << "\n" << std::flush;
    if (r.alert) {
      ++alerts_fired;
      std::fprintf(stderr, "ALERT frame %lld t=%.2fs: %s\n", static_cast<long long>(r.index), r.time_s, r.decision.reason.c_str());
      if (a.json_out != "-") std::cout << alert_json("deviation_alert", r, a.source) << "\n" << std::flush;
    } else if (was_active && !r.alert_active) {
      std::fprintf(stderr, "alert cleared at frame %lld t=%.2fs\n", static_cast<long long>(r.index), r.time_s);
      if (a.json_out != "-") std::cout << alert_json("alert_cleared", r, a.source) << "\n" << std::flush;
    }
    was_active = r.alert_active;
    lat.push_back(r.latency_ms);
    ++n;
  }
  const bool stopped = g_stop;
  double mean = 0;
  for (double v : lat) mean += v;
  mean = n ? mean / n : 0;
  std::fprintf(stderr,
               "aerolite-infer: %s%lld frames processed of %lld captured (0 dropped), %lld alerts; latency mean %.1f ms, "
               "p50 %.1f, p95 %.1f, max %.1f; 0 reconnects\n",
               stopped ? "stopped by signal; " : "", static_cast<long long>(n), static_cast<long long>(n),
               static_cast<long long>(alerts_fired), mean, percentile(lat, 0.5), percentile(lat, 0.95),
               lat.empty() ? 0.0 : *std::max_element(lat.begin(), lat.end()));
  return 0;
}
#endif

#ifdef AEROLITE_WITH_CONSOLE
std::mutex g_stdout_m;  // alert and acknowledgement lines on stdout: the main loop and the console's HTTP threads

// The acknowledgement of alert alert_id from the console (docs/ALERTS.md, "Acknowledgements"): on stderr, on
// stdout (when frames go to a file, as the alerts) and, journaled with the alert, to every sink.
AckResult acknowledge(AlertDispatcher* alerts, const SourceArgs& a, const std::string& alert_id,
                      const std::string& alert_json, const std::string& remote) {
  const nlohmann::json alert = nlohmann::json::parse(alert_json);
  nlohmann::json ack = {{"type", "ack"},        {"ack_of", alert_id},        {"source", a.source},
                        {"wall_time", utc_now_iso()}, {"by", "operator console"}, {"remote", remote},
                        {"alert", {{"type", alert.value("type", "")}, {"frame", alert.value("frame", nlohmann::json())},
                                   {"wall_time", alert.value("wall_time", "")}}}};
  AckResult r;
  r.json = ack.dump();
#ifdef AEROLITE_WITH_ALERTS
  if (alerts) r.ack_id = alerts->post_ack(r.json, alert_id);  // throws after shutdown: the page is told
#endif
  std::lock_guard<std::mutex> lock(g_stdout_m);
  std::fprintf(stderr, "ACK alert %s by the operator console (%s)%s\n", alert_id.c_str(), remote.c_str(),
               r.ack_id.empty() ? "" : (", sent as " + r.ack_id).c_str());
  if (a.json_out != "-") std::cout << r.json << "\n" << std::flush;
  return r;
}

std::unique_ptr<ConsoleServer> start_console(const SourceArgs& a, const ModelConfig& cfg, AlertDispatcher* alerts) {
  if (a.serve.empty()) {
    if (!a.serve_token.empty()) throw nn::Error("--serve-token needs --serve HOST:PORT");
    return nullptr;
  }
  ConsoleOptions o;
  o.bind = a.serve;
  o.token = a.serve_token;
  o.names = cfg.names;
  o.source = a.source;
  std::unique_ptr<ConsoleServer> c;
  try {
    c = std::make_unique<ConsoleServer>(o);
  } catch (const std::exception& e) {
    throw nn::Error(e.what());
  }
  c->set_ack_handler([alerts, &a](const std::string& id, const std::string& alert, const std::string& remote) {
    return acknowledge(alerts, a, id, alert, remote);
  });
  std::fprintf(stderr, "aerolite-infer: operator console at %s\n", c->url().c_str());
  return c;
}

// Per frame index, the landing stage of a truth file (aerolite-synth landing's landing_NNN.json); empty without one.
std::vector<int> load_stages(const std::string& path, const ModelConfig& cfg) {
  std::vector<int> stages;
  if (path.empty()) return stages;
  for (const LandingTruthFrame& f : load_landing_truth(path, cfg.names).frames) stages.push_back(f.stage);
  return stages;
}
#endif

int run_source(const InferModel& model, const ModelConfig& cfg, const SourceArgs& a) {
#ifdef AEROLITE_WITH_OPENCV
  const SourceSetup setup = source_setup(cfg, a);
  const int imgsz = setup.imgsz;
  FramePipeline pipe(model, setup.nms, setup.dc, imgsz, a.threads, a.crop);
#ifdef AEROLITE_WITH_ALERTS
  std::unique_ptr<AlertDispatcher> alerts;
  if (!a.webhook.empty() || !a.mqtt.empty()) alerts = std::make_unique<AlertDispatcher>(RetryPolicy{}, a.spool);
#endif
#ifdef AEROLITE_WITH_CONSOLE
  // Declared after the dispatcher, so it is destroyed first: its HTTP threads post acknowledgements to it.
#ifdef AEROLITE_WITH_ALERTS
  const std::unique_ptr<ConsoleServer> console = start_console(a, cfg, alerts.get());
#else
  const std::unique_ptr<ConsoleServer> console = start_console(a, cfg, nullptr);
#endif
  const std::vector<int> stages = load_stages(a.truth, cfg);
#ifdef AEROLITE_WITH_ALERTS
  if (console && alerts)  // before add_sink: the sinks' workers report to it
    alerts->set_delivery_observer([c = console.get()](const AlertDispatcher::DeliveryEvent& e) {
      c->delivery(e.alert_id, e.sink, e.delivered, e.error);
    });
#endif
#else
  if (!a.serve.empty() || !a.truth.empty())
    throw nn::Error("--serve/--truth need the build with cpp-httplib (libcpp-httplib-dev; scripts/setup.sh installs it)");
#endif
#ifdef AEROLITE_WITH_ALERTS
  if (alerts) {
    if (!a.webhook.empty()) {
      WebhookConfig wc;
      wc.url = a.webhook;
      alerts->add_sink(make_webhook_sink(wc));
    }
    if (!a.mqtt.empty()) alerts->add_sink(make_mqtt_sink(parse_mqtt_url(a.mqtt)));
  }
#ifdef AEROLITE_WITH_CONSOLE
  if (console && alerts) console->set_sinks(alerts->sink_names());
#endif
#else
  if (!a.webhook.empty() || !a.mqtt.empty())
    throw nn::Error("--webhook/--mqtt need the build with libcurl and libmosquitto (scripts/setup.sh installs them)");
#endif
  SourceOptions so;
  so.realtime = a.realtime;
  so.stall_timeout_s = a.stall_timeout_s;
  so.give_up_s = a.give_up_s;
  FrameSource src(a.source, so);
  JsonLinesOut lines(a.json_out);
  std::ostream& out = lines.stream();
  cv::VideoWriter writer;
  CapturedFrame cf;
  int64_t n = 0, alerts_fired = 0;
  std::vector<double> lat;
  bool was_active = false;
  std::fprintf(stderr, "aerolite-infer: %s %s (%s), crop %d -> model %d, delta %.2f, confirm %d frames, rule %s%s\n",
               source_kind_name(src.kind()), a.source.c_str(), src.realtime() ? "real time: newest frame, stale ones dropped" : "every frame",
               a.crop, imgsz, a.delta, a.confirm, warning_rule_name(a.rule), !a.webhook.empty() || !a.mqtt.empty() ? ", alerts to webhook/MQTT" : "");
  while (src.next(cf, g_stop)) {
    FrameResult r = pipe.process(cf.bgr, cf.index, cf.time_s);
    r.dropped = cf.dropped;
    out << frame_json(r, cfg.names, a.source) << "\n" << std::flush;
#ifdef AEROLITE_WITH_CONSOLE
    if (console)
      console->publish(r, src.captured(), src.dropped(),
                       r.index < static_cast<int64_t>(stages.size()) ? stages[static_cast<size_t>(r.index)] : 0);
#endif
    auto send = [&](const char* type) {
      const std::string j = alert_json(type, r, a.source);
      std::string id;  // the alert's journal id, "" without sinks
      {
#ifdef AEROLITE_WITH_CONSOLE
        std::lock_guard<std::mutex> lock(g_stdout_m);
#endif
        if (a.json_out != "-") std::cout << j << "\n" << std::flush;  // frames go to the file: alerts still reach stdout
      }
#ifdef AEROLITE_WITH_ALERTS
      if (alerts) id = alerts->post(j);
#endif
#ifdef AEROLITE_WITH_CONSOLE
      if (console) console->add_alert(id, j);
#endif
      (void)id;
    };
    if (r.alert) {
      ++alerts_fired;
      std::fprintf(stderr, "ALERT frame %lld t=%.2fs: %s\n", static_cast<long long>(r.index), r.time_s, r.decision.reason.c_str());
      send("deviation_alert");
    } else if (was_active && !r.alert_active) {
      std::fprintf(stderr, "alert cleared at frame %lld t=%.2fs\n", static_cast<long long>(r.index), r.time_s);
      send("alert_cleared");
    }
    was_active = r.alert_active;
    if (!a.video_out.empty()) {
      if (!writer.isOpened() &&
          !writer.open(a.video_out, cv::VideoWriter::fourcc('m', 'p', '4', 'v'), src.fps(), cv::Size(imgsz, imgsz)))
        throw nn::Error("--save-video " + a.video_out + ": cannot open a video writer");
      writer.write(annotate(r, cfg.names));
    }
    lat.push_back(r.latency_ms);
    ++n;
  }
  writer.release();  // finalises the container even after a signal
#ifdef AEROLITE_WITH_CONSOLE
  if (console) {
    if (a.serve_linger_s > 0 && !g_stop) {
      std::fprintf(stderr, "aerolite-infer: the source ended; serving the console for %.0f s more (SIGINT ends it)\n", a.serve_linger_s);
      const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(a.serve_linger_s);
      while (!g_stop && std::chrono::steady_clock::now() < until) std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    console->stop();  // before the dispatcher shuts down: no acknowledgement can come after it
    const ConsoleServer::Stats cs = console->stats();
    std::fprintf(stderr, "aerolite-infer: console: %lld frames published, %lld drawn and encoded, %lld sent, %lld skipped by slow clients\n",
                 static_cast<long long>(cs.published), static_cast<long long>(cs.encoded), static_cast<long long>(cs.sent),
                 static_cast<long long>(cs.skipped));
  }
#endif
  const bool stopped = g_stop;
  std::string nobody_warned;  // set when alerts were posted and no sink took one: an error after the summary
#ifdef AEROLITE_WITH_ALERTS
  if (alerts) {
    alerts->shutdown(a.alert_drain_s);
    // Only the sinks that were configured: stats() throws for the others (--mqtt alone used to exit 1 here).
    int64_t posted = 0, delivered = 0;
    for (const std::string& s : alerts->sink_names()) {
      const auto st = alerts->stats(s);
      posted += st.posted, delivered += st.delivered;
      if (st.posted) std::fprintf(stderr, "aerolite-infer: alerts via %s: %lld posted, %lld delivered, %lld failed attempts, %lld spooled to %s\n", s.c_str(),
                                  static_cast<long long>(st.posted), static_cast<long long>(st.delivered),
                                  static_cast<long long>(st.failed_attempts), static_cast<long long>(st.spooled), a.spool.c_str());
    }
    // Alerts that reached nobody: the operator was never warned, so the run did not do its job.
    if (posted > 0 && delivered == 0)
      nobody_warned = "no alert reached any sink (" + std::to_string(posted) + " posted, 0 delivered" +
                      (a.spool.empty() ? "" : "; undelivered ones are in the spool " + a.spool) + ")";
  }
#endif
  if (n == 0 && !stopped) throw nn::Error("--source " + a.source + ": no frames");
  double mean = 0;
  for (double v : lat) mean += v;
  mean = n ? mean / n : 0;
  std::fprintf(stderr,
               "aerolite-infer: %s%lld frames processed of %lld captured (%lld dropped), %lld alerts; latency mean %.1f ms, "
               "p50 %.1f, p95 %.1f, max %.1f; %d reconnects\n",
               stopped ? "stopped by signal; " : "", static_cast<long long>(n), static_cast<long long>(src.captured()),
               static_cast<long long>(src.dropped()), static_cast<long long>(alerts_fired), mean, percentile(lat, 0.5),
               percentile(lat, 0.95), lat.empty() ? 0.0 : *std::max_element(lat.begin(), lat.end()), src.reconnects());
  if (!nobody_warned.empty()) throw nn::Error(nobody_warned);
  return 0;
#elif defined(AEROLITE_WITH_STB)
  return run_source_images(model, cfg, a);
#else
  (void)model, (void)cfg, (void)a;
  throw nn::Error("--source needs the OpenCV build (this binary is the minimal one)");
#endif
}

}  // namespace

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  nn::keep_freed_memory_for_reuse();
  std::string weights, input, dump, config;
  SourceArgs sa;
  bool no_fuse = false;
  CLI::App app{kAbout, "aerolite-infer"};
  cli::setup(app, kFooter);
  cli::add_options_file(app);
  app.add_option("--weights", weights, "Model weights")->type_name("W.safetensors")->required();
  app.add_option("--config", config, "Model config (default: the one in the weights' metadata)")->type_name("CFG.json");
  app.add_option("--threads", sa.threads, "Threads")->type_name("T");
  app.add_flag("--no-fuse-bn", no_fuse, "Without the load-time layer fusions (BN folding, weight packing)");
  auto* o_input = app.add_option("--input-tensor", input, "Tensor mode: the safetensors file with \"input\" (B,3,H,W)")
                      ->type_name("X.safetensors");
  auto* o_dump = app.add_option("--dump-raw", dump, "Tensor mode: write the raw head outputs here")->type_name("OUT.safetensors");
  o_input->needs(o_dump);
  o_dump->needs(o_input);
  app.add_option("--source", sa.source, "Frames: an image, a folder of images, a video, a camera index or a stream URL")
                       ->type_name("SOURCE")
                       ->excludes(o_input);
  app.add_option("--json-lines", sa.json_out, "One JSON line per frame to this file, - for stdout")->type_name("OUT.jsonl|-");
  app.add_option("--save-video", sa.video_out, "Write the annotated frames as a video")->type_name("OUT.mp4");
  app.add_option("--crop", sa.crop, "Center crop side (the paper's 640)")->type_name("N");
  app.add_option("--imgsz", sa.imgsz, "Model input size (0: the size the weights were trained at)")->type_name("N");
  app.add_option("--delta", sa.delta, "Deviating iff the target's offset / nest length > D")->type_name("D");
  app.add_option("--confirm", sa.confirm, "Frames a deviation must last before the alert")->type_name("N");
  app.add_option("--conf", sa.conf, "Confidence threshold (NMS and the rule)")->type_name("C");
  app.add_option("--iou", sa.iou, "NMS IoU")->type_name("I");
  cli::add_parsed(
      app, "--rule", [&sa](const std::string& o, const std::string& v) { sa.rule = parse_warning_rule(v, o); },
      "The decision: memory (remembers the landing's target) or paper (Algorithm 1 frame by frame)")
      ->type_name("memory|paper")
      ->default_str("memory");
  app.add_option("--coast", sa.coast_s, "--rule memory: coast a missed target on its track for up to S seconds")->type_name("S");
  app.add_option("--landing-reset-after", sa.landing_reset_after_s,
                 "--rule memory: forget the landing after S seconds without the target (0 = never)")
      ->type_name("S");
  app.add_flag("--realtime", sa.realtime, "Video files too in real time (the newest frame; stale ones dropped)");
  app.add_option("--stall-timeout", sa.stall_timeout_s, "Reopen a stream after S seconds without a frame")->type_name("S");
  app.add_option("--give-up", sa.give_up_s, "Stop after S seconds without a frame")->type_name("S");
  app.add_option("--webhook", sa.webhook, "POST every alert to this URL (docs/ALERTS.md)")->type_name("URL");
  app.add_option("--mqtt", sa.mqtt, "Publish every alert to this broker and topic")->type_name("mqtt://[user:pass@]host[:port]/topic");
  app.add_option("--alert-spool", sa.spool, "Journal of the alerts not yet delivered")->type_name("FILE");
  app.add_option("--alert-drain", sa.alert_drain_s, "At the end, wait up to S seconds for pending alerts")->type_name("S");
  app.add_option("--serve", sa.serve, "Serve the operator console here (docs/WARNING.md); a non-loopback address needs --serve-token")
      ->type_name("HOST:PORT");
  app.add_option("--serve-token", sa.serve_token, "Every console request must carry this token (Bearer header or ?token=)")
      ->type_name("T");
  app.add_option("--serve-linger", sa.serve_linger_s, "Keep serving the console S seconds after the source ends")->type_name("S");
  app.add_option("--truth", sa.truth, "The landing's truth file (aerolite-synth landing): the console shows the stage")
      ->type_name("LANDING.json");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (sa.source.empty() && input.empty())
    return cli::usage_error(app, "give --source SOURCE, or --input-tensor X.safetensors --dump-raw OUT.safetensors");
  const int threads = sa.threads;
  const bool fuse = !no_fuse;
  try {
    const ModelFile mf = load_model_file(weights, config);  // float or int8 (.int8.safetensors: aerolite-quantize)
    const ModelConfig& cfg = mf.cfg;
    const Graph& g = mf.graph;
    InferOptions io;
    io.fuse_bn = fuse;
    const InferModel model = make_infer_model(mf, io);
    if (mf.int8())
      std::fprintf(stderr, "aerolite-infer: int8 model, %d convs on the int8 path (%s kernel)\n", model.int8_convs(),
                   nn::int8_kernel_name(nn::int8_kernel_best()));
    if (!sa.source.empty()) return run_source(model, cfg, sa);
    nn::TensorFile in = nn::load_safetensors(input);
    const nn::Tensor& x = in.get("input");
    NN_CHECK(x.dim() == 4 && x.size(1) == 3, input + ": tensor \"input\" must be (B,3,H,W), got " + x.str());
    nn::Context ctx(threads);
    auto outs = model.run(ctx, x);
    std::map<std::string, nn::Tensor> out;
    for (size_t i = 0; i < outs.size(); ++i) out[g.output_names[i]] = outs[i];
    nn::save_safetensors(dump, out, {{"config", cfg.to_json_text()}});
    std::fprintf(stderr, "aerolite-infer: wrote %s (", dump.c_str());
    for (size_t i = 0; i < outs.size(); ++i)
      std::fprintf(stderr, "%s%s %s", i ? ", " : "", g.output_names[i].c_str(), nn::shape_str(outs[i].shape()).c_str());
    std::fprintf(stderr, ")\n");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-infer: %s\n", e.what());
    return 1;
  }
  return 0;
}
