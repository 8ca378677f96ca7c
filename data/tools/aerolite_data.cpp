// aerolite-data: look at and check a COCO dataset.
//   aerolite-data show  --coco ANN.json --images DIR --out DIR [--n N] [--seed S] [--imgsz N] [--no-augment]
//   aerolite-data stats --coco ANN.json --images DIR [--classes a,b,c] [--decode] [--max-warnings N]
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "aerolite/cli.h"
#include "aerolite/data/coco.h"
#include "aerolite/data/pipeline.h"

using namespace aerolite::data;
namespace fs = std::filesystem;

namespace {

struct Args {
  std::string cmd, coco, images, out, classes;
  int n = 8, imgsz = 640, max_warnings = 50;
  uint64_t seed = 0;
  bool no_augment = false, decode = false, plain = false;
  std::map<std::string, double> hyp;
};

// The command line; nullopt: run, otherwise the exit status (help, version, usage error).
std::optional<int> parse(int argc, char** argv, Args& a) {
  CLI::App app{"Looks at and checks a COCO dataset.", "aerolite-data"};
  aerolite::cli::setup(app);
  app.require_subcommand(1);
  CLI::App* show = app.add_subcommand("show", "Writes N PNGs of pipeline samples with masks and boxes drawn");
  CLI::App* stats = app.add_subcommand(
      "stats",
      "Checks the dataset; prints images, then '<class> <instances> <mask pixels>' per class, then warnings;\n"
      "exit status 1 on a fatal error");
  for (CLI::App* sub : {show, stats}) {
    sub->add_option("--coco", a.coco, "COCO annotation file")->type_name("ANN.json")->required();
    sub->add_option("--images", a.images, "Its image folder")->type_name("DIR")->required();
    sub->add_option("--classes", a.classes, "The model's classes in index order (default nest,qrcode,house; aliases with '|')")
        ->type_name("a,b,c");
  }
  show->add_option("--out", a.out, "Output folder")->type_name("DIR")->required();
  show->add_option("--n", a.n, "How many samples")->type_name("N")->check(CLI::Range(1, 100000));
  show->add_option("--seed", a.seed, "Augmentation seed")->type_name("S")->check(CLI::Range(0L, 0x7fffffffL));
  show->add_option("--imgsz", a.imgsz, "Sample size (even)")->type_name("N")->check(CLI::Range(32, 8192));
  show->add_flag("--no-augment", a.no_augment, "The validation pipeline (center crop only)");
  show->add_flag("--plain", a.plain, "The sample's pixels only (no masks or boxes drawn)");
  for (const char* p : {"mosaic", "mixup", "flipud", "fliplr", "randconv"})
    show->add_option_function<double>(std::string("--") + p, [&a, p](double v) { a.hyp[p] = v; },
                                      std::string("Probability of ") + p + " (default: the pipeline's)")
        ->type_name("P")
        ->check(CLI::Range(0.0, 1.0));
  stats->add_flag("--decode", a.decode, "Also decode every image");
  stats->add_option("--max-warnings", a.max_warnings, "Print at most N warnings")->type_name("N")->check(CLI::Range(0, 100000000));
  if (auto rc = aerolite::cli::parse(app, argc, argv)) return rc;
  a.cmd = show->parsed() ? "show" : "stats";
  if (a.cmd == "show" && a.imgsz % 2) return aerolite::cli::usage_error(app, "--imgsz must be even");
  if (!a.classes.empty() && ("," + a.classes + ",").find(",,") != std::string::npos)
    return aerolite::cli::usage_error(app, "--classes has an empty class name");
  return std::nullopt;
}

CocoOptions options(const Args& a) {
  CocoOptions o;
  if (!a.classes.empty()) {
    o.class_names.clear();
    std::string cur;
    for (char c : a.classes + ",") {
      if (c == ',') {
        o.class_names.push_back(cur);
        cur.clear();
      } else {
        cur.push_back(c);
      }
    }
  }
  return o;
}

void print_warnings(const std::vector<std::string>& w, int max) {
  for (size_t i = 0; i < w.size() && i < static_cast<size_t>(max); ++i) std::cerr << "warning: " << w[i] << "\n";
  if (w.size() > static_cast<size_t>(max)) std::cerr << "warning: ... and " << (w.size() - max) << " more warnings\n";
}

int cmd_stats(const Args& a) {
  CocoDataset ds = load_coco(a.coco, a.images, options(a));
  const size_t nc = ds.class_names.size();
  std::vector<uint64_t> inst(nc, 0), pixels(nc, 0);
  size_t crowd = 0, box_only = 0, empty = 0, bad_decode = 0;
  for (const auto& im : ds.images) {
    if (im.instances.empty()) ++empty;
    if (a.decode) {
      try {
        decode_image_rgb(im.path, im.width, im.height);
      } catch (const DataError& e) {
        ds.warnings.push_back(std::string(e.what()) + " (image id " + std::to_string(im.id) + ")");
        ++bad_decode;
      }
    }
    for (const auto& in : im.instances) {
      ++inst[in.class_id];
      if (in.iscrowd) ++crowd;
      if (!in.has_mask()) {
        ++box_only;
        continue;
      }
      pixels[in.class_id] += static_cast<uint64_t>(rasterize_instance_region(in, im.width, im.height).area());
    }
  }
  std::cout << "images " << ds.images.size() << "\n";
  for (size_t c = 0; c < nc; ++c) std::cout << ds.class_names[c] << " " << inst[c] << " " << pixels[c] << "\n";
  std::cout << "instances " << ds.num_instances() << " (crowd " << crowd << ", box only " << box_only << ")\n";
  std::cout << "background_images " << empty << "\n";
  if (a.decode) std::cout << "undecodable_images " << bad_decode << "\n";
  std::cout << "warnings " << ds.warnings.size() << "\n";
  print_warnings(ds.warnings, a.max_warnings);
  // Statistics of nothing are not a success: the annotation file names no image that exists under
  // --images (a wrong folder, most likely).
  if (ds.images.empty()) {
    std::cerr << "aerolite-data: error: " << a.coco << ": none of its images is in " << a.images << "\n";
    return 1;
  }
  return 0;
}

int cmd_show(const Args& a) {
  auto ds = std::make_shared<CocoDataset>(load_coco(a.coco, a.images, options(a)));
  print_warnings(ds->warnings, 20);
  if (ds->images.empty()) {
    std::cerr << "aerolite-data: error: " << a.coco << ": no usable images\n";
    return 1;
  }
  PipelineConfig cfg;
  cfg.imgsz = a.imgsz;
  cfg.augment = !a.no_augment;
  for (auto& [k, v] : a.hyp) {
    if (k == "mosaic") cfg.mosaic = v;
    if (k == "mixup") cfg.mixup = v;
    if (k == "flipud") cfg.flipud = v;
    if (k == "fliplr") cfg.fliplr = v;
    if (k == "randconv") cfg.randconv = v;
  }
  Pipeline pipe(ds, cfg);
  std::error_code ec;
  fs::create_directories(a.out, ec);
  if (ec) {
    std::cerr << "aerolite-data: error: cannot create '" << a.out << "': " << ec.message() << "\n";
    return 1;
  }
  for (int i = 0; i < a.n; ++i) {
    const size_t idx = static_cast<size_t>(i) % pipe.size();
    Sample s = pipe.sample(a.seed, i / static_cast<int>(pipe.size()), idx);
    cv::Mat drawn = a.plain ? s.image : draw_sample(s, ds->class_names), bgr;
    cv::cvtColor(drawn, bgr, cv::COLOR_RGB2BGR);
    char name[64];
    std::snprintf(name, sizeof name, "sample_%03d.png", i);
    const std::string path = (fs::path(a.out) / name).string();
    if (!cv::imwrite(path, bgr)) {
      std::cerr << "aerolite-data: error: cannot write '" << path << "'\n";
      return 1;
    }
    std::cout << path << "  image " << s.image_id << " '" << s.path << "'  boxes " << s.boxes.size() << "\n";
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Args a;
  if (auto rc = parse(argc, argv, a)) return *rc;
  try {
    return a.cmd == "stats" ? cmd_stats(a) : cmd_show(a);
  } catch (const std::exception& e) {
    std::cerr << "aerolite-data: error: " << e.what() << "\n";
    return 1;
  }
}
