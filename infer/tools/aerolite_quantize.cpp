// aerolite-quantize: post-training int8 quantization of a float model with calibration images.
//   aerolite-quantize --weights W.safetensors --calib DIR_OR_COCO [--n 200] [--method minmax|percentile]
//                     [--percentile 99.99] [--keep-float N] [--crop 640] [--imgsz N] [--threads 2] --out W.int8.safetensors
// The calibration images go through the warning system's crop + resize (model_input_rgb) and the
// float model; the scheme and the file are described in aerolite/quant.h.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "aerolite/calibrate.h"
#include "aerolite/cli.h"
#include "aerolite/frame_core.h"
#include "aerolite/frame_pipeline.h"
#include "aerolite/infer_model.h"
#include "aerolite/quant.h"
#include "nn/alloc_tuning.h"
#include "nn/omp_wait.h"
#include "nn/safetensors.h"

using namespace aerolite;
namespace fs = std::filesystem;

namespace {

const char* const kAbout =
    "Post-training int8 quantization: BN folded, per-output-channel symmetric int8 weights, each quantized\n"
    "conv's input as u8 with a zero point from calibration images.\n"
    "  aerolite-quantize --weights W.safetensors --calib DIR_OR_COCO --out W.int8.safetensors [options]";
const char* const kFooter =
    "--calib: a folder of images, or a COCO dataset folder (its images/train/, else images/): the first --n images in\n"
    "name order; or a video, or a folder of videos (aerolite-synth landing): --n frames spread evenly over them. They\n"
    "are cropped and resized as the warning system does (--crop, --imgsz: default the model's size)\n"
    "and run through the float model. --method minmax (default): each input's range is the min and max seen;\n"
    "percentile: the (100 - P)-th and P-th percentiles (--percentile P), which clips rare outliers (on the shipped\n"
    "model it clipped the QR codes' strong activations: docs/PERFORMANCE.md). The float layers are stored as\n"
    "float16 when that is lossless (weights that came from a float16 file), else float32. The deformable convs and\n"
    "the convs predicting their offsets stay float (--int8-deform: those on int8 too, the bilinear sampling still\n"
    "float; such a file cannot be exported to ONNX). --keep-float N leaves float the N\n"
    "convs whose int8 error alone moves the model's outputs most (measured on the first 32 images). aerolite-infer,\n"
    "aerolite-warn-eval, aerolite-val and aerolite-bench run the written file on the int8 path (docs/PERFORMANCE.md).";

struct Args {
  std::string weights, calib, out, method = "minmax";
  int n = 200, crop = 640, imgsz = 0, threads = 2, keep_float = 0;
  double percentile = 99.99;
  bool int8_deform = false;
};

bool has_extension(const fs::path& p, std::initializer_list<const char*> exts) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  for (const char* x : exts)
    if (e == x) return true;
  return false;
}
bool is_image(const fs::path& p) { return has_extension(p, {".png", ".jpg", ".jpeg", ".bmp"}); }
bool is_video(const fs::path& p) { return has_extension(p, {".mp4", ".avi", ".mkv", ".mov"}); }

// The calibration images: the first n image files of a folder (or of a COCO dataset's images/train/,
// images/) in name order, read when asked for; or n frames spread evenly over a video or a folder of
// videos (aerolite-synth landing), decoded here, as the model sees them.
class CalibSource {
 public:
  CalibSource(const std::string& calib, int n, int crop, int imgsz) : crop_(crop), imgsz_(imgsz) {
    fs::path dir = calib;
    if (fs::is_regular_file(dir) && is_video(dir)) {
      read_videos({dir}, n);
      return;
    }
    if (!fs::is_directory(dir)) throw nn::Error("--calib " + calib + ": not a folder or a video");
    for (const char* sub : {"images/train", "images"})
      if (fs::is_directory(dir / sub)) {
        dir /= sub;
        break;
      }
    std::vector<fs::path> videos;
    for (const auto& e : fs::directory_iterator(dir)) {
      if (e.is_regular_file() && is_image(e.path())) images_.push_back(e.path());
      if (e.is_regular_file() && is_video(e.path())) videos.push_back(e.path());
    }
    std::sort(images_.begin(), images_.end());
    std::sort(videos.begin(), videos.end());
    if (images_.empty() && !videos.empty()) read_videos(videos, n);
    if (images_.empty() && frames_.empty())
      throw nn::Error("--calib " + calib + ": no images (.png, .jpg, .bmp) or videos (.mp4, .avi, .mkv) in " + dir.string());
    if (static_cast<int>(images_.size()) > n) images_.resize(static_cast<size_t>(n));
  }
  int size() const { return static_cast<int>(images_.empty() ? frames_.size() : images_.size()); }
  std::string kind() const { return images_.empty() ? "video frames" : "images"; }
  // image i as the model input (1,3,imgsz,imgsz)
  nn::Tensor input(int i) const {
    if (!frames_.empty()) return rgb_to_input(frames_[static_cast<size_t>(i)].data, imgsz_);
    const std::string path = images_[static_cast<size_t>(i)].string();
    const cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
    if (bgr.empty()) throw nn::Error("--calib: cannot read image " + path);
    return rgb_to_input(model_input_rgb(bgr, crop_, imgsz_).data, imgsz_);
  }

