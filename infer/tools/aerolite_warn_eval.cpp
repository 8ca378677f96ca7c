// aerolite-warn-eval: the warning system over simulated landing videos with ground truth
// (aerolite-synth landing), scored as in the paper: AWD, ACC and FPR overall and per stage P1-P5.
//   aerolite-warn-eval --landings DIR (--weights W.safetensors | --oracle) [--out DIR] [--realtime [--latency-ms X]]
//                      [--crop 640] [--imgsz N] [--delta 0.5] [--confirm 3] [--conf 0.25] [--iou 0.45]
//                      [--threads 2] [--save-videos] [--max-landings N] [--rule memory|paper] [--coast 0.5]
// Writes OUT/warning.md, OUT/warning.json, OUT/stage_compare.png, OUT/timelines.png (and with
// --save-videos OUT/<landing>.annotated.mp4); prints each alert as it fires and the table.
#include <nlohmann/json.hpp>

#include <atomic>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>

#include <opencv2/videoio.hpp>

#include "aerolite/cli.h"
#include "aerolite/deviation.h"
#include "aerolite/frame_pipeline.h"
#include "aerolite/infer_model.h"
#include "aerolite/landing_truth.h"
#include "aerolite/landing_memory.h"
#include "aerolite/warning_metrics.h"
#include "aerolite/warning_plots.h"
#include "aerolite/weights.h"
#include "nn/alloc_tuning.h"
#include "nn/atomic_file.h"
#include "nn/omp_wait.h"
#include "nn/safetensors.h"

using namespace aerolite;
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {
std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop = true; }

const char* const kAbout =
    "The warning system over simulated landing videos with ground truth (aerolite-synth landing), scored as in\n"
    "the paper: AWD, ACC and FPR overall and per stage P1-P5.\n"
    "  aerolite-warn-eval --landings DIR (--weights W.safetensors | --oracle) [options]";
const char* const kFooter =
    "Runs the warning system on every frame of the landing videos of DIR (landings.json, landing_NNN.mp4,\n"
    "landing_NNN.json) and scores it against their ground truth (warning.md, warning.json, stage_compare.png,\n"
    "timelines.png in --out). --realtime also scores the real-time protocol: a frame is processed only when the\n"
    "model is free, with the measured per-frame latency (or --latency-ms, e.g. a slower board). --oracle decides\n"
    "on the ground-truth instances instead of the model (Algorithm 1 with perfect perception: the ceiling the\n"
    "model is measured against). --rule memory (default): the decision remembers the landing's target (a lost\n"
    "nest is a deviation, brief misses are coasted on its track for up to --coast seconds); --rule paper:\n"
    "Algorithm 1 as published, frame by frame. The memory is reset at the start of every landing.";

struct Args {
  std::string landings, weights, out = "runs/warn";
  bool oracle = false, realtime = false, save_videos = false, quiet = false;
  double latency_ms = -1;
  int crop = 640, imgsz = 0, confirm = 3, threads = 2, max_landings = 0;
  double delta = 0.5, conf = 0.25, iou = 0.45, coast_s = 0.5;
  WarningRule rule = WarningRule::Memory;
};

const std::vector<std::string> kTruthClasses = {"nest", "qrcode", "house"};

json read_json(const fs::path& p) {
  std::ifstream f(p);
  if (!f) throw nn::Error(p.string() + ": cannot open");
  try {
    return json::parse(f);
  } catch (const std::exception& e) {
    throw nn::Error(p.string() + ": " + e.what());
  }
}

