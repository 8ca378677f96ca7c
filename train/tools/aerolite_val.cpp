// aerolite-val: the validation metrics of aerolite-train on any COCO dataset.
//   aerolite-val --weights W.safetensors (--data DATA | --coco ANN.json --images DIR) [options]
#include <nlohmann/json.hpp>

#include <cstdio>

#include "nn/alloc_tuning.h"
#include "nn/atomic_file.h"
#include <filesystem>
#include <fstream>
#include <string>

#include "aerolite/cli.h"
#include "aerolite/train/plots.h"
#include "aerolite/train/trainer.h"
#include "aerolite/train/validator.h"
#include "nn/omp_wait.h"
#include "nn/safetensors.h"

using namespace aerolite;
namespace fs = std::filesystem;

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  nn::keep_freed_memory_for_reuse();
  std::string weights, data, coco, images, out = "runs/val";
  int imgsz = 640, crop = 0, batch = 8, threads = 2;
  float conf = 0.001f, iou = 0.6f;
  CLI::App app{"The validation metrics of aerolite-train on any COCO dataset: per class P, R, F1, mAP50, mAP50-95,\n"
               "mask mAP and IoU, written to --out as metrics.json, predictions.json (COCO results) and plots.\n"
               "  aerolite-val --weights W.safetensors (--data DATA | --coco ANN.json --images DIR) [options]",
               "aerolite-val"};
  cli::setup(app);
  app.add_option("--weights", weights, "Model weights (their metadata holds the model config)")->type_name("W.safetensors")->required();
  app.add_option("--data", data, "Dataset folder or JSON (as aerolite-train; its val split is used)")->type_name("DATA");
  auto* o_coco = app.add_option("--coco", coco, "A COCO annotation file (with --images)")->type_name("ANN.json");
  auto* o_images = app.add_option("--images", images, "The image folder of --coco")->type_name("DIR");
  o_coco->needs(o_images);
  o_images->needs(o_coco);
  app.add_option("--imgsz", imgsz, "Input size (a multiple of 32)")->type_name("N");
  app.add_option("--crop", crop,
                 "Center crop to N, then resize to --imgsz, as the warning system does (e.g. --crop 640 --imgsz 256);\n"
                 "0: center crop to --imgsz")
      ->type_name("N");
  app.add_option("--batch", batch, "Batch size")->type_name("N");
  app.add_option("--threads", threads, "Threads")->type_name("T");
  app.add_option("--conf", conf, "Confidence threshold")->type_name("C");
  app.add_option("--iou", iou, "NMS IoU")->type_name("I");
  app.add_option("--out", out, "Writes metrics.json, predictions.json and plots here")->type_name("DIR");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (data.empty() == coco.empty()) return cli::usage_error(app, "give --data DATA or --coco ANN.json --images DIR");
  try {
    if (imgsz <= 0 || imgsz % 32) throw nn::Error("--imgsz " + std::to_string(imgsz) + " is not a positive multiple of 32");
    if (crop < 0) throw nn::Error("--crop " + std::to_string(crop) + ": must be a positive crop side (or 0: --imgsz)");
    const ModelFile mf = load_model_file(weights);  // float or int8 (aerolite-quantize)
    const ModelConfig& cfg = mf.cfg;
    if (!data.empty()) {
      const DatasetPaths p = DatasetPaths::resolve(data);
      coco = p.val_annotations, images = p.val_images;
    }
    data::CocoOptions co;
    co.class_names = cfg.names;
    auto ds = std::make_shared<const data::CocoDataset>(data::load_coco(coco, images, co));
    for (const auto& m : ds->warnings) std::fprintf(stderr, "warning: %s\n", m.c_str());
    data::PipelineConfig pc;
    pc.imgsz = imgsz;
    pc.crop = crop;
    pc.augment = false;
    const data::Pipeline pipe(ds, pc);
    nn::Context ctx(threads);
    const InferModel model = make_infer_model(mf);
    if (mf.int8()) std::fprintf(stderr, "aerolite-val: int8 model, %d convs on the int8 path\n", model.int8_convs());
    ValOptions vo;
    vo.batch = batch, vo.conf = conf, vo.iou = iou, vo.collect_predictions = true, vo.keep_images = 8;
    ValResult v = validate(ctx, model, pipe, vo, [](int d, int t) {
      std::fprintf(stderr, "\rvalidating %d/%d", d, t);
      if (d == t) std::fprintf(stderr, "\n");
    });
    fs::create_directories(out);
    std::printf("%-10s %7s %7s %7s %7s %7s %9s %9s %7s\n", "class", "labels", "P", "R", "F1", "mAP50", "mAP50-95",
                "maskmAP", "IoU");
    for (size_t c = 0; c < v.box.classes.size(); ++c) {
      const int k = v.box.classes[c];
      const double mm = v.has_mask && c < v.mask.ap.size() ? [&] {
        double s = 0;
        for (double x : v.mask.ap[c]) s += x;
        return s / kIouThresholds;
      }() : 0.0;
      std::printf("%-10s %7d %7.3f %7.3f %7.3f %7.3f %9.3f %9.3f %7.3f\n", cfg.names[k].c_str(),
                  c < v.box.labels.size() ? v.box.labels[c] : 0, v.box.p[c], v.box.r[c],
                  v.box.f1[c], v.box.ap[c][0], [&] {
                    double s = 0;
                    for (double x : v.box.ap[c]) s += x;
                    return s / kIouThresholds;
                  }(), mm, k < static_cast<int>(v.class_iou.size()) ? v.class_iou[k] : 0.0);
    }
    std::printf("%-10s %7d %7.3f %7.3f %7.3f %7.3f %9.3f %9.3f %7.3f   (%d images, %.1f s)\n", "all", v.labels, v.box.mp,
                v.box.mr, v.box.mf1, v.box.map50, v.box.map, v.mask.map, v.miou, v.images, v.seconds);
    nlohmann::json m = {{"images", v.images}, {"labels", v.labels}, {"P", v.box.mp}, {"R", v.box.mr}, {"F1", v.box.mf1},
                        {"mAP50", v.box.map50}, {"mAP50-95", v.box.map}, {"mask_mAP50", v.mask.map50},
                        {"mask_mAP50-95", v.mask.map}, {"IoU", v.class_iou}, {"mIoU", v.miou}, {"classes", cfg.names}};
    nlohmann::json per_class = nlohmann::json::object();  // box AP50 by class name (classes with labels or detections)
    for (size_t c = 0; c < v.box.classes.size(); ++c) per_class[cfg.names[v.box.classes[c]]] = v.box.ap[c][0];
    m["AP50_per_class"] = per_class;
    nn::write_file_atomic((fs::path(out) / "metrics.json").string(), m.dump(1), "write metrics");
    std::ofstream pj(fs::path(out) / "predictions.json");
    pj << "[";
    for (size_t i = 0; i < v.predictions_json.size(); ++i) pj << (i ? ",\n" : "\n") << v.predictions_json[i];
    pj << "\n]\n";
    plot_pr_curves((fs::path(out) / "PR_curve.png").string(), v.box, cfg.names);
    plot_confusion((fs::path(out) / "confusion_matrix.png").string(), v.confusion, cfg.names);
    plot_val_images((fs::path(out) / "val_predictions.png").string(), v.kept, cfg.names);
    std::fprintf(stderr, "aerolite-val: wrote %s/metrics.json, predictions.json (%zu detections) and plots\n", out.c_str(),
                 v.predictions_json.size());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-val: %s\n", e.what());
    return 1;
  }
  return 0;
}
