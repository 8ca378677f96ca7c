// aerolite-data: look at and check a COCO dataset.
//   aerolite-data show  --coco ANN.json --images DIR --out DIR [--n N] [--seed S] [--imgsz N] [--no-augment]
//   aerolite-data stats --coco ANN.json --images DIR [--classes a,b,c] [--decode] [--max-warnings N]
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "aerolite/data/coco.h"
#include "aerolite/data/pipeline.h"

using namespace aerolite::data;
namespace fs = std::filesystem;

namespace {

const char* kUsage =
    "usage:\n"
    "  aerolite-data show  --coco ANN.json --images DIR --out DIR [--n N] [--seed S] [--imgsz N] [--no-augment]\n"
    "                      [--mosaic P] [--mixup P] [--flipud P] [--fliplr P] [--classes a,b,c]\n"
    "      writes N PNGs (default 8) of pipeline samples with masks and boxes drawn\n"
    "  aerolite-data stats --coco ANN.json --images DIR [--classes a,b,c] [--decode] [--max-warnings N]\n"
    "      checks the dataset; prints images, then '<class> <instances> <mask pixels>' per class, then warnings;\n"
    "      exit status 1 on a fatal error\n"
    "  --classes: the model's classes in index order (default nest,qrcode,house; aliases with '|')\n";

[[noreturn]] void usage_error(const std::string& msg) {
  std::cerr << "aerolite-data: " << msg << "\n" << kUsage;
  std::exit(2);
}

struct Args {
  std::string cmd, coco, images, out, classes;
  int n = 8, imgsz = 640, max_warnings = 50;
  uint64_t seed = 0;
  bool no_augment = false, decode = false;
  std::map<std::string, double> hyp;
};

long parse_int(const std::string& flag, const std::string& v, long lo, long hi) {
  char* end = nullptr;
  const long x = std::strtol(v.c_str(), &end, 10);
  if (v.empty() || *end || x < lo || x > hi)
    usage_error(flag + " needs an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], got '" + v + "'");
  return x;
}

double parse_prob(const std::string& flag, const std::string& v) {
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end || !(x >= 0 && x <= 1)) usage_error(flag + " needs a number in [0, 1], got '" + v + "'");
  return x;
}

Args parse(int argc, char** argv) {
  if (argc < 2) usage_error("missing command");
  Args a;
  a.cmd = argv[1];
  if (a.cmd == "-h" || a.cmd == "--help") {
    std::cout << kUsage;
    std::exit(0);
  }
  if (a.cmd != "show" && a.cmd != "stats") usage_error("unknown command '" + a.cmd + "'");
  for (int i = 2; i < argc; ++i) {
    const std::string f = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) usage_error(f + " needs a value");
      return argv[++i];
    };
    if (f == "--coco") a.coco = value();
    else if (f == "--images") a.images = value();
    else if (f == "--out" && a.cmd == "show") a.out = value();
    else if (f == "--n" && a.cmd == "show") a.n = static_cast<int>(parse_int(f, value(), 1, 100000));
    else if (f == "--seed" && a.cmd == "show") a.seed = static_cast<uint64_t>(parse_int(f, value(), 0, 0x7fffffffL));
    else if (f == "--imgsz" && a.cmd == "show") {
      a.imgsz = static_cast<int>(parse_int(f, value(), 32, 8192));
      if (a.imgsz % 2) usage_error("--imgsz must be even");
    } else if (f == "--no-augment" && a.cmd == "show") a.no_augment = true;
    else if ((f == "--mosaic" || f == "--mixup" || f == "--flipud" || f == "--fliplr") && a.cmd == "show")
      a.hyp[f.substr(2)] = parse_prob(f, value());
    else if (f == "--classes") a.classes = value();
    else if (f == "--decode" && a.cmd == "stats") a.decode = true;
    else if (f == "--max-warnings" && a.cmd == "stats") a.max_warnings = static_cast<int>(parse_int(f, value(), 0, 100000000));
    else if (f == "-h" || f == "--help") {
      std::cout << kUsage;
      std::exit(0);
    } else usage_error("unknown option '" + f + "' for " + a.cmd);
  }
  if (a.coco.empty()) usage_error(a.cmd + " needs --coco ANN.json");
  if (a.images.empty()) usage_error(a.cmd + " needs --images DIR");
  if (a.cmd == "show" && a.out.empty()) usage_error("show needs --out DIR");
  return a;
}

CocoOptions options(const Args& a) {
  CocoOptions o;
  if (!a.classes.empty()) {
    o.class_names.clear();
    std::string cur;
    for (char c : a.classes + ",") {
      if (c == ',') {
        if (cur.empty()) usage_error("--classes has an empty class name");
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
    cv::Mat drawn = draw_sample(s, ds->class_names), bgr;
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
  Args a = parse(argc, argv);
  try {
    return a.cmd == "stats" ? cmd_stats(a) : cmd_show(a);
  } catch (const std::exception& e) {
    std::cerr << "aerolite-data: error: " << e.what() << "\n";
    return 1;
  }
}