 private:
  void read_videos(const std::vector<fs::path>& videos, int n) {
    int64_t total = 0;
    for (const fs::path& v : videos) {
      cv::VideoCapture cap(v.string());
      if (!cap.isOpened()) throw nn::Error("--calib: cannot open the video " + v.string());
      total += static_cast<int64_t>(cap.get(cv::CAP_PROP_FRAME_COUNT));
    }
    const int64_t step = std::max<int64_t>(1, total / n);
    int64_t index = 0;
    for (const fs::path& v : videos) {
      cv::VideoCapture cap(v.string());
      cv::Mat bgr;
      while (static_cast<int>(frames_.size()) < n && cap.read(bgr))
        if (index++ % step == 0) frames_.push_back(model_input_rgb(bgr, crop_, imgsz_));
    }
  }
  int crop_, imgsz_;
  std::vector<fs::path> images_;
  std::vector<cv::Mat> frames_;
};

// Whether every float weight survives float16 storage exactly (weights read from a float16 file do).
bool float16_lossless(const Weights& w) {
  for (const auto& [name, t] : w)
    for (double v : t.to_vector())
      if (static_cast<double>(nn::f16_to_float(nn::f16_from_double(v))) != v) return false;
  return true;
}

std::string summary_json(const Args& a, const ModelFile& mf, int imgsz, size_t images, size_t convs,
                         const std::vector<std::string>& kept_float) {
  nlohmann::json j;
  j["method"] = a.method;
  if (a.method == "percentile") j["percentile"] = a.percentile;
  j["images"] = images, j["calib"] = a.calib, j["crop"] = a.crop, j["imgsz"] = imgsz;
  j["source"] = fs::path(a.weights).filename().string(), j["variant"] = mf.cfg.variant_tag();
  j["weights"] = "s8 symmetric per output channel, BatchNorm folded";
  j["activations"] = "u8 with a zero point, one scale per conv input";
  j["int8_convs"] = convs;
  j["int8_deform"] = a.int8_deform;
  if (a.keep_float > 0) j["kept_float"] = kept_float;  // the convs the sensitivity pass left float
  return j.dump();
}

// --keep-float N: the N table entries whose int8 error alone moves the outputs most leave the table
// (they run float); the sensitivity pass uses the first min(n, kSensitivityImages) calibration images.
constexpr int kSensitivityImages = 32;
std::vector<std::string> keep_most_sensitive_float(const Args& a, const ModelFile& mf, const CalibSource& calib,
                                                   QuantTable* table) {
  if (a.keep_float <= 0) return {};
  if (a.keep_float >= static_cast<int>(table->size()))
    throw nn::Error("--keep-float " + std::to_string(a.keep_float) + ": the model has only " +
                    std::to_string(table->size()) + " int8 convs (fewer than that, or drop the option)");
  const int n = std::min(calib.size(), kSensitivityImages);
  std::fprintf(stderr, "aerolite-quantize: sensitivity of %zu convs on %d images\n", table->size(), n);
  const std::vector<LayerSensitivity> rank =
      layer_sensitivity(mf.graph, mf.weights, *table, [&](int i) { return calib.input(i); }, n, a.threads);
  std::vector<std::string> kept;
  for (int i = 0; i < a.keep_float; ++i) {
    std::fprintf(stderr, "  float: %-40s output noise %.3g\n", rank[static_cast<size_t>(i)].weight.c_str(),
                 rank[static_cast<size_t>(i)].noise);
    kept.push_back(rank[static_cast<size_t>(i)].weight);
    table->erase(kept.back());
  }
  std::fprintf(stderr, "  (the next, int8: %s %.3g)\n", rank[static_cast<size_t>(a.keep_float)].weight.c_str(),
               rank[static_cast<size_t>(a.keep_float)].noise);
  return kept;
}

