// Training and validation on what the warning system feeds the model: PipelineConfig::crop
// (aerolite-train / aerolite-val --crop 640 --imgsz 256) center-crops to 640 and area-resizes to
// 256, labels and masks moved exactly. Checked on a hand-computed case, and against the warning
// system's own crop + resize (FramePipeline: OpenCV; FrameCore: the embedded path) pixel for pixel.
#include <catch2/catch.hpp>
#include <unistd.h>

#include <cstring>
#include <filesystem>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "aerolite/data/pipeline.h"
#include "aerolite/frame_core.h"
#include "aerolite/frame_pipeline.h"

using namespace aerolite;
using namespace aerolite::data;
namespace fs = std::filesystem;

namespace {

std::vector<float> rect_poly(float x1, float y1, float x2, float y2) { return {x1, y1, x2, y1, x2, y2, x1, y2}; }

// A W x H noise image (RGB) with a nest polygon [px1, px2) x [py1, py2) and a box-only house.
struct Scene {
  ImageRecord rec;
  cv::Mat rgb;
};
Scene scene(int W, int H, std::vector<float> nest_poly, std::array<float, 4> house_box, const fs::path& dir) {
  Scene s;
  s.rgb = cv::Mat(H, W, CV_8UC3);
  cv::RNG rng(7);
  rng.fill(s.rgb, cv::RNG::UNIFORM, 0, 256);
  s.rec.id = 1;
  s.rec.width = W;
  s.rec.height = H;
  s.rec.file_name = "scene.png";
  s.rec.path = (dir / "scene.png").string();
  cv::Mat bgr;
  cv::cvtColor(s.rgb, bgr, cv::COLOR_RGB2BGR);
  REQUIRE(cv::imwrite(s.rec.path, bgr));
  Instance nest;
  nest.ann_id = 10;
  nest.class_id = kClassNest;
  nest.polygons = {std::move(nest_poly)};
  s.rec.instances.push_back(nest);
  Instance house;
  house.ann_id = 11;
  house.class_id = kClassHouse;
  std::copy(house_box.begin(), house_box.end(), house.box);
  s.rec.instances.push_back(house);
  return s;
}

Pipeline val_pipeline(const ImageRecord& rec, int crop, int imgsz) {
  auto ds = std::make_shared<CocoDataset>();
  ds->class_names = {"nest", "qrcode", "house"};
  ds->images.push_back(rec);
  PipelineConfig pc;
  pc.imgsz = imgsz;
  pc.crop = crop;
  pc.augment = false;
  return Pipeline(ds, pc);
}

const SampleInstance& inst(const Sample& s, int64_t ann) {
  for (const auto& i : s.instances)
    if (i.ann_id == ann) return i;
  FAIL("no instance " << ann);
  return s.instances.front();
}

void check_box(const SampleInstance& si, float x1, float y1, float x2, float y2) {
  CHECK(si.box[0] == Approx(x1).margin(1e-4));
  CHECK(si.box[1] == Approx(y1).margin(1e-4));
  CHECK(si.box[2] == Approx(x2).margin(1e-4));
  CHECK(si.box[3] == Approx(y2).margin(1e-4));
}

struct TempDir {
  fs::path p = fs::temp_directory_path() / ("aerolite_crop_resize_" + std::to_string(::getpid()));
  TempDir() { fs::create_directories(p); }
  ~TempDir() { fs::remove_all(p); }
};

}  // namespace

