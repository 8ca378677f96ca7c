// Loader throughput: makes a synthetic COCO dataset (64 JPEGs 1280x720 with random polygons) in a
// temp dir and measures the BatchLoader at 640 with mosaic on. Prints one JSON line.
//   bench_loader [--workers N] [--batch B] [--images N] [--batches N] [--mixup P] [--cv-threads N]
//                [--recycle 0|1] [--train-steps N] [--keep DIR]
// --train-steps N (when built with the training executor): also times N forward+backward steps of
// the AeroLite-MDNet model at 640 on the same threads, for the loader/training throughput ratio.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <random>
#include <string>

#include <unistd.h>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "aerolite/cli.h"
#include "aerolite/data/loader.h"

#ifdef AEROLITE_BENCH_TRAIN
#include "aerolite/model_config.h"
#include "aerolite/train_model.h"
#include "aerolite/weights.h"
#include "nn/ops.h"
#endif

namespace fs = std::filesystem;
using namespace aerolite::data;
using Clock = std::chrono::steady_clock;

namespace {

double secs(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

// A textured 1280x720 frame with 2-6 random polygons per image; returns the COCO JSON path.
std::string make_dataset(const fs::path& dir, int n) {
  fs::create_directories(dir / "images");
  std::mt19937 rng(1234);
  std::uniform_real_distribution<double> U(0, 1);
  nlohmann::json images = nlohmann::json::array(), anns = nlohmann::json::array();
  int64_t ann_id = 1;
  const int W = 1280, H = 720;
  for (int i = 0; i < n; ++i) {
    cv::Mat img(H, W, CV_8UC3);
    cv::Mat small(H / 16, W / 16, CV_8UC3);
    cv::randu(small, cv::Scalar::all(40), cv::Scalar::all(200));
    cv::resize(small, img, img.size(), 0, 0, cv::INTER_CUBIC);
    cv::Mat noise(H, W, CV_8UC3);
    cv::randn(noise, cv::Scalar::all(0), cv::Scalar::all(12));
    img += noise;
    const int k = 2 + static_cast<int>(U(rng) * 5);
    for (int j = 0; j < k; ++j) {
      const double cx = 100 + U(rng) * (W - 200), cy = 100 + U(rng) * (H - 200), r = 20 + U(rng) * 160;
      const int np = 5 + static_cast<int>(U(rng) * 10);
      std::vector<cv::Point> pts;
      std::vector<float> poly;
      for (int p = 0; p < np; ++p) {
        const double a = 2 * 3.14159265358979 * p / np, rr = r * (0.6 + 0.4 * U(rng));
        const float x = static_cast<float>(std::clamp(cx + rr * std::cos(a), 0.0, W - 1.0));
        const float y = static_cast<float>(std::clamp(cy + rr * std::sin(a), 0.0, H - 1.0));
        pts.emplace_back(static_cast<int>(x), static_cast<int>(y));
        poly.push_back(x);
        poly.push_back(y);
      }
      cv::fillPoly(img, std::vector<std::vector<cv::Point>>{pts}, cv::Scalar(U(rng) * 255, U(rng) * 255, U(rng) * 255));
      const cv::Rect b = cv::boundingRect(pts);
      anns.push_back({{"id", ann_id++}, {"image_id", i + 1}, {"category_id", 1 + j % 3}, {"segmentation", {poly}},
                      {"bbox", {b.x, b.y, b.width, b.height}}, {"area", b.area()}, {"iscrowd", 0}});
    }
    const std::string name = "frame_" + std::to_string(i) + ".jpg";
    cv::imwrite((dir / "images" / name).string(), img, {cv::IMWRITE_JPEG_QUALITY, 90});
    images.push_back({{"id", i + 1}, {"file_name", name}, {"width", W}, {"height", H}});
  }
  nlohmann::json root = {{"images", images},
                         {"annotations", anns},
                         {"categories", {{{"id", 1}, {"name", "Nest"}}, {{"id", 2}, {"name", "QRcode"}}, {{"id", 3}, {"name", "House"}}}}};
  const std::string path = (dir / "instances.json").string();
  std::FILE* f = std::fopen(path.c_str(), "w");
  const std::string text = root.dump();
  std::fwrite(text.data(), 1, text.size(), f);
  std::fclose(f);
  return path;
}

}  // namespace

int main(int argc, char** argv) {
  int workers = 2, batch = 16, nimg = 64, nbatches = 16, train_steps = 0, cv_threads = 1, recycle_batches = 1;
  double mixup = 0.0;
  std::string keep;
  CLI::App app{"Batch loader throughput on a synthetic COCO dataset (JPEG 1280x720, made on the fly) at 640 with\n"
               "the training augmentations; one JSON line.",
               "bench_loader"};
  aerolite::cli::setup(app);
  app.add_option("--workers", workers, "Loader workers")->type_name("N");
  app.add_option("--batch", batch, "Batch size")->type_name("B");
  app.add_option("--images", nimg, "Images in the synthetic dataset")->type_name("N");
  app.add_option("--batches", nbatches, "Batches timed")->type_name("N");
  app.add_option("--mixup", mixup, "Mixup probability")->type_name("P");
  app.add_option("--cv-threads", cv_threads, "OpenCV threads of the loader (< 0: OpenCV's default)")->type_name("N");
  app.add_option("--recycle", recycle_batches, "Hand batches back to the loader for reuse, as the trainer does")->type_name("0|1");
  app.add_option("--train-steps", train_steps,
                 "Also time N forward+backward steps of the model (batch 2 at 640, 2 threads; builds with the training "
                 "executor) for the loader/training ratio")
      ->type_name("N");
  app.add_option("--keep", keep, "Write the synthetic dataset there and keep it (to look at with aerolite-data)")->type_name("DIR");
  if (auto rc = aerolite::cli::parse(app, argc, argv)) return *rc;
  const fs::path dir = keep.empty() ? fs::temp_directory_path() / ("aerolite_bench_loader_" + std::to_string(::getpid())) : fs::path(keep);

  nlohmann::json out = {{"bench", "loader"}, {"imgsz", 640}, {"workers", workers}, {"batch", batch},
                        {"mosaic", 1.0}, {"mixup", mixup}, {"dataset", std::to_string(nimg) + " JPEG 1280x720"}};
  try {
    const std::string ann = make_dataset(dir, nimg);
    auto ds = std::make_shared<CocoDataset>(load_coco(ann, (dir / "images").string()));
    PipelineConfig cfg;  // hyp.scratch-low defaults: mosaic 1.0, fliplr 0.5, HSV, scale 0.5, translate 0.1
    cfg.mixup = mixup;
    auto pipe = std::make_shared<Pipeline>(ds, cfg);

    // The loader's OpenCV thread setting applies to the single-thread figure too (comparable).
    if (cv_threads >= 0) cv::setNumThreads(cv_threads);
    out["opencv_threads"] = cv_threads;
    // One sample on this thread: the per-sample cost.
    {
      const auto t0 = Clock::now();
      int k = 0;
      for (; k < 16; ++k) pipe->train_sample(7, 0, static_cast<size_t>(k) % pipe->size());
      out["single_thread_samples_per_s"] = k / secs(t0, Clock::now());
    }

    LoaderConfig lc;
    lc.batch_size = batch;
    lc.workers = workers;
    lc.prefetch = 4;
    lc.seed = 1;
    lc.opencv_threads = cv_threads;
    BatchLoader loader(pipe, lc);
    // Warm-up: the first batch (thread start, first allocations).
    for (std::optional<Batch> b; !(b = loader.next());) {
    }
    int64_t images = 0;
    int got = 0;
    const auto t0 = Clock::now();
    const bool recycle = recycle_batches != 0;  // as the trainer does
    out["recycle"] = recycle;
    while (got < nbatches) {
      auto b = loader.next();
      if (!b) continue;
      images += b->images.size(0);
      ++got;
      if (recycle) loader.recycle(std::move(*b));
    }
    const double dt = secs(t0, Clock::now());
    out["images"] = images;
    out["seconds"] = dt;
    out["images_per_s"] = images / dt;

#ifdef AEROLITE_BENCH_TRAIN
    if (train_steps > 0) {
      // Forward + backward of the full model at 640, batch 2, on 2 threads (nothing else running).
      nn::GradContext ctx(2, 3);
      aerolite::Graph g = aerolite::build_graph(aerolite::ModelConfig::load(AEROLITE_MODEL_CONFIG));
      aerolite::Weights w = aerolite::init_weights(g, ctx);
      aerolite::TrainModel tm(g, w);
      const int tb = 2;
      nn::Tensor x = ctx.uniform({tb, 3, 640, 640}, 0, 1);
      double best = 1e30;
      for (int s = 0; s < train_steps; ++s) {
        const auto a = Clock::now();
        auto outs = tm.forward(ctx, nn::Var(x), /*training=*/true);
        nn::Var loss = nn::mean(ctx, outs[0]);
        for (size_t i = 1; i < outs.size(); ++i) loss = nn::add(ctx, loss, nn::mean(ctx, outs[i]));
        ctx.backward(loss);
        best = std::min(best, secs(a, Clock::now()));
      }
      out["train_step_batch"] = tb;
      out["train_step_seconds"] = best;
      out["train_images_per_s"] = tb / best;
      out["loader_over_train"] = (images / dt) / (tb / best);
    }
#else
    (void)train_steps;
#endif
  } catch (const std::exception& e) {
    std::error_code ec;
    if (keep.empty()) fs::remove_all(dir, ec);
    std::cerr << "bench_loader: " << e.what() << "\n";
    return 1;
  }
  std::error_code ec;
  if (keep.empty()) fs::remove_all(dir, ec);
  std::cout << out.dump() << std::endl;
  return 0;
}