struct Evaluated {
  LandingRecord record;
  std::vector<FrameObservation> obs;  // per frame, what the decision saw (the real-time replay decides again)
  std::vector<double> latency_ms;
};

}  // namespace

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  nn::keep_freed_memory_for_reuse();
  Args a;
  CLI::App app{kAbout, "aerolite-warn-eval"};
  cli::setup(app, kFooter);
  app.add_option("--landings", a.landings, "Landing videos and their ground truth (aerolite-synth landing --out DIR)")
      ->type_name("DIR")
      ->required();
  auto* o_weights = app.add_option("--weights", a.weights, "Model weights")->type_name("W.safetensors");
  auto* o_oracle = app.add_flag("--oracle", a.oracle, "Decide on the ground-truth instances instead of the model");
  o_weights->excludes(o_oracle);
  app.add_option("--out", a.out, "Writes warning.md, warning.json and the plots here")->type_name("DIR");
  app.add_flag("--realtime", a.realtime, "Also score the real-time protocol");
  app.add_option("--latency-ms", a.latency_ms, "--realtime with this per-frame latency instead of the measured one (<0: measured)")
      ->type_name("X");
  app.add_option("--crop", a.crop, "Center crop side (the paper's 640)")->type_name("N");
  app.add_option("--imgsz", a.imgsz, "Model input size (0: the size the weights were trained at)")->type_name("N");
  app.add_option("--delta", a.delta, "Deviating iff the target's offset / nest length > D")->type_name("D");
  app.add_option("--confirm", a.confirm, "Frames a deviation must last before the alert")->type_name("N");
  app.add_option("--conf", a.conf, "Confidence threshold (NMS and the rule)")->type_name("C");
  app.add_option("--iou", a.iou, "NMS IoU")->type_name("I");
  app.add_option("--threads", a.threads, "Threads")->type_name("T");
  app.add_flag("--save-videos", a.save_videos, "Also write OUT/<landing>.annotated.mp4");
  app.add_option("--max-landings", a.max_landings, "Only the first N landings (0: all)")->type_name("N");
  cli::add_parsed(
      app, "--rule", [&a](const std::string& o, const std::string& v) { a.rule = parse_warning_rule(v, o); },
      "The decision: memory (remembers the landing's target) or paper (Algorithm 1 frame by frame)")
      ->type_name("memory|paper")
      ->default_str("memory");
  app.add_option("--coast", a.coast_s, "--rule memory: coast a missed target on its track for up to S seconds")->type_name("S");
  app.add_flag("--quiet", a.quiet, "No progress lines on stderr");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (a.weights.empty() && !a.oracle) return cli::usage_error(app, "give --weights W.safetensors or --oracle");
  try {
    const fs::path dir = a.landings;
    const json index = read_json(dir / "landings.json");
    if (index.value("format", "") != "aerolite-synth/landings")
      throw nn::Error((dir / "landings.json").string() + ": not an aerolite-synth landings index (\"format\")");
    if (index.contains("delta") && std::abs(index["delta"].get<double>() - a.delta) > 1e-9)
      std::fprintf(stderr, "aerolite-warn-eval: note: the ground truth was labelled with delta %.3f, the decision uses %.3f\n",
                   index["delta"].get<double>(), a.delta);

    std::unique_ptr<InferModel> model;
    std::unique_ptr<FramePipeline> pipe;
    ModelConfig cfg;
    DeviationConfig dc;
    dc.delta = a.delta;
    dc.confirm_frames = a.confirm;
    dc.min_score = static_cast<float>(a.conf);  // one threshold: what NMS keeps is what the rule sees
    dc.rule = a.rule;
    dc.coast_s = a.coast_s;
    dc.landing_reset_after_s = 0;  // each landing is reset explicitly
    if (a.coast_s < 0) throw nn::Error("--coast: must be >= 0 seconds");
    if (!a.oracle) {
      const ModelFile mf = load_model_file(a.weights);  // float or int8 (aerolite-quantize)
      cfg = mf.cfg;
      model = std::make_unique<InferModel>(make_infer_model(mf));
      if (mf.int8()) std::fprintf(stderr, "aerolite-warn-eval: int8 model, %d convs on the int8 path\n", model->int8_convs());
      NmsConfig nms;
      nms.conf = static_cast<float>(a.conf);
      nms.iou = static_cast<float>(a.iou);
      pipe = std::make_unique<FramePipeline>(*model, nms, dc, a.imgsz > 0 ? a.imgsz : cfg.imgsz, a.threads, a.crop);
    }
    fs::create_directories(a.out);
    std::signal(SIGINT, on_signal);
    std::signal(SIGTERM, on_signal);

    std::vector<Evaluated> evals;
    const auto& list = index.at("landings");
    const size_t n_land = a.max_landings > 0 ? std::min<size_t>(list.size(), a.max_landings) : list.size();
    for (size_t li = 0; li < n_land && !g_stop; ++li) {
      const json& entry = list[li];
      const fs::path ann_path = dir / entry.at("annotation").get<std::string>();
      const LandingTruth ann = load_landing_truth(ann_path.string(), kTruthClasses);
      const std::string name = fs::path(entry.at("video").get<std::string>()).stem().string();
      Evaluated ev;
      ev.record.name = name;
      ev.record.onset_s = ann.deviation_time;
      const int W = ann.width, H = ann.height;
      const auto& frames = ann.frames;
      cv::VideoCapture cap;
      if (!a.oracle) {
        const fs::path vp = dir / entry.at("video").get<std::string>();
        if (!cap.open(vp.string())) throw nn::Error(vp.string() + ": cannot open the video");
        pipe->reset_landing();
      }
      cv::VideoWriter writer;
      LandingMemory oracle_memory(dc);  // a new landing: nothing seen yet
      AlertConfirmer oracle_confirm(a.confirm);
      std::fprintf(stderr, "[%zu/%zu] %s: %zu frames, %s%s\n", li + 1, n_land, name.c_str(), frames.size(),
                   ev.record.onset_s ? "deviates at " : "does not deviate",
                   ev.record.onset_s ? (std::to_string(*ev.record.onset_s).substr(0, 5) + " s").c_str() : "");
      for (size_t fi = 0; fi < frames.size() && !g_stop; ++fi) {
        const LandingTruthFrame& f = frames[fi];
        const std::string where = ann_path.string() + " frame " + std::to_string(fi);
        FrameRecord rec;
        rec.time_s = f.t;
        rec.stage = f.stage;
        rec.gt_deviating = f.deviating;
        bool dev, fired;
        double lat = 0;
        std::string reason;
        FrameObservation obs;
        if (a.oracle) {
          obs = observe_ground_truth(f.instances, a.crop, a.crop,
                                     (W - a.crop) / 2.0f, (H - a.crop) / 2.0f);
          const Decision d = oracle_memory.decide(obs, rec.time_s);
          dev = d.deviating;
          fired = oracle_confirm.update(dev);
          reason = d.reason;
        } else {
          cv::Mat bgr;
          if (!cap.read(bgr) || bgr.empty())
            throw nn::Error(where + ": the video has fewer frames than its annotation (" + std::to_string(fi) + ")");
          FrameResult r = pipe->process(bgr, static_cast<int64_t>(fi), rec.time_s);
          dev = r.decision.deviating;
          fired = r.alert;
          obs = r.obs;
          lat = r.latency_ms;
          reason = r.decision.reason;
          if (a.save_videos) {
            const fs::path vo = fs::path(a.out) / (name + ".annotated.mp4");
            if (!writer.isOpened() && !writer.open(vo.string(), cv::VideoWriter::fourcc('m', 'p', '4', 'v'),
                                                   ann.fps, cv::Size(r.crop.cols, r.crop.rows)))
              throw nn::Error(vo.string() + ": cannot open a video writer");
            writer.write(annotate(r, cfg.names));
          }
        }
        rec.predicted = dev ? FramePrediction::Deviating : FramePrediction::NotDeviating;
        rec.alert_fired = fired;
        if (fired)
          std::printf("ALERT %s t=%.2fs (%s; true onset %s): %s\n", name.c_str(), rec.time_s, ("P" + std::to_string(f.stage)).c_str(),
                      ev.record.onset_s ? (std::to_string(*ev.record.onset_s).substr(0, 5) + " s").c_str() : "none", reason.c_str());
        std::fflush(stdout);
        ev.record.frames.push_back(rec);
        ev.obs.push_back(std::move(obs));
        ev.latency_ms.push_back(lat);
        if (!a.quiet && !a.oracle && (fi + 1) % 100 == 0)
          std::fprintf(stderr, "  %s %zu/%zu frames, %.0f ms/frame\n", name.c_str(), fi + 1, frames.size(), lat);
      }
      evals.push_back(std::move(ev));
    }
    if (g_stop) std::fprintf(stderr, "aerolite-warn-eval: interrupted; scoring the landings finished so far\n");
    if (evals.empty()) throw nn::Error("no landing evaluated");
    if (g_stop && evals.back().record.frames.size() < read_json(dir / list[evals.size() - 1].at("annotation").get<std::string>())["frames"].size())
      evals.pop_back();  // a half landing would bias the per-stage figures

    std::vector<LandingRecord> offline;
    double lat_sum = 0;
    int64_t lat_n = 0;
    for (const auto& e : evals) {
      offline.push_back(e.record);
      for (double v : e.latency_ms) lat_sum += v, ++lat_n;
    }
    const WarningMetrics m = compute_warning_metrics(offline);
    const std::string mode = std::string(a.oracle ? "oracle (ground-truth instances)" : "model " + a.weights) + ", rule " +
                             warning_rule_name(a.rule);
    std::string md = "# Warning metrics: " + mode + "\n\nEvery frame processed (offline).\n\n" + warning_metrics_markdown(m);
    json js = {{"mode", a.oracle ? "oracle" : "model"}, {"rule", warning_rule_name(a.rule)}, {"coast_s", a.coast_s},
               {"weights", a.weights}, {"landings_dir", a.landings},
               {"delta", a.delta}, {"confirm_frames", a.confirm}, {"crop", a.crop},
               {"mean_latency_ms", lat_n ? lat_sum / lat_n : 0.0}, {"offline", json::parse(warning_metrics_json(m))}};
    // every frame's decision (offline), one string per landing ('1': deviating): two models' runs compare frame by frame
    for (const auto& e : evals) {
      std::string d;
      for (const auto& f : e.record.frames) d += f.predicted == FramePrediction::Deviating ? '1' : '0';
      js["decisions"][e.record.name] = d;
    }
    plot_stage_compare((fs::path(a.out) / "stage_compare.png").string(), m, "Warning metrics per stage, " + std::string(a.oracle ? "oracle" : "model") + ", every frame");
    plot_timelines((fs::path(a.out) / "timelines.png").string(), offline);
    if (a.realtime) {
      std::vector<LandingRecord> rt;
      for (const auto& e : evals) {
        std::vector<double> times;
        for (const auto& f : e.record.frames) times.push_back(f.time_s);
        const RealtimeSchedule s = realtime_schedule(times, [&](int, int frame) {
          return a.latency_ms >= 0 ? a.latency_ms : e.latency_ms[frame];
        });
        LandingRecord r = e.record;
        // The memory sees only the processed frames (in order), as it would on the board.
        LandingMemory memory(dc);
        apply_realtime(s, [&](int frame) { return memory.decide(e.obs[frame], e.record.frames[frame].time_s).deviating; },
                       a.confirm, r.frames);
        rt.push_back(std::move(r));
      }
      const WarningMetrics mr = compute_warning_metrics(rt);
      char lat[96];
      if (a.latency_ms >= 0) std::snprintf(lat, sizeof lat, "a fixed latency of %.1f ms", a.latency_ms);
      else std::snprintf(lat, sizeof lat, "the measured latency (mean %.1f ms)", lat_n ? lat_sum / lat_n : 0.0);
      md += "\n\n## Real-time protocol\n\nFrames arriving while the model is busy are skipped, with " + std::string(lat) + ".\n\n" +
            warning_metrics_markdown(mr);
      js["realtime"] = json::parse(warning_metrics_json(mr));
      js["realtime_latency_ms"] = a.latency_ms >= 0 ? a.latency_ms : (lat_n ? lat_sum / lat_n : 0.0);
      plot_stage_compare((fs::path(a.out) / "stage_compare_realtime.png").string(), mr,
                         "Warning metrics per stage, real-time protocol (" + std::string(lat) + ")");
      plot_timelines((fs::path(a.out) / "timelines_realtime.png").string(), rt);
    }
    nn::write_file_atomic((fs::path(a.out) / "warning.md").string(), md, "aerolite-warn-eval");
    nn::write_file_atomic((fs::path(a.out) / "warning.json").string(), js.dump(2), "aerolite-warn-eval");
    std::printf("\n%s\n", md.c_str());
    std::fprintf(stderr, "aerolite-warn-eval: %zu landings; wrote %s/{warning.md,warning.json,stage_compare.png,timelines.png}%s%s\n",
                 evals.size(), a.out.c_str(), a.realtime ? " and the *_realtime.png plots" : "",
                 a.save_videos ? " and the annotated videos" : "");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-warn-eval: %s\n", e.what());
    return 1;
  }
  return 0;
}