TEST_CASE("crop + resize (--crop 640 --imgsz 256): labels and masks by hand", "[data][crop]") {
  TempDir d;
  SECTION("1280x720 frame: crop origin (320, 40), scale 0.4") {
    // Nest pixels 700..799 x 400..499 -> crop 380..479 x 360..459 -> x 0.4: [152, 192) x [144, 184).
    // House box (340, 60)-(440, 140) -> crop (20, 20)-(120, 100) -> (8, 8)-(48, 40).
    const Scene sc = scene(1280, 720, rect_poly(700, 400, 800, 500), {340, 60, 440, 140}, d.p);
    const Sample s = val_pipeline(sc.rec, 640, 256).val_sample(0);
    REQUIRE(s.image.size() == cv::Size(256, 256));
    check_box(inst(s, 10), 152, 144, 192, 184);
    check_box(inst(s, 11), 8, 8, 48, 40);
    REQUIRE(s.class_masks.size() == 3);
    const cv::Mat& nest = s.class_masks[kClassNest];
    CHECK(cv::countNonZero(nest) == 40 * 40);
    CHECK(cv::countNonZero(nest(cv::Rect(152, 144, 40, 40))) == 40 * 40);
    CHECK(s.boxes.size() == 2);
  }
  SECTION("600x400 frame, smaller than the crop: padded (origin (-20, -120)), then scaled") {
    // Nest pixels 100..199 x 100..149 -> padded crop 120..219 x 220..269 -> [48, 88) x [88, 108).
    const Scene sc = scene(600, 400, rect_poly(100, 100, 200, 150), {0, 0, 50, 50}, d.p);
    const Sample s = val_pipeline(sc.rec, 640, 256).val_sample(0);
    check_box(inst(s, 10), 48, 88, 88, 108);
    check_box(inst(s, 11), 8, 48, 28, 68);
    CHECK(cv::countNonZero(s.class_masks[kClassNest]) == 40 * 20);
    // The padding is 114 after the resize as well (whole 2.5 x 2.5 cells of padding).
    CHECK(s.image.at<cv::Vec3b>(0, 0) == cv::Vec3b(114, 114, 114));
  }
  SECTION("crop 0 (the default) is today's center crop at imgsz, no resize") {
    const Scene sc = scene(1280, 720, rect_poly(700, 400, 800, 500), {340, 60, 440, 140}, d.p);
    const Sample s = val_pipeline(sc.rec, 0, 256).val_sample(0);
    CHECK(cv::norm(s.image, sc.rgb(cv::Rect(512, 232, 256, 256)), cv::NORM_INF) == 0);
    check_box(inst(s, 10), 700 - 512, 400 - 232, 256, 256);  // clipped at the crop's edge (800 - 512 = 288)
  }
  SECTION("bad crop is refused by name") {
    const Scene sc = scene(64, 64, rect_poly(10, 10, 20, 20), {0, 0, 5, 5}, d.p);
    CHECK_THROWS_WITH(val_pipeline(sc.rec, -1, 256), Catch::Contains("crop"));
  }
}

TEST_CASE("crop + resize: the validation sample is the warning system's model input, pixel for pixel", "[data][crop][infer]") {
  TempDir d;
  for (const cv::Size frame : {cv::Size(1280, 720), cv::Size(600, 400), cv::Size(700, 700)}) {
    for (const int imgsz : {256, 320, 192}) {
      INFO(frame.width << "x" << frame.height << " frame, crop 640 -> " << imgsz);
      // The nest is inside the crop of all three frames.
      const Scene sc = scene(frame.width, frame.height, rect_poly(400, 200, 500, 300), {10, 10, 60, 60}, d.p);
      const Sample s = val_pipeline(sc.rec, 640, imgsz).val_sample(0);
      // FramePipeline::process: center_crop_or_pad (BGR) + cv::resize INTER_AREA, then RGB.
      cv::Mat bgr, warn;
      cv::cvtColor(sc.rgb, bgr, cv::COLOR_RGB2BGR);
      cv::resize(center_crop_or_pad(bgr, 640), warn, cv::Size(imgsz, imgsz), 0, 0, cv::INTER_AREA);
      cv::cvtColor(warn, warn, cv::COLOR_BGR2RGB);
      CHECK(cv::norm(s.image, warn, cv::NORM_INF) == 0);
      // FrameCore::process_frame (the embedded build): center_crop_or_pad_rgb + resize_area_rgb.
      const cv::Mat rgb = sc.rgb.clone();
      const std::vector<uint8_t> c = center_crop_or_pad_rgb(rgb.data, rgb.cols, rgb.rows, 640);
      const std::vector<uint8_t> r = resize_area_rgb(c.data(), 640, 640, imgsz, imgsz);
      CHECK(std::memcmp(r.data(), s.image.data, r.size()) == 0);
      // The warning system reports boxes in crop pixels: sample pixels times FrameOutput::scale
      // (crop / imgsz), plus the crop origin gives the native label back.
      const double scale = 640.0 / imgsz;
      const int ox = (frame.width - 640) / 2, oy = (frame.height - 640) / 2;
      const SampleInstance& n = inst(s, 10);
      CHECK(n.box[0] * scale + ox == Approx(400).margin(1e-3));
      CHECK(n.box[1] * scale + oy == Approx(200).margin(1e-3));
      CHECK(n.box[2] * scale + ox == Approx(500).margin(1e-3));
      CHECK(n.box[3] * scale + oy == Approx(300).margin(1e-3));
    }
  }
}
