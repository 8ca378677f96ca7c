// aerolite-infer: the lean inference binary (links nn_core and the model definition only).
//   aerolite-infer --weights W.safetensors --input-tensor X.safetensors --dump-raw OUT.safetensors
//                  [--config CFG.json] [--threads T] [--no-fuse-bn]
//   aerolite-infer --weights W.safetensors --source IMAGE|FOLDER|VIDEO|CAMERA_INDEX|URL
//                  [--json-lines OUT.jsonl|-] [--save-video OUT.mp4] [--delta D] [--confirm N] [--conf C] [--iou I]
//                  (the landing deviation warning on every frame; needs the OpenCV build)
// Reads the tensor named "input" (B,3,H,W) and writes the raw head outputs "det.0", "det.1",
// "det.2" and (with the segmentation head) "seg". The model config comes from the weights file's
// metadata ("config"), or from --config.
#include <algorithm>
#include <cstdio>
#include <iostream>
#include <string>

#include "aerolite/infer_model.h"
#include "nn/alloc_tuning.h"
#include "nn/safetensors.h"
#ifdef AEROLITE_WITH_OPENCV
#include <filesystem>
#include <fstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "aerolite/frame_pipeline.h"
#endif

using namespace aerolite;

namespace {
void usage(std::FILE* f) {
  std::fprintf(f,
               "usage: aerolite-infer --weights W.safetensors --input-tensor X.safetensors --dump-raw OUT.safetensors\n"
               "                      [--config CFG.json] [--threads T] [--no-fuse-bn]\n"
               "  Runs the model on the tensor \"input\" (B,3,H,W; H, W multiples of 32) and writes the raw\n"
               "  outputs det.0, det.1, det.2 and seg (when the model has a segmentation head).\n"
               "       aerolite-infer --weights W.safetensors --source IMAGE|FOLDER|VIDEO|CAMERA_INDEX|URL\n"
               "                      [--json-lines OUT.jsonl|-] [--save-video OUT.mp4] [--imgsz 640]\n"
               "                      [--delta 0.5] [--confirm 3] [--conf 0.25] [--iou 0.45] [--threads T]\n"
               "  Center-crops every frame, detects and segments nest / QR code / houses, decides whether the\n"
               "  landing deviates (paper Algorithm 1) and writes one JSON line per frame (default: stdout).\n");
}
#ifdef AEROLITE_WITH_OPENCV
// Frames from an image, a folder of images, a video file, a camera index or a stream URL.
class FrameSource {
 public:
  explicit FrameSource(const std::string& src) : src_(src) {
    namespace fs = std::filesystem;
    auto is_image = [](const fs::path& p) {
      std::string e = p.extension().string();
      for (auto& c : e) c = static_cast<char>(std::tolower(c));
      return e == ".jpg" || e == ".jpeg" || e == ".png" || e == ".bmp";
    };
    if (fs::is_directory(src)) {
      for (const auto& e : fs::directory_iterator(src))
        if (e.is_regular_file() && is_image(e.path())) images_.push_back(e.path().string());
      std::sort(images_.begin(), images_.end());
      if (images_.empty()) throw nn::Error("--source " + src + ": no images in the folder");
    } else if (fs::is_regular_file(src) && is_image(src)) {
      images_.push_back(src);
    } else {
      const bool index = !src.empty() && std::all_of(src.begin(), src.end(), ::isdigit);
      if (index ? !cap_.open(std::stoi(src)) : !cap_.open(src))
        throw nn::Error("--source " + src + ": cannot open (not an image, folder, video, camera index or stream)");
      fps_ = cap_.get(cv::CAP_PROP_FPS);
      if (!(fps_ > 0)) fps_ = 25;
    }
  }
  // False at the end of the source.
  bool next(cv::Mat& frame, double& t) {
    if (!images_.empty() || !cap_.isOpened()) {
      if (k_ >= images_.size()) return false;
      frame = cv::imread(images_[k_], cv::IMREAD_COLOR);
      if (frame.empty()) throw nn::Error(images_[k_] + ": cannot decode");
      t = static_cast<double>(k_++);
      return true;
    }
    if (!cap_.read(frame) || frame.empty()) return false;
    t = static_cast<double>(k_++) / fps_;
    return true;
  }
  double fps() const { return fps_; }