int run(const Args& a) {
  const ModelFile mf = load_model_file(a.weights);
  if (mf.int8()) throw nn::Error(a.weights + ": is an int8 model already; quantize its float weights");
  const int imgsz = a.imgsz > 0 ? a.imgsz : mf.cfg.imgsz;
  if (imgsz <= 0 || imgsz % 32) throw nn::Error("--imgsz " + std::to_string(imgsz) + " is not a positive multiple of 32");
  const int crop = a.crop > 0 ? a.crop : imgsz;
  const CalibSource calib(a.calib, a.n, crop, imgsz);
  const InferModel model = make_infer_model(mf);
  CalibOptions co;
  co.method = a.method == "minmax" ? CalibMethod::MinMax : CalibMethod::Percentile;
  co.percentile = a.percentile;
  co.int8_deform = a.int8_deform;
  std::fprintf(stderr, "aerolite-quantize: %d calibration %s from %s at %d (crop %d), %s, %zu convs\n", calib.size(),
               calib.kind().c_str(), a.calib.c_str(), imgsz, crop, a.method.c_str(), model.int8_candidates().size());
  int seen = 0;
  auto image = [&](int i) {
    if (++seen % 20 == 0) std::fprintf(stderr, "\r  %d images run", seen);
    return calib.input(i);
  };
  QuantTable table = calibrate(model, image, calib.size(), co, a.threads);
  std::fprintf(stderr, "\n");
  const std::vector<std::string> kept = keep_most_sensitive_float(a, mf, calib, &table);
  save_int8_model(a.out, mf.graph, mf.weights, table,
                  summary_json(a, mf, imgsz, static_cast<size_t>(calib.size()), table.size(), kept),
                  float16_lossless(mf.weights) ? nn::StoreType::F16 : nn::StoreType::F32);
  std::fprintf(stderr, "aerolite-quantize: wrote %s (%zu int8 convs, %.1f MB)\n", a.out.c_str(), table.size(),
               static_cast<double>(fs::file_size(a.out)) / 1e6);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  nn::keep_freed_memory_for_reuse();
  Args a;
  CLI::App app{kAbout, "aerolite-quantize"};
  cli::setup(app, kFooter);
  app.add_option("--weights", a.weights, "Float weights (safetensors with the model config)")->required()->type_name("W");
  app.add_option("--calib", a.calib, "Calibration images: a folder, a COCO dataset folder, a video or a folder of videos")->required()->type_name("DIR_OR_COCO");
  app.add_option("--out", a.out, "The int8 model to write (W.int8.safetensors)")->required()->type_name("FILE");
  app.add_option("--n", a.n, "Calibration images to use (the first N)")->type_name("N")->check(CLI::PositiveNumber);
  app.add_option("--method", a.method, "Activation ranges: minmax or percentile")
      ->type_name("M")
      ->check(CLI::IsMember({"minmax", "percentile"}));
  app.add_option("--percentile", a.percentile, "Percentile of --method percentile (50, 100]")->type_name("P");
  app.add_flag("--int8-deform", a.int8_deform,
               "The deformable convs' GEMMs and their offset convs on int8 too (the sampling stays float)");
  app.add_option("--keep-float", a.keep_float,
                 "Leave float the N convs whose int8 error alone moves the outputs most (a sensitivity pass)")
      ->type_name("N")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--crop", a.crop, "Center crop to N before resizing to --imgsz (0: --imgsz)")->type_name("N");
  app.add_option("--imgsz", a.imgsz, "Model input size (0: the size the weights were trained at)")->type_name("N");
  app.add_option("--threads", a.threads, "Threads")->type_name("T");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  try {
    return run(a);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-quantize: %s\n", e.what());
    return 1;
  }
}