 private:
  std::string src_;
  std::vector<std::string> images_;
  size_t k_ = 0;
  cv::VideoCapture cap_;
  double fps_ = 1;
};
#endif

int run_source(const InferModel& model, const ModelConfig& cfg, const std::string& source, const std::string& json_out,
               const std::string& video_out, int imgsz, double delta, int confirm, double conf, double iou, int threads) {
#ifdef AEROLITE_WITH_OPENCV
  if (imgsz <= 0 || imgsz % 32) throw nn::Error("--imgsz must be a positive multiple of 32");
  NmsConfig nms;
  nms.conf = static_cast<float>(conf);
  nms.iou = static_cast<float>(iou);
  DeviationConfig dc;
  dc.delta = delta;
  dc.confirm_frames = confirm;
  FramePipeline pipe(model, nms, dc, imgsz, threads);
  FrameSource src(source);
  std::ofstream file;
  if (json_out != "-") {
    file.open(json_out);
    if (!file) throw nn::Error("--json-lines " + json_out + ": cannot write");
  }
  std::ostream& out = json_out == "-" ? std::cout : file;
  cv::VideoWriter writer;
  cv::Mat frame;
  double t = 0;
  int64_t n = 0, alerts = 0;
  double total_ms = 0;
  while (src.next(frame, t)) {
    FrameResult r = pipe.process(frame, n, t);
    out << frame_json(r, cfg.names, source) << "\n" << std::flush;
    if (r.alert) {
      ++alerts;
      std::fprintf(stderr, "ALERT frame %lld t=%.2fs: %s\n", static_cast<long long>(n), t, r.decision.reason.c_str());
    }
    if (!video_out.empty()) {
      if (!writer.isOpened() &&
          !writer.open(video_out, cv::VideoWriter::fourcc('m', 'p', '4', 'v'), src.fps(), cv::Size(imgsz, imgsz)))
        throw nn::Error("--save-video " + video_out + ": cannot open a video writer");
      writer.write(annotate(r, cfg.names));
    }
    total_ms += r.latency_ms;
    ++n;
  }
  if (n == 0) throw nn::Error("--source " + source + ": no frames");
  std::fprintf(stderr, "aerolite-infer: %lld frames, %lld alerts, %.1f ms per frame\n", static_cast<long long>(n),
               static_cast<long long>(alerts), total_ms / n);
  return 0;
#else
  throw nn::Error("--source needs the OpenCV build (this binary is the minimal one)");
#endif
}

}  // namespace

int main(int argc, char** argv) {
  nn::keep_freed_memory_for_reuse();
  std::string weights, input, dump, config, source, json_out = "-", video_out;
  int threads = 2, imgsz = 640, confirm = 3;
  double delta = 0.5, conf = 0.25, iou = 0.45;
  bool fuse = true;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "aerolite-infer: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--weights") weights = next();
    else if (a == "--input-tensor") input = next();
    else if (a == "--dump-raw") dump = next();
    else if (a == "--config") config = next();
    else if (a == "--threads") threads = std::atoi(next().c_str());
    else if (a == "--no-fuse-bn") fuse = false;
    else if (a == "--source") source = next();
    else if (a == "--json-lines") json_out = next();
    else if (a == "--save-video") video_out = next();
    else if (a == "--imgsz") imgsz = std::atoi(next().c_str());
    else if (a == "--delta") delta = std::stod(next());
    else if (a == "--confirm") confirm = std::atoi(next().c_str());
    else if (a == "--conf") conf = std::stod(next());
    else if (a == "--iou") iou = std::stod(next());
    else if (a == "-h" || a == "--help") {
      usage(stdout);
      return 0;
    } else {
      std::fprintf(stderr, "aerolite-infer: unknown argument '%s'\n", a.c_str());
      usage(stderr);
      return 2;
    }
  }
  if (weights.empty() || (source.empty() && (input.empty() || dump.empty()))) {
    usage(stderr);
    return 2;
  }
  try {
    nn::TensorFile wf = nn::load_safetensors(weights);
    ModelConfig cfg;
    if (!config.empty()) {
      cfg = ModelConfig::load(config);
    } else if (wf.metadata.count("config")) {
      cfg = ModelConfig::from_json_text(wf.metadata.at("config"), weights + " (metadata \"config\")");
    } else {
      throw nn::Error(weights + ": no model config in the file's metadata; pass --config");
    }
    Graph g = build_graph(cfg);
    Weights w;
    for (auto& [name, t] : wf.tensors) w[name] = t;
    check_weights(g, w, weights);
    InferModel model(g, w, InferOptions{fuse});
    if (!source.empty()) return run_source(model, cfg, source, json_out, video_out, imgsz, delta, confirm, conf, iou, threads);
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
