// Data input tests: COCO reader (every annotation form, every bad-input case), mask codecs,
// pipeline transforms (boxes and masks stay on the pixels), determinism, batch loader, tool.
#include <catch2/catch.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstring>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "aerolite/data/coco.h"
#include "aerolite/data/loader.h"
#include "aerolite/data/mask.h"
#include "aerolite/data/pipeline.h"

using namespace aerolite::data;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

struct TempDir {
  fs::path path;
  TempDir() {
    static std::atomic<int> counter{0};
    path = fs::temp_directory_path() / ("aerolite_test_data_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::string operator/(const std::string& name) const { return (path / name).string(); }
};

void write_text(const std::string& path, const std::string& text) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream f(path, std::ios::binary);
  f << text;
}

void write_png(const std::string& path, const cv::Mat& rgb) {
  fs::create_directories(fs::path(path).parent_path());
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  REQUIRE(cv::imwrite(path, bgr));
}

void blank_png(const std::string& path, int w, int h) { write_png(path, cv::Mat(h, w, CV_8UC3, cv::Scalar(10, 20, 30))); }

cv::Mat rect_mask(int w, int h, cv::Rect r) {
  cv::Mat m = cv::Mat::zeros(h, w, CV_8UC1);
  m(r).setTo(1);
  return m;
}

bool same(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  cv::Mat d;
  cv::compare(a, b, d, cv::CMP_NE);
  if (d.channels() > 1) d = d.reshape(1);
  return cv::countNonZero(d) == 0;
}

const ImageRecord& image_by_id(const CocoDataset& ds, int64_t id) {
  for (auto& im : ds.images)
    if (im.id == id) return im;
  FAIL("image id " << id << " not in the dataset");
  throw 0;
}

const Instance& ann_by_id(const ImageRecord& im, int64_t id) {
  for (auto& in : im.instances)
    if (in.ann_id == id) return in;
  FAIL("annotation id " << id << " not in image " << im.id);
  throw 0;
}

std::string all_warnings(const CocoDataset& ds) {
  std::string s;
  for (auto& w : ds.warnings) s += w + "\n";
  return s;
}

// ------------------------------------------------------------------------------------------------
// Painted images: every masked instance is filled with its own colour, so that after a transform
// the instance's mask must coincide with the pixels of that colour.
const cv::Vec3b kPalette[8] = {{255, 0, 0},   {0, 255, 0},   {0, 0, 255},     {255, 255, 0},
                               {255, 0, 255}, {0, 255, 255}, {255, 255, 255}, {0, 0, 0}};
const cv::Scalar kBg(40, 40, 40);

struct Painted {
  ImageRecord rec;
  cv::Mat rgb;
  std::map<int64_t, cv::Vec3b> colour;  // ann id -> colour
};

std::vector<float> rect_poly(float x1, float y1, float x2, float y2) { return {x1, y1, x2, y1, x2, y2, x1, y2}; }

// W x H image with: a rectangle (class 0), a triangle (class 1), an RLE ellipse (class 2), a two-part
// polygon (class 1), all painted, and a box-only instance (class 0, not painted).
Painted make_painted(int W, int H, int64_t id, int palette_offset) {
  Painted p;
  p.rec.id = id;
  p.rec.width = W;
  p.rec.height = H;
  p.rec.file_name = "painted_" + std::to_string(id) + ".png";
  p.rec.path = p.rec.file_name;
  p.rgb = cv::Mat(H, W, CV_8UC3, kBg);
  auto add = [&](Instance in) {
    in.ann_id = id * 100 + static_cast<int64_t>(p.rec.instances.size());
    p.rec.instances.push_back(in);
  };
  Instance a;
  a.class_id = 0;
  a.polygons = {rect_poly(0.08f * W, 0.1f * H, 0.4f * W, 0.42f * H)};
  add(a);
  Instance b;
  b.class_id = 1;
  b.polygons = {{0.55f * W, 0.08f * H, 0.93f * W, 0.2f * H, 0.62f * W, 0.44f * H}};
  add(b);
  Instance c;
  c.class_id = 2;
  cv::Mat em = cv::Mat::zeros(H, W, CV_8UC1);
  cv::ellipse(em, cv::Point(W / 4, 3 * H / 4), cv::Size(W / 7, H / 7), 20, 0, 360, cv::Scalar(1), cv::FILLED);
  c.rle = rle_from_mask(em);
  add(c);
  Instance d;
  d.class_id = 1;
  d.polygons = {rect_poly(0.6f * W, 0.6f * H, 0.72f * W, 0.75f * H), rect_poly(0.8f * W, 0.8f * H, 0.92f * W, 0.92f * H)};
  add(d);
  Instance e;  // box only
  e.class_id = 0;
  e.box[0] = 0.44f * W, e.box[1] = 0.47f * H, e.box[2] = 0.54f * W, e.box[3] = 0.56f * H;
  add(e);
  int k = 0;
  for (auto& in : p.rec.instances) {
    if (!in.has_mask()) continue;
    const cv::Vec3b col = kPalette[(palette_offset + k++) % 8];
    cv::Mat m = rasterize_instance(in, W, H);
    REQUIRE(cv::countNonZero(m) > 20);
    cv::Rect r = mask_bbox(m);
    in.box[0] = float(r.x), in.box[1] = float(r.y), in.box[2] = float(r.br().x), in.box[3] = float(r.br().y);
    p.rgb.setTo(cv::Scalar(col[0], col[1], col[2]), m);
    p.colour[in.ann_id] = col;
  }
  return p;
}

cv::Mat full_mask(const SampleInstance& si, cv::Size sz) {
  cv::Mat m = cv::Mat::zeros(sz, CV_8UC1);
  if (!si.mask.empty()) si.mask.mask.copyTo(m(si.mask.roi));
  return m;
}

// Pixels within `tol` of colour c in every channel.
cv::Mat colour_pixels(const cv::Mat& img, cv::Vec3b c, int tol) {
  cv::Mat lo, out;
  cv::inRange(img, cv::Scalar(std::max(0, c[0] - tol), std::max(0, c[1] - tol), std::max(0, c[2] - tol)),
              cv::Scalar(std::min(255, c[0] + tol), std::min(255, c[1] + tol), std::min(255, c[2] + tol)), out);
  return out / 255;
}

// Boxes enclose their masks tightly, and each colour's pixels coincide with the union of the masks
// of the instances painted in it: exactly (integer transforms) or up to interpolation at the edges.
void check_geometry(const std::vector<SampleInstance>& insts, const cv::Mat& img,
                    const std::map<int64_t, cv::Vec3b>& colour, bool exact) {
  const cv::Rect canvas(0, 0, img.cols, img.rows);
  std::map<int, cv::Mat> by_colour;  // packed colour -> union mask
  std::map<int, cv::Vec3b> col_of;
  for (const auto& si : insts) {
    if (!si.has_mask) continue;
    INFO("annotation " << si.ann_id);
    REQUIRE(!si.mask.empty());
    REQUIRE((si.mask.roi & canvas) == si.mask.roi);
    REQUIRE(si.mask.mask.size() == si.mask.roi.size());
    double mn, mx;
    cv::minMaxLoc(si.mask.mask, &mn, &mx);
    CHECK(mn >= 0);
    CHECK(mx == 1);
    cv::Mat m = full_mask(si, img.size());
    const cv::Rect t = mask_bbox(m);
    // The box is the mask's tight bounds: it encloses every mask pixel and no more.
    CHECK(si.box[0] == float(t.x));
    CHECK(si.box[1] == float(t.y));
    CHECK(si.box[2] == float(t.br().x));
    CHECK(si.box[3] == float(t.br().y));
    auto it = colour.find(si.ann_id);
    REQUIRE(it != colour.end());
    const int key = it->second[0] << 16 | it->second[1] << 8 | it->second[2];
    col_of[key] = it->second;
    if (!by_colour.count(key)) by_colour[key] = cv::Mat::zeros(img.size(), CV_8UC1);
    cv::bitwise_or(by_colour[key], m, by_colour[key]);
  }
  for (auto& [key, m] : by_colour) {
    const cv::Vec3b c = col_of[key];
    INFO("colour " << int(c[0]) << "," << int(c[1]) << "," << int(c[2]) << "; mask pixels " << cv::countNonZero(m));
    if (exact) {
      cv::Mat cp = colour_pixels(img, c, 0);
      CHECK(same(cp, m));
    } else {
      cv::Mat cp = colour_pixels(img, c, 2);
      cv::Mat inner, outer, miss, extra;
      // Outside the canvas counts as outside the mask (the instance's edge may lie beyond it).
      cv::erode(m, inner, cv::Mat::ones(5, 5, CV_8UC1), cv::Point(-1, -1), 1, cv::BORDER_CONSTANT, cv::Scalar(0));
      cv::dilate(m, outer, cv::Mat::ones(3, 3, CV_8UC1));
      cv::subtract(inner, cp, miss, cv::noArray(), CV_8U);  // mask interior not of the colour
      miss = miss > 0;
      cv::subtract(cp, outer, extra, cv::noArray(), CV_8U);  // colour outside the mask
      extra = extra > 0;
      if (cv::countNonZero(miss)) {
        std::vector<cv::Point> pts;
        cv::findNonZero(miss, pts);
        for (auto& q : pts) {
          std::ostringstream o;
          o << "miss at " << q << " colour " << img.at<cv::Vec3b>(q) << " nb:";
          for (int dy = -2; dy <= 2; ++dy) { o << "\n"; for (int dx = -2; dx <= 2; ++dx) { cv::Point r = q + cv::Point(dx, dy); if (canvas.contains(r)) o << img.at<cv::Vec3b>(r) << int(m.at<uint8_t>(r)) << " "; } }
          UNSCOPED_INFO(o.str());
        }
      }
      CHECK(cv::countNonZero(miss) == 0);
      CHECK(cv::countNonZero(extra) == 0);
      const int area = cv::countNonZero(m);
      if (area > 60) {
        cv::Mat inter, uni;
        cv::bitwise_and(m, cp, inter);
        cv::bitwise_or(m, cp, uni);
        CHECK(double(cv::countNonZero(inter)) / cv::countNonZero(uni) > 0.8);
      }
    }
  }
}

// The class masks of a sample are the union of its instances' masks, and boxes are its targets.
void check_sample_consistency(const Sample& s, int nc) {
  REQUIRE(int(s.class_masks.size()) == nc);
  std::vector<cv::Mat> expect;
  for (int c = 0; c < nc; ++c) expect.push_back(cv::Mat::zeros(s.image.size(), CV_8UC1));
  size_t targets = 0;
  for (const auto& si : s.instances) {
    if (si.has_mask) cv::bitwise_or(expect[si.class_id], full_mask(si, s.image.size()), expect[si.class_id]);
    if (si.is_target) {
      CHECK_FALSE(si.iscrowd);
      ++targets;
    }
  }
  for (int c = 0; c < nc; ++c) CHECK(same(s.class_masks[c], expect[c]));
  CHECK(s.boxes.size() == targets);
  size_t k = 0;
  for (const auto& si : s.instances)
    if (si.is_target) {
      REQUIRE(k < s.boxes.size());
      CHECK(s.boxes[k].class_id == si.class_id);
      CHECK(s.boxes[k].x1 == si.box[0]);
      CHECK(s.boxes[k].y2 == si.box[3]);
      ++k;
    }
}

const SampleInstance* find_inst(const std::vector<SampleInstance>& v, int64_t ann) {
  for (auto& s : v)
    if (s.ann_id == ann) return &s;
  return nullptr;
}

// A dataset of painted images on disk.
struct PaintedSet {
  TempDir dir;
  std::shared_ptr<CocoDataset> ds = std::make_shared<CocoDataset>();
  std::map<int64_t, cv::Vec3b> colour;
  std::vector<Painted> painted;
  PaintedSet(int n, int W, int H) {
    ds->class_names = default_class_names();
    ds->source = "painted";
    for (int i = 0; i < n; ++i) {
      Painted p = make_painted(W + 8 * (i % 3), H - 6 * (i % 2), i + 1, i * 3);
      p.rec.path = dir / p.rec.file_name;
      write_png(p.rec.path, p.rgb);
      for (auto& [k, v] : p.colour) colour[k] = v;
      ds->images.push_back(p.rec);
      painted.push_back(std::move(p));
    }
  }
};

PipelineConfig no_aug_config(int imgsz) {
  PipelineConfig c;
  c.imgsz = imgsz;
  c.hsv_h = c.hsv_s = c.hsv_v = 0;
  c.translate = c.scale = c.degrees = 0;
  c.flipud = c.fliplr = 0;
  c.mosaic = c.mixup = 0;
  return c;
}

struct Run {
  int status;
  std::string out;
};

Run run(const std::string& cmd) {
  Run r{0, ""};
  FILE* p = ::popen((cmd + " 2>&1").c_str(), "r");
  REQUIRE(p != nullptr);
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) r.out.append(buf, n);
  const int st = ::pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

}  // namespace

// =================================================================================================
// Mask codecs
// =================================================================================================

TEST_CASE("compressed RLE strings decode and encode as COCO's LEB128-like code", "[data][mask]") {
  // Hand-encoded: 3 -> '3'; 2 -> '2'; 4 -> '4'; 1 - counts[1] = -1 -> 'O'.
  Rle r;
  r.height = 5, r.width = 2, r.counts = {3, 2, 4, 1};
  CHECK(rle_to_string(r) == "324O");
  CHECK(rle_from_string("324O", 5, 2).counts == r.counts);
  // 100 -> "T3", 5 -> "5", 20 -> "d0" (bit 4 set: continuation), 5-5=0 -> "0", 1070-20=1050 -> "jP1".
  const std::vector<uint32_t> counts = {100, 5, 20, 5, 1070};
  Rle big;
  big.height = 30, big.width = 40, big.counts = counts;
  CHECK(rle_to_string(big) == "T35d00jP1");
  CHECK(rle_from_string("T35d00jP1", 30, 40).counts == counts);
  CHECK(rle_from_string("T35WR1", 30, 40).counts == std::vector<uint32_t>{100, 5, 1095});
  // Column-major: pixels 100..104 are column 3, rows 10..14; 125..129 column 4, rows 5..9.
  cv::Mat m = rle_to_mask(big);
  cv::Mat expect = cv::Mat::zeros(30, 40, CV_8UC1);
  expect(cv::Rect(3, 10, 1, 5)).setTo(1);
  expect(cv::Rect(4, 5, 1, 5)).setTo(1);
  CHECK(same(m, expect));
  CHECK(rle_area(big) == 10);
  CHECK(rle_bbox(big) == cv::Rect(3, 5, 2, 10));
  RegionMask reg = rle_to_region(big);
  CHECK(reg.roi == cv::Rect(3, 5, 2, 10));
  CHECK(same(reg.mask, expect(reg.roi)));
  CHECK(reg.area() == 10);

  // Random masks round trip through mask -> RLE -> string -> RLE -> mask.
  cv::RNG rng(5);
  for (int t = 0; t < 20; ++t) {
    const int h = 1 + rng.uniform(0, 40), w = 1 + rng.uniform(0, 40);
    cv::Mat mk(h, w, CV_8UC1);
    rng.fill(mk, cv::RNG::UNIFORM, 0, 2);
    if (t % 3 == 0) mk.setTo(1);
    Rle e = rle_from_mask(mk);
    CHECK(rle_total(e) == uint64_t(h) * w);
    Rle d = rle_from_string(rle_to_string(e), h, w);
    CHECK(d.counts == e.counts);
    CHECK(same(rle_to_mask(d), mk));
  }
  CHECK_THROWS_WITH(rle_from_string("32 4", 5, 2), Contains("invalid character"));
  CHECK_THROWS_WITH(rle_from_string("3l", 5, 2), Contains("ends inside a count"));
}

TEST_CASE("polygons rasterise by the COCO rule", "[data][mask]") {
  // An integer rectangle covers exactly the pixels [x1, x2) x [y1, y2) (COCO: area w*h).
  cv::Mat m = rle_to_mask(rle_from_polygon(rect_poly(2, 3, 7, 9), 12, 10));
  CHECK(same(m, rect_mask(10, 12, cv::Rect(2, 3, 5, 6))));
  CHECK(rle_area(rle_from_polygon(rect_poly(0, 0, 10, 10), 20, 20)) == 100);
  // A triangle: a pixel is inside when its center is (exact away from the boundary).
  const std::vector<float> tri = {5.3f, 4.1f, 57.8f, 20.6f, 18.2f, 44.9f};
  cv::Mat t = rle_to_mask(rle_from_polygon(tri, 50, 60));
  std::vector<cv::Point2f> pts = {{5.3f, 4.1f}, {57.8f, 20.6f}, {18.2f, 44.9f}};
  int checked = 0;
  for (int y = 0; y < 50; ++y)
    for (int x = 0; x < 60; ++x) {
      const double d = cv::pointPolygonTest(pts, cv::Point2f(x + 0.5f, y + 0.5f), true);
      if (std::abs(d) < 0.35) continue;
      INFO("pixel " << x << "," << y << " distance " << d);
      CHECK((t.at<uint8_t>(y, x) == 1) == (d > 0));
      ++checked;
    }
  CHECK(checked > 2500);
  // Partly outside the image: clipped, never written out of bounds.
  cv::Mat o = rle_to_mask(rle_from_polygon({-20, -5, 30, -5, 30, 8, -20, 8}, 10, 12));
  CHECK(same(o, rect_mask(12, 10, cv::Rect(0, 0, 12, 8))));
  // Entirely outside, degenerate and empty polygons: empty masks.
  CHECK(rle_area(rle_from_polygon({50, 50, 60, 50, 60, 60}, 10, 12)) == 0);
  CHECK(rle_area(rle_from_polygon({1, 1, 5, 5, 9, 9}, 10, 12)) == 0);
  CHECK(rle_area(rle_from_polygon({}, 10, 12)) == 0);
  CHECK(rle_total(rle_from_polygon({1, 1, 5, 5, 9, 9}, 10, 12)) == 120);
}

// =================================================================================================
// COCO reader
// =================================================================================================

TEST_CASE("COCO reader: every annotation form", "[data][coco]") {
  TempDir d;
  blank_png(d / "img1.png", 40, 30);
  blank_png(d / "sub/img2.png", 40, 30);
  blank_png(d / "img3.png", 40, 30);
  blank_png(d / "img4.png", 40, 30);
  const std::string text = R"({
    "info": {"description": "hand-written"},
    "images": [
      {"id": 1, "file_name": "img1.png", "width": 40, "height": 30},
      {"id": 2, "file_name": "sub/img2.png", "width": 40, "height": 30},
      {"id": 3, "file_name": "img3.png", "width": 40, "height": 30},
      {"id": 4, "file_name": "C:\\export\\images\\img4.png", "width": 40, "height": 30}
    ],
    "categories": [
      {"id": 0, "name": "uav-landing", "supercategory": "none"},
      {"id": 3, "name": "Nest", "supercategory": "uav-landing"},
      {"id": 7, "name": "QR code"},
      {"id": 12, "name": "HOUSE"},
      {"id": 20, "name": "qrcode"}
    ],
    "annotations": [
      {"id": 101, "image_id": 1, "category_id": 3, "segmentation": [[2,3, 12,3, 12,10, 2,10]],
       "bbox": [2,3,10,7], "area": 70, "iscrowd": 0},
      {"id": 102, "image_id": 1, "category_id": 7,
       "segmentation": [[20,2, 24,2, 24,6, 20,6], [30,10, 34,10, 34,14, 30,14]],
       "bbox": [20,2,14,12], "area": 32, "iscrowd": 0},
      {"id": 103, "image_id": 2, "category_id": 12,
       "segmentation": {"counts": [160,5,25,5,25,5,975], "size": [30,40]}, "bbox": [5,10,3,5], "area": 15, "iscrowd": 0},
      {"id": 104, "image_id": 2, "category_id": 3,
       "segmentation": {"counts": "T35d00jP1", "size": [30,40]}, "iscrowd": 1},
      {"id": 105, "image_id": 2, "category_id": 20, "segmentation": [30,20, 38,20, 38,26, 30,26], "iscrowd": false},
      {"id": 106, "image_id": 4, "category_id": 7, "segmentation": [], "bbox": [1,1,5,5], "area": 25, "iscrowd": 0}
    ]
  })";
  write_text(d / "annotations/instances_train.json", text);
  CocoDataset ds = load_coco(d / "annotations/instances_train.json", d.path.string());
  INFO(all_warnings(ds));
  CHECK(ds.warnings.empty());
  CHECK(ds.class_names == std::vector<std::string>{"nest", "qrcode", "house"});
  REQUIRE(ds.images.size() == 4);
  CHECK(ds.num_instances() == 6);

  const ImageRecord& im1 = image_by_id(ds, 1);
  CHECK(im1.path == d / "img1.png");
  const Instance& a = ann_by_id(im1, 101);
  CHECK(a.class_id == 0);
  CHECK(a.category_id == 3);
  CHECK_FALSE(a.iscrowd);
  CHECK(a.box[0] == 2);
  CHECK(a.box[1] == 3);
  CHECK(a.box[2] == 12);
  CHECK(a.box[3] == 10);
  CHECK(a.area == 70);
  CHECK(same(rasterize_instance(a, 40, 30), rect_mask(40, 30, cv::Rect(2, 3, 10, 7))));
  const Instance& b = ann_by_id(im1, 102);  // multi-polygon, "QR code" -> qrcode
  CHECK(b.class_id == 1);
  CHECK(b.polygons.size() == 2);
  cv::Mat bm = rect_mask(40, 30, cv::Rect(20, 2, 4, 4)) | rect_mask(40, 30, cv::Rect(30, 10, 4, 4));
  CHECK(same(rasterize_instance(b, 40, 30), bm));

  const ImageRecord& im2 = image_by_id(ds, 2);
  CHECK(im2.path == d / "sub/img2.png");
  const Instance& c = ann_by_id(im2, 103);  // uncompressed RLE, column-major
  CHECK(c.class_id == 2);
  REQUIRE(c.rle.has_value());
  CHECK(same(rasterize_instance(c, 40, 30), rect_mask(40, 30, cv::Rect(5, 10, 3, 5))));
  const Instance& cr = ann_by_id(im2, 104);  // compressed RLE, crowd, no bbox: box from the mask
  CHECK(cr.class_id == 0);
  CHECK(cr.iscrowd);
  CHECK(cr.box[0] == 3);
  CHECK(cr.box[1] == 5);
  CHECK(cr.box[2] == 5);
  CHECK(cr.box[3] == 15);
  CHECK(cr.area == 10);
  cv::Mat crm = rect_mask(40, 30, cv::Rect(3, 10, 1, 5)) | rect_mask(40, 30, cv::Rect(4, 5, 1, 5));
  CHECK(same(rasterize_instance(cr, 40, 30), crm));
  const Instance& f = ann_by_id(im2, 105);  // flat polygon, category id 20 "qrcode" -> qrcode as well
  CHECK(f.class_id == 1);
  CHECK_FALSE(f.iscrowd);
  CHECK(f.box[0] == 30);
  CHECK(f.box[3] == 26);
  CHECK(f.area == 48);

  // Per-class masks: the crowd region belongs to its class; boxes leave crowds out unless asked.
  auto cm = rasterize_class_masks(im2, 3);
  REQUIRE(cm.size() == 3);
  CHECK(same(cm[0], crm));
  CHECK(same(cm[1], rect_mask(40, 30, cv::Rect(30, 20, 8, 6))));
  CHECK(same(cm[2], rect_mask(40, 30, cv::Rect(5, 10, 3, 5))));
  CHECK(instance_boxes(im2).size() == 2);
  CHECK(instance_boxes(im2, 0, 0, true).size() == 3);
  // At another resolution: polygons rasterised at the output size, RLE resampled.
  auto cm2 = rasterize_class_masks(im2, 3, 80, 60);
  CHECK(same(cm2[1], rect_mask(80, 60, cv::Rect(60, 40, 16, 12))));
  CHECK(same(cm2[2], rect_mask(80, 60, cv::Rect(10, 20, 6, 10))));
  auto bx = instance_boxes(im2, 80, 60);
  CHECK(bx[0].x1 == 10);
  CHECK(bx[0].y2 == 30);
  CHECK(same(rasterize_instance(a, 40, 30, 20, 15)(cv::Rect(2, 3, 3, 1)), cv::Mat::ones(1, 3, CV_8UC1)));

  CHECK(image_by_id(ds, 3).instances.empty());  // background image kept
  const ImageRecord& im4 = image_by_id(ds, 4);  // Windows path in file_name: found by its file name
  CHECK(im4.path == d / "img4.png");
  const Instance& g = ann_by_id(im4, 106);  // box only
  CHECK_FALSE(g.has_mask());
  CHECK(g.box[2] == 6);
  CHECK(cv::countNonZero(rasterize_instance(g, 40, 30)) == 0);
}

TEST_CASE("COCO reader accepts what a plain writer produces - and the class list is configurable", "[data][coco]") {
  TempDir d;
  blank_png(d / "f0.jpg.png", 64, 48);
  cv::imwrite(d / "f1.jpg", cv::Mat(48, 64, CV_8UC3, cv::Scalar(1, 2, 3)));
  json root;
  root["images"] = {{{"id", 0}, {"file_name", "f0.jpg.png"}, {"width", 64}, {"height", 48}},
                    {{"id", 1}, {"file_name", "f1.jpg"}, {"width", 64}, {"height", 48}}};
  root["annotations"] = {
      {{"id", 0}, {"image_id", 0}, {"category_id", 0}, {"segmentation", {rect_poly(4, 4, 20, 30)}}, {"bbox", {4, 4, 16, 26}}, {"area", 416.0}, {"iscrowd", 0}},
      {{"id", 1}, {"image_id", 1}, {"category_id", 1}, {"segmentation", {rect_poly(30, 10, 40, 20)}}, {"bbox", {30, 10, 10, 10}}, {"area", 100.0}, {"iscrowd", 0}},
      {{"id", 2}, {"image_id", 1}, {"category_id", 2}, {"segmentation", {rect_poly(1, 1, 9, 9)}}, {"bbox", {1, 1, 8, 8}}, {"area", 64.0}, {"iscrowd", 0}}};
  root["categories"] = {{{"id", 0}, {"name", "nest"}}, {{"id", 1}, {"name", "qrcode"}}, {{"id", 2}, {"name", "house"}}};
  write_text(d / "plain.json", root.dump(2));
  CocoDataset ds = load_coco(d / "plain.json", d.path.string());
  INFO(all_warnings(ds));
  CHECK(ds.warnings.empty());
  REQUIRE(ds.images.size() == 2);
  CHECK(ds.num_instances() == 3);
  CHECK(image_by_id(ds, 0).instances[0].class_id == 0);
  CHECK(image_by_id(ds, 1).instances[1].class_id == 2);
  CHECK(decode_image_rgb(image_by_id(ds, 1).path, 64, 48).size() == cv::Size(64, 48));
  // An empty image_dir resolves against the annotation file's folder.
  CHECK(load_coco(d / "plain.json", "").images.size() == 2);

  // Configurable classes with aliases: "House" -> 0, "nest|nido" -> 1; qrcode is then unknown.
  CocoOptions opt;
  opt.class_names = {"House", "nest|nido"};
  root["categories"][0]["name"] = "Nido";
  write_text(d / "plain2.json", root.dump());
  CocoDataset d2 = load_coco(d / "plain2.json", d.path.string(), opt);
  CHECK(d2.class_names == std::vector<std::string>{"House", "nest"});
  CHECK(image_by_id(d2, 0).instances.at(0).class_id == 1);
  CHECK(image_by_id(d2, 1).instances.size() == 1);
  CHECK(image_by_id(d2, 1).instances.at(0).class_id == 0);
  REQUIRE(d2.warnings.size() == 1);
  CHECK_THAT(d2.warnings[0], Contains("plain2.json") && Contains("'qrcode'") && Contains("annotation id 1"));
  CHECK(match_class(default_class_names(), "QR-Code") == 1);
  CHECK(match_class(default_class_names(), "qr_code") == 1);
  CHECK(match_class(default_class_names(), " HOUSE ") == 2);
  CHECK(match_class(default_class_names(), "person") == -1);
  CHECK(match_class(default_class_names(), "") == -1);
}

TEST_CASE("COCO reader: fatal errors name the file and the annotation", "[data][coco][errors]") {
  TempDir d;
  blank_png(d / "a.png", 40, 30);
  const std::string file = d / "bad.json";
  auto load = [&](const std::string& text, CocoOptions opt = {}) {
    write_text(file, text);
    return load_coco(file, d.path.string(), opt);
  };
  const std::string img = R"("images": [{"id": 1, "file_name": "a.png", "width": 40, "height": 30}])";
  const std::string cats = R"("categories": [{"id": 1, "name": "nest"}, {"id": 2, "name": "person"}])";
  auto with_ann = [&](const std::string& ann) { return "{" + img + ", " + cats + R"(, "annotations": [)" + ann + "]}"; };

  CHECK_THROWS_WITH(load_coco(d / "nonexistent.json", d.path.string()), Contains("nonexistent.json") && Contains("cannot open"));
  CHECK_THROWS_WITH(load(R"({"images": [ {"id": 1,)"), Contains("bad.json") && Contains("malformed JSON"));
  CHECK_THROWS_WITH(load(""), Contains("bad.json") && Contains("malformed JSON"));
  // Found by fuzzing (tests/fuzz/regressions/coco): a number too large for a double was nlohmann's out_of_range,
  // not DataError.
  CHECK_THROWS_WITH(load(R"({"images": [{"id": 1, "file_name": "a.png", "width": 1e309}]})"),
                    Contains("bad.json") && Contains("malformed JSON") && Contains("1e309"));
  CHECK_THROWS_WITH(load("[1, 2]"), Contains("bad.json") && Contains("top level"));
  CHECK_THROWS_WITH(load("{" + img + "}"), Contains("bad.json") && Contains("'categories'"));
  CHECK_THROWS_WITH(load("{" + cats + "}"), Contains("bad.json") && Contains("'images'"));
  CHECK_THROWS_WITH(load(R"({"images": [{"id": 1, "file_name": "a.png"}, {"id": 1, "file_name": "a.png"}], )" + cats + "}"),
                    Contains("bad.json") && Contains("image id 1") && Contains("twice"));
  CHECK_THROWS_WITH(load(R"({"images": [{"id": "x", "file_name": "a.png"}], )" + cats + "}"), Contains("bad.json") && Contains("images[0]"));
  CHECK_THROWS_WITH(load(R"({"images": [], "categories": [{"id": 1, "name": "nest"}, {"id": 1, "name": "house"}]})"),
                    Contains("category id 1") && Contains("twice"));
  CHECK_THROWS_WITH(load(R"({"images": [], "categories": [{"id": 1}]})"), Contains("bad.json") && Contains("'name'"));
  // Wrong JSON types inside annotations.
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "category_id": 1, "segmentation": "polygon"})")),
                    Contains("bad.json") && Contains("annotation id 7") && Contains("segmentation"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "category_id": 1, "segmentation": [[1, 2, "3", 4, 5, 6]]})")),
                    Contains("bad.json") && Contains("annotation id 7") && Contains("not a number"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "category_id": 1, "bbox": [1, 2, 3]})")),
                    Contains("annotation id 7") && Contains("bbox"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "segmentation": []})")),
                    Contains("annotation id 7") && Contains("category_id"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "category_id": 1})")), Contains("annotation id 7") && Contains("image_id"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "category_id": 1, "segmentation": {"counts": [1, -2], "size": [30, 40]}})")),
                    Contains("annotation id 7") && Contains("non-negative"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "category_id": 1, "segmentation": {"counts": [1200]}})")),
                    Contains("annotation id 7") && Contains("'size'"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "category_id": 1, "iscrowd": "yes"})")),
                    Contains("annotation id 7") && Contains("iscrowd"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 7, "image_id": 1, "category_id": 1, "segmentation": [[1,1,5,1,5,5]]}, 3)")),
                    Contains("annotations[1]") && Contains("not an object"));
  // Strict modes turn the skips into errors.
  CocoOptions strict;
  strict.unknown_categories_fatal = true;
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 9, "image_id": 1, "category_id": 2, "bbox": [1, 1, 4, 4]})"), strict),
                    Contains("bad.json") && Contains("annotation id 9") && Contains("'person'"));
  CHECK_THROWS_WITH(load(with_ann(R"({"id": 9, "image_id": 1, "category_id": 5, "bbox": [1, 1, 4, 4]})"), strict),
                    Contains("annotation id 9") && Contains("category_id 5"));
  CocoOptions missing_fatal;
  missing_fatal.missing_images_fatal = true;
  CHECK_THROWS_WITH(load(R"({"images": [{"id": 4, "file_name": "gone.png", "width": 4, "height": 4}], )" + cats + "}", missing_fatal),
                    Contains("bad.json") && Contains("image id 4") && Contains("gone.png") && Contains("not found"));
}

TEST_CASE("COCO reader: skips with a warning naming the file and the ids", "[data][coco][errors]") {
  TempDir d;
  blank_png(d / "a.png", 40, 30);
  blank_png(d / "b.png", 50, 20);
  write_text(d / "empty.png", "");
  write_text(d / "garbage.png", "this is not an image at all");
  const std::string text = R"({
    "images": [
      {"id": 1, "file_name": "a.png", "width": 40, "height": 30},
      {"id": 2, "file_name": "missing.png", "width": 40, "height": 30},
      {"id": 3, "file_name": "empty.png", "width": 40, "height": 30},
      {"id": 4, "file_name": "garbage.png", "width": 40, "height": 30},
      {"id": 5, "file_name": "b.png", "width": 40, "height": 30},
      {"id": 6, "file_name": "b.png"},
      {"id": 7, "file_name": "a.png", "width": 0, "height": 0}
    ],
    "categories": [{"id": 1, "name": "Nest"}, {"id": 2, "name": "person"}, {"id": 3, "name": "House"}],
    "annotations": [
      {"id": 11, "image_id": 1, "category_id": 1, "segmentation": [[30,20, 100,20, 100,28, 30,28]], "iscrowd": 0},
      {"id": 12, "image_id": 1, "category_id": 1, "segmentation": [[50,40, 60,40, 60,50]], "iscrowd": 0},
      {"id": 13, "image_id": 1, "category_id": 2, "segmentation": [[1,1, 5,1, 5,5]], "iscrowd": 0},
      {"id": 14, "image_id": 1, "category_id": 99, "segmentation": [[1,1, 5,1, 5,5]], "iscrowd": 0},
      {"id": 15, "image_id": 42, "category_id": 1, "segmentation": [[1,1, 5,1, 5,5]], "iscrowd": 0},
      {"id": 16, "image_id": 1, "category_id": 3, "segmentation": {"counts": [1200], "size": [20, 60]}},
      {"id": 17, "image_id": 1, "category_id": 3, "segmentation": {"counts": [100, 5, 10], "size": [30, 40]}},
      {"id": 18, "image_id": 1, "category_id": 3, "segmentation": {"counts": "T3 5", "size": [30, 40]}},
      {"id": 19, "image_id": 1, "category_id": 1, "segmentation": [[1,1, 5,1, 5]], "iscrowd": 0},
      {"id": 20, "image_id": 1, "category_id": 1, "segmentation": [[1,1, 5,5]], "bbox": [1, 1, 4, 4]},
      {"id": 21, "image_id": 1, "category_id": 1, "bbox": [10, 10, 0, 5]},
      {"id": 22, "image_id": 1, "category_id": 1, "bbox": [100, 100, 5, 5]},
      {"id": 23, "image_id": 1, "category_id": 1},
      {"id": 24, "image_id": 2, "category_id": 1, "bbox": [1, 1, 4, 4]},
      {"id": 25, "image_id": 1, "category_id": 1, "segmentation": [[2,2, 8,2, 8,8, 2,8]], "iscrowd": 0},
      {"id": 25, "image_id": 6, "category_id": 3, "segmentation": [[0,0, 10,0, 10,10, 0,10]], "iscrowd": 0}
    ]
  })";
  write_text(d / "warn.json", text);
  CocoDataset ds = load_coco(d / "warn.json", d.path.string());
  const std::string w = all_warnings(ds);
  INFO(w);
  for (const auto& line : ds.warnings) CHECK_THAT(line, Contains("warn.json"));
  auto has = [&](std::initializer_list<std::string> parts) {
    for (const auto& line : ds.warnings) {
      bool all = true;
      for (const auto& p : parts) all = all && line.find(p) != std::string::npos;
      if (all) return true;
    }
    return false;
  };
  // Images.
  CHECK(has({"image id 2", "missing.png", "not found"}));
  CHECK(has({"image id 3", "empty.png", "empty (0 bytes)"}));
  CHECK(has({"image id 4", "garbage.png", "not a readable image"}));
  CHECK(has({"image id 5", "50x20", "40x30", "skipped"}));
  CHECK(has({"image id 7", "width/height 0x0", "40x30"}));  // zero size in the file: the image's own size is used
  // Annotations.
  CHECK(has({"annotation id 11", "a.png", "out of range", "clipped"}));
  CHECK(has({"annotation id 12", "entirely outside"}));
  CHECK(has({"annotation id 12", "no usable polygon", "skipped"}));
  CHECK(has({"'person'", "annotation id 13", "skipped"}));
  CHECK(has({"category_id 99", "annotation id 14"}));
  CHECK(has({"image id not in 'images'", "annotation id 15"}));
  CHECK(has({"annotation id 16", "RLE size [20, 60]", "[30, 40]"}));
  CHECK(has({"annotation id 17", "sum to 115"}));
  CHECK(has({"annotation id 18", "invalid character"}));
  CHECK(has({"annotation id 19", "odd number of coordinates"}));
  CHECK(has({"annotation id 20", "fewer than 3 points"}));
  CHECK(has({"annotation id 21", "zero or negative size"}));
  CHECK(has({"annotation id 22", "outside"}));
  CHECK(has({"annotation id 23", "neither a segmentation nor a bbox"}));
  CHECK(has({"annotation id 25", "used twice"}));
  CHECK_FALSE(has({"annotation id 24"}));  // its image was skipped and already warned about

  // What survives: images 1, 6 (size read from the file), 7; instances 11 (clipped), 25, 25.
  std::set<int64_t> ids;
  for (auto& im : ds.images) ids.insert(im.id);
  CHECK(ids == std::set<int64_t>{1, 6, 7});
  const ImageRecord& i6 = image_by_id(ds, 6);
  CHECK(i6.width == 50);
  CHECK(i6.height == 20);
  CHECK(i6.instances.size() == 1);
  const ImageRecord& i1 = image_by_id(ds, 1);
  std::set<int64_t> anns;
  for (auto& in : i1.instances) anns.insert(in.ann_id);
  CHECK(anns == std::set<int64_t>{11, 25});
  const Instance& clipped = ann_by_id(i1, 11);
  CHECK(same(rasterize_instance(clipped, 40, 30), rect_mask(40, 30, cv::Rect(30, 20, 10, 8))));
  CHECK(clipped.box[2] == 40);

  // Zero-size image when the files are not checked.
  CocoOptions nocheck;
  nocheck.check_images = false;
  write_text(d / "zero.json", R"({"images": [{"id": 8, "file_name": "x.png", "width": 0, "height": 480}], "categories": []})");
  CocoDataset z = load_coco(d / "zero.json", d.path.string(), nocheck);
  CHECK(z.images.empty());
  REQUIRE_FALSE(z.warnings.empty());
  CHECK_THAT(z.warnings[0], Contains("zero.json") && Contains("image id 8") && Contains("zero-size image"));
}

// =================================================================================================
// Transforms: boxes and masks stay on the pixels
// =================================================================================================

TEST_CASE("center crop and letterbox: images larger than the crop are cropped - not resized", "[data][pipeline]") {
  Painted p = make_painted(200, 160, 1, 0);
  Work w = make_work(p.rec, p.rgb);
  check_geometry(w.instances, w.image, p.colour, true);

  SECTION("both sides larger: center crop") {
    Work c = center_crop(w, 128, true);
    REQUIRE(c.image.size() == cv::Size(128, 128));
    CHECK(same(c.image, p.rgb(cv::Rect(36, 16, 128, 128))));
    check_geometry(c.instances, c.image, p.colour, true);
    const SampleInstance* src = find_inst(w.instances, 100);  // rectangle 16..80 x 16..67
    const SampleInstance* rect = find_inst(c.instances, 100);
    REQUIRE(rect);
    CHECK(src->box[0] == 16);
    CHECK(src->box[2] == 80);
    CHECK(src->box[3] == 67);
    CHECK(rect->box[0] == 0);  // 16 - 36 clipped
    CHECK(rect->box[1] == 0);
    CHECK(rect->box[2] == 80 - 36);
    CHECK(rect->box[3] == 67 - 16);
    const SampleInstance* box_only = find_inst(c.instances, 104);
    REQUIRE(box_only);
    CHECK(box_only->box[0] == Approx(0.44f * 200 - 36));
  }
  SECTION("both sides smaller: letterbox with 114") {
    Work c = center_crop(w, 256, true);
    REQUIRE(c.image.size() == cv::Size(256, 256));
    CHECK(same(c.image(cv::Rect(28, 48, 200, 160)), p.rgb));
    CHECK(c.image.at<cv::Vec3b>(0, 0) == cv::Vec3b(114, 114, 114));
    CHECK(c.image.at<cv::Vec3b>(255, 255) == cv::Vec3b(114, 114, 114));
    check_geometry(c.instances, c.image, p.colour, true);
    CHECK(find_inst(c.instances, 100)->box[0] == 16 + 28);
    // Without letterbox (mosaic tiles): unchanged.
    CHECK(same(center_crop(w, 256, false).image, p.rgb));
  }
  SECTION("one side larger, one smaller") {
    Work c = center_crop(w, 180, true);
    REQUIRE(c.image.size() == cv::Size(180, 180));
    CHECK(same(c.image(cv::Rect(0, 10, 180, 160)), p.rgb(cv::Rect(10, 0, 180, 160))));
    CHECK(c.image.at<cv::Vec3b>(5, 90) == cv::Vec3b(114, 114, 114));
    check_geometry(c.instances, c.image, p.colour, true);
  }
  SECTION("the validation sample is the same center crop") {
    TempDir d;
    auto ds = std::make_shared<CocoDataset>();
    ds->class_names = default_class_names();
    ImageRecord rec = p.rec;
    rec.path = d / "p.png";
    write_png(rec.path, p.rgb);
    ds->images.push_back(rec);
    PipelineConfig cfg;  // augmentation settings are ignored by val_sample
    cfg.imgsz = 128;
    Pipeline pipe(ds, cfg);
    Sample s = pipe.val_sample(0);
    CHECK(same(s.image, p.rgb(cv::Rect(36, 16, 128, 128))));
    check_geometry(s.instances, s.image, p.colour, true);
    check_sample_consistency(s, 3);
    CHECK(s.boxes.size() == 5);  // 4 masked + box only
    cfg.augment = false;
    Pipeline val(ds, cfg);
    CHECK(same(val.sample(1, 2, 0).image, s.image));
  }
}

TEST_CASE("flips move masks and boxes with the pixels", "[data][pipeline]") {
  Painted p = make_painted(120, 90, 1, 2);
  Work w = make_work(p.rec, p.rgb);
  Work lr = flip_lr(w);
  CHECK(same(lr.image.col(0), p.rgb.col(119)));
  check_geometry(lr.instances, lr.image, p.colour, true);
  const SampleInstance* a = find_inst(w.instances, 100);
  const SampleInstance* b = find_inst(lr.instances, 100);
  CHECK(b->box[0] == 120 - a->box[2]);
  CHECK(b->box[2] == 120 - a->box[0]);
  CHECK(b->box[1] == a->box[1]);
  const SampleInstance* bo = find_inst(lr.instances, 104);  // box only
  CHECK(bo->box[0] == Approx(120 - 0.54f * 120));
  Work ud = flip_ud(w);
  CHECK(same(ud.image.row(0), p.rgb.row(89)));
  check_geometry(ud.instances, ud.image, p.colour, true);
  CHECK(find_inst(ud.instances, 100)->box[1] == 90 - a->box[3]);
  CHECK(find_inst(ud.instances, 104)->box[3] == Approx(90 - 0.47f * 90));
  // Twice is the identity.
  Work back = flip_lr(flip_lr(w));
  CHECK(same(back.image, w.image));
  check_geometry(back.instances, back.image, p.colour, true);
}

TEST_CASE("HSV jitter changes colours - never geometry", "[data][pipeline]") {
  cv::Mat px(1, 3, CV_8UC3);
  px.at<cv::Vec3b>(0, 0) = {255, 0, 0};
  px.at<cv::Vec3b>(0, 1) = {0, 255, 0};
  px.at<cv::Vec3b>(0, 2) = {40, 40, 40};
  cv::Mat v = px.clone();
  hsv_apply(v, 1.0, 1.0, 0.5);  // value halves
  CHECK(v.at<cv::Vec3b>(0, 0) == cv::Vec3b(127, 0, 0));
  CHECK(v.at<cv::Vec3b>(0, 1) == cv::Vec3b(0, 127, 0));
  CHECK(v.at<cv::Vec3b>(0, 2) == cv::Vec3b(20, 20, 20));
  cv::Mat s = px.clone();
  hsv_apply(s, 1.0, 0.0, 1.0);  // no saturation: grey at the same value
  CHECK(s.at<cv::Vec3b>(0, 0) == cv::Vec3b(255, 255, 255));
  cv::Mat h = px.clone();
  hsv_apply(h, 2.0, 1.0, 1.0);  // hue 60 (green, OpenCV units) -> 120 (blue)
  CHECK(h.at<cv::Vec3b>(0, 1) == cv::Vec3b(0, 0, 255));

  // Through the pipeline (HSV only): geometry identical to the validation sample.
  PaintedSet set(3, 96, 80);
  PipelineConfig cfg = no_aug_config(96);
  cfg.hsv_h = 0.015, cfg.hsv_s = 0.7, cfg.hsv_v = 0.4;
  Pipeline pipe(set.ds, cfg);
  for (size_t i = 0; i < 3; ++i) {
    Sample a = pipe.train_sample(11, 0, i), ref = pipe.val_sample(i);
    CHECK_FALSE(same(a.image, ref.image));
    REQUIRE(a.instances.size() == ref.instances.size());
    for (size_t k = 0; k < a.instances.size(); ++k) {
      CHECK(a.instances[k].ann_id == ref.instances[k].ann_id);
      CHECK(a.instances[k].mask.roi == ref.instances[k].mask.roi);
      CHECK(same(a.instances[k].mask.mask, ref.instances[k].mask.mask));
      for (int j = 0; j < 4; ++j) CHECK(a.instances[k].box[j] == ref.instances[k].box[j]);
      if (!a.instances[k].has_mask) continue;
      // Every pixel of one painted instance still has one colour.
      cv::Mat m = full_mask(a.instances[k], a.image.size());
      cv::Mat pix = a.image.reshape(1, a.image.rows * a.image.cols), mk = m.reshape(1, m.rows * m.cols);
      std::set<int> colours;
      for (int r = 0; r < pix.rows; ++r)
        if (mk.at<uint8_t>(r)) colours.insert(pix.at<uint8_t>(r, 0) << 16 | pix.at<uint8_t>(r, 1) << 8 | pix.at<uint8_t>(r, 2));
      CHECK(colours.size() == 1);
    }
    for (int c = 0; c < 3; ++c) CHECK(same(a.class_masks[c], ref.class_masks[c]));
    CHECK(a.boxes.size() == ref.boxes.size());
  }
}

TEST_CASE("random scale / translate / rotate: masks follow the warped pixels", "[data][pipeline]") {
  Painted p = make_painted(160, 160, 1, 1);
  Work w = make_work(p.rec, p.rgb);
  PipelineConfig cfg;
  cfg.degrees = 15;
  cfg.shear = 3;
  int kept = 0;
  for (uint64_t seed = 0; seed < 8; ++seed) {
    INFO("seed " << seed);
    Rng rng(seed);
    double scale = 1;
    cv::Matx23d m = random_affine(rng, cfg, w.image.size(), cv::Size(160, 160), &scale);
    CHECK(scale >= 0.5);
    CHECK(scale <= 1.5);
    Work out = warp_affine(w, m, cv::Size(160, 160), 114, true, scale, cfg);
    check_geometry(out.instances, out.image, p.colour, false);
    // Box-only instances: the warped box encloses the warped corners.
    const SampleInstance* bo = find_inst(out.instances, 104);
    if (bo) {
      const SampleInstance* src = find_inst(w.instances, 104);
      const double cx = 0.5 * (src->box[0] + src->box[2]) - 0.5, cy = 0.5 * (src->box[1] + src->box[3]) - 0.5;
      const double px = m(0, 0) * cx + m(0, 1) * cy + m(0, 2) + 0.5, py = m(1, 0) * cx + m(1, 1) * cy + m(1, 2) + 0.5;
      if (px > 0 && py > 0 && px < 160 && py < 160) {
        CHECK(bo->box[0] <= px);
        CHECK(bo->box[2] >= px);
        CHECK(bo->box[1] <= py);
        CHECK(bo->box[3] >= py);
      }
    }
    kept += static_cast<int>(out.instances.size());
  }
  CHECK(kept > 16);
  // A pure scale by 0.5 about the center: the rectangle's box halves around (80, 80).
  cv::Matx23d half(0.5, 0, 40 - 0.25, 0, 0.5, 40 - 0.25);  // pixel-center convention: x' = 0.5 (x + 0.5) - 0.5 + 40
  Work h = warp_affine(w, half, cv::Size(160, 160), 114);
  check_geometry(h.instances, h.image, p.colour, false);
  const SampleInstance* r0 = find_inst(w.instances, 100);
  const SampleInstance* r1 = find_inst(h.instances, 100);
  REQUIRE(r1);
  CHECK(r1->box[0] == Approx(40 + 0.5 * r0->box[0]).margin(1));
  CHECK(r1->box[2] == Approx(40 + 0.5 * r0->box[2]).margin(1));
  CHECK(r1->box[3] == Approx(40 + 0.5 * r0->box[3]).margin(1));
  // Box candidates: a box shrunk to under 2 px is no longer a detection target, its pixels stay.
  cv::Matx23d tiny(0.02, 0, 10, 0, 0.02, 10);
  Work t = warp_affine(w, tiny, cv::Size(160, 160), 114, true, 0.02, cfg);
  for (const auto& si : t.instances) CHECK_FALSE(si.is_target);
}

TEST_CASE("mosaic places four tiles with their masks - and mosaic + affine stays consistent", "[data][pipeline]") {
  std::array<Painted, 4> ps = {make_painted(140, 100, 1, 0), make_painted(90, 120, 2, 4), make_painted(128, 128, 3, 2),
                               make_painted(150, 150, 4, 6)};
  std::map<int64_t, cv::Vec3b> colour;
  std::array<Work, 4> tiles;
  for (int i = 0; i < 4; ++i) {
    tiles[i] = center_crop(make_work(ps[i].rec, ps[i].rgb), 128, false);
    for (auto& [k, v] : ps[i].colour) colour[k] = v;
  }
  const int s = 128;
  for (auto [xc, yc] : std::vector<std::pair<int, int>>{{128, 128}, {70, 180}, {190, 64}}) {
    INFO("center " << xc << "," << yc);
    Work m = mosaic4(tiles, s, xc, yc);
    REQUIRE(m.image.size() == cv::Size(256, 256));
    check_geometry(m.instances, m.image, colour, true);
    // Tile 0 ends at the center: its bottom-right pixel sits at (xc-1, yc-1).
    CHECK(m.image.at<cv::Vec3b>(yc - 1, xc - 1) == tiles[0].image.at<cv::Vec3b>(tiles[0].image.rows - 1, tiles[0].image.cols - 1));
    CHECK(m.image.at<cv::Vec3b>(yc, xc) == tiles[3].image.at<cv::Vec3b>(0, 0));
    std::set<int64_t> imgs;
    for (auto& si : m.instances) imgs.insert(si.ann_id / 100);
    CHECK(imgs.size() >= 2);
    PipelineConfig cfg;
    Rng rng(static_cast<uint64_t>(xc));
    double scale = 1;
    cv::Matx23d a = random_affine(rng, cfg, m.image.size(), cv::Size(s, s), &scale);
    Work out = warp_affine(m, a, cv::Size(s, s), 114, true, scale, cfg);
    check_geometry(out.instances, out.image, colour, false);
    Sample smp = finish(out, 3);
    check_sample_consistency(smp, 3);
  }
}

TEST_CASE("mixup blends two images and keeps both sets of instances", "[data][pipeline]") {
  Painted p1 = make_painted(96, 96, 1, 0), p2 = make_painted(96, 96, 2, 3);
  Work a = make_work(p1.rec, p1.rgb), b = flip_lr(make_work(p2.rec, p2.rgb));
  Work m = mixup(a, b, 0.4);
  cv::Mat expect;
  cv::addWeighted(a.image, 0.4, b.image, 0.6, 0.0, expect);
  CHECK(same(m.image, expect));
  REQUIRE(m.instances.size() == a.instances.size() + b.instances.size());
  for (const auto& si : m.instances) {
    const SampleInstance* src = find_inst(si.ann_id / 100 == 1 ? a.instances : b.instances, si.ann_id);
    REQUIRE(src);
    CHECK(si.mask.roi == src->mask.roi);
    if (si.has_mask) CHECK(same(si.mask.mask, src->mask.mask));
  }
  // At a pixel of an instance of a, the blend holds that instance's colour at weight 0.4.
  const SampleInstance* tri = find_inst(a.instances, 101);
  const cv::Point c(tri->mask.roi.x + tri->mask.roi.width / 2, tri->mask.roi.y + tri->mask.roi.height / 3);
  REQUIRE(tri->mask.mask.at<uint8_t>(c - tri->mask.roi.tl()) == 1);
  for (int ch = 0; ch < 3; ++ch)
    CHECK(std::abs(m.image.at<cv::Vec3b>(c)[ch] - (0.4 * p1.colour[101][ch] + 0.6 * b.image.at<cv::Vec3b>(c)[ch])) <= 1);
  Sample s = finish(m, 3);
  check_sample_consistency(s, 3);

  // Through the pipeline (mixup only): each instance sits where its own validation sample has it.
  PaintedSet set(4, 96, 96);
  PipelineConfig cfg = no_aug_config(96);
  cfg.mixup = 1.0;
  Pipeline pipe(set.ds, cfg);
  for (size_t i = 0; i < 4; ++i) {
    Sample x = pipe.train_sample(3, 1, i);
    std::map<int64_t, Sample> refs;
    for (const auto& si : x.instances) {
      const size_t img = static_cast<size_t>(si.ann_id / 100 - 1);
      if (!refs.count(img)) refs[img] = pipe.val_sample(img);
      const SampleInstance* r = find_inst(refs[img].instances, si.ann_id);
      REQUIRE(r);
      CHECK(si.mask.roi == r->mask.roi);
      if (si.has_mask) CHECK(same(si.mask.mask, r->mask.mask));
    }
    CHECK(refs.size() >= 1);
    CHECK(refs.count(i) == 1);
    check_sample_consistency(x, 3);
  }
}

TEST_CASE("full training pipeline: every sample keeps boxes and masks on the painted pixels", "[data][pipeline]") {
  PaintedSet set(6, 150, 120);
  PipelineConfig cfg;  // defaults: mosaic 1.0, scale 0.5, translate 0.1, fliplr 0.5
  cfg.imgsz = 128;
  cfg.hsv_h = cfg.hsv_s = cfg.hsv_v = 0;  // keep the colours to compare with
  cfg.flipud = 0.5;
  cfg.degrees = 10;
  for (double mosaic : {1.0, 0.0}) {
    cfg.mosaic = mosaic;
    Pipeline pipe(set.ds, cfg);
    int boxes = 0;
    for (size_t i = 0; i < 6; ++i) {
      INFO("mosaic " << mosaic << " sample " << i);
      Sample s = pipe.train_sample(21, 0, i);
      REQUIRE(s.image.size() == cv::Size(128, 128));
      REQUIRE(s.image.type() == CV_8UC3);
      check_geometry(s.instances, s.image, set.colour, false);
      check_sample_consistency(s, 3);
      for (const auto& b : s.boxes) {
        CHECK(b.x1 >= 0);
        CHECK(b.y1 >= 0);
        CHECK(b.x2 <= 128);
        CHECK(b.y2 <= 128);
        CHECK(b.x2 > b.x1);
      }
      boxes += static_cast<int>(s.boxes.size());
    }
    CHECK(boxes > 6);
  }
  // With HSV on the colours change but the geometry is that of the HSV-free sample.
  cfg.mosaic = 1.0;
  Pipeline plain(set.ds, cfg);
  PipelineConfig with_hsv = cfg;
  with_hsv.hsv_h = 0.015, with_hsv.hsv_s = 0.7, with_hsv.hsv_v = 0.4;
  Pipeline hsv(set.ds, with_hsv);
  Sample a = plain.train_sample(4, 2, 1), b = hsv.train_sample(4, 2, 1);
  CHECK_FALSE(same(a.image, b.image));
  REQUIRE(a.instances.size() == b.instances.size());
  for (size_t k = 0; k < a.instances.size(); ++k) CHECK(same(full_mask(a.instances[k], a.image.size()), full_mask(b.instances[k], b.image.size())));
}

// Random convolution (issue 17): a k x k colour filter with the input's channel statistics, blended.
TEST_CASE("random convolution changes texture and colour - never geometry", "[data][pipeline]") {
  // R and G hold the same values in reverse order (same mean and deviation), B is flat.
  cv::Mat img(8, 8, CV_8UC3);
  for (int i = 0; i < 64; ++i) img.at<cv::Vec3b>(i / 8, i % 8) = {static_cast<uint8_t>(3 * i), static_cast<uint8_t>(3 * (63 - i)), 90};
  auto k1 = [](std::array<std::array<float, 3>, 3> m) {
    std::vector<float> k;
    for (auto& row : m) k.insert(k.end(), row.begin(), row.end());
    return k;
  };
  cv::Mat same_img = img.clone();
  randconv_apply(same_img, 1, k1({{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}}), 0.0);  // identity filter
  CHECK(same(same_img, img));
  cv::Mat swapped = img.clone();
  randconv_apply(swapped, 1, k1({{{0, 1, 0}, {1, 0, 0}, {0, 0, 1}}}), 0.0);  // R <- G, G <- R
  for (int i = 0; i < 64; ++i) {
    CHECK(swapped.at<cv::Vec3b>(i / 8, i % 8)[0] == img.at<cv::Vec3b>(i / 8, i % 8)[1]);
    CHECK(swapped.at<cv::Vec3b>(i / 8, i % 8)[1] == img.at<cv::Vec3b>(i / 8, i % 8)[0]);
  }
  cv::Mat scaled = img.clone();
  randconv_apply(scaled, 1, k1({{{-2, 0, 0}, {0, 0.5f, 0}, {0, 0, 1}}}), 0.0);  // R inverted: contrast and mean kept
  for (int i = 0; i < 64; ++i) CHECK(scaled.at<cv::Vec3b>(i / 8, i % 8)[0] == 189 - 3 * i);
  cv::Mat kept = img.clone();
  randconv_apply(kept, 3, std::vector<float>(81, 0.3f), 1.0);  // alpha 1: the input
  CHECK(same(kept, img));
  cv::Mat flat = img.clone();  // a constant channel stays constant (its deviation is 0)
  randconv_apply(flat, 3, std::vector<float>(81, 0.1f), 0.0);
  for (int i = 0; i < 64; ++i) CHECK(flat.at<cv::Vec3b>(i / 8, i % 8)[2] == 90);
  CHECK_THROWS_WITH(randconv_apply(flat, 2, std::vector<float>(36, 0.f), 0.0), Catch::Contains("randconv") && Catch::Contains("k = 2"));
  CHECK_THROWS_WITH(randconv_apply(flat, 3, std::vector<float>(9, 0.f), 0.0), Catch::Contains("9 weights"));

  // Through the pipeline: every sample's image changes, its instances do not (drawn last).
  PaintedSet set(3, 96, 80);
  PipelineConfig off = no_aug_config(96);
  off.fliplr = 0.5;
  PipelineConfig on = off;
  on.randconv = 1.0;
  Pipeline p_off(set.ds, off), p_on(set.ds, on);
  for (size_t i = 0; i < 3; ++i) {
    Sample a = p_on.train_sample(11, 0, i), ref = p_off.train_sample(11, 0, i);
    CHECK_FALSE(same(a.image, ref.image));
    cv::Scalar ma = cv::mean(a.image), mr = cv::mean(ref.image);
    for (int c = 0; c < 3; ++c) CHECK(std::abs(ma[c] - mr[c]) < 12);  // exposure kept (up to saturation)
    REQUIRE(a.instances.size() == ref.instances.size());
    for (size_t k = 0; k < a.instances.size(); ++k) {
      CHECK(a.instances[k].mask.roi == ref.instances[k].mask.roi);
      CHECK(same(a.instances[k].mask.mask, ref.instances[k].mask.mask));
      for (int j = 0; j < 4; ++j) CHECK(a.instances[k].box[j] == ref.instances[k].box[j]);
    }
    for (int c = 0; c < 3; ++c) CHECK(same(a.class_masks[c], ref.class_masks[c]));
  }
}

TEST_CASE("samples are a function of (seed - epoch - index)", "[data][pipeline][determinism]") {
  PaintedSet set(5, 120, 100);
  PipelineConfig cfg;
  cfg.imgsz = 96;
  cfg.mixup = 0.5;
  Pipeline pipe(set.ds, cfg);
  for (size_t i = 0; i < 5; ++i) {
    Sample a = pipe.train_sample(9, 3, i), b = pipe.train_sample(9, 3, i);
    CHECK(same(a.image, b.image));
    REQUIRE(a.boxes.size() == b.boxes.size());
    for (size_t k = 0; k < a.boxes.size(); ++k) CHECK(a.boxes[k].x1 == b.boxes[k].x1);
    for (int c = 0; c < 3; ++c) CHECK(same(a.class_masks[c], b.class_masks[c]));
  }
  int differ_epoch = 0, differ_seed = 0;
  for (size_t i = 0; i < 5; ++i) {
    differ_epoch += !same(pipe.train_sample(9, 3, i).image, pipe.train_sample(9, 4, i).image);
    differ_seed += !same(pipe.train_sample(9, 3, i).image, pipe.train_sample(10, 3, i).image);
  }
  CHECK(differ_epoch == 5);
  CHECK(differ_seed == 5);
  // The random stream itself is fixed (xoshiro256** seeded by splitmix64): same numbers everywhere.
  Rng r(Rng::mix(1, 2, 3));
  Rng r2(Rng::mix(1, 2, 3));
  for (int k = 0; k < 5; ++k) CHECK(r.next() == r2.next());
  CHECK(Rng::mix(1, 2, 3) != Rng::mix(1, 2, 4));
  CHECK(Rng::mix(1, 2, 3) != Rng::mix(1, 3, 3));
  Rng u(7);
  double sum = 0;
  for (int k = 0; k < 2000; ++k) {
    const double x = u.uniform();
    REQUIRE(x >= 0);
    REQUIRE(x < 1);
    sum += x;
  }
  CHECK(sum / 2000 == Approx(0.5).margin(0.03));
  double bsum = 0;
  for (int k = 0; k < 200; ++k) bsum += u.beta(32, 32);
  CHECK(bsum / 200 == Approx(0.5).margin(0.02));
}

// =================================================================================================
// Batch loader
// =================================================================================================

namespace {
std::vector<Batch> epoch_batches(BatchLoader& l) {
  std::vector<Batch> out;
  while (auto b = l.next()) out.push_back(std::move(*b));
  return out;
}
bool tensors_equal(const nn::Tensor& a, const nn::Tensor& b) {
  if (a.shape() != b.shape()) return false;
  return a.numel() == 0 || std::memcmp(a.data<float>(), b.data<float>(), sizeof(float) * a.numel()) == 0;
}
}  // namespace

TEST_CASE("batch loader: shapes - targets - masks and epochs", "[data][loader]") {
  PaintedSet set(10, 110, 90);
  PipelineConfig cfg;
  cfg.imgsz = 64;
  auto pipe = std::make_shared<Pipeline>(set.ds, cfg);
  LoaderConfig lc;
  lc.batch_size = 4;
  lc.workers = 2;
  lc.seed = 5;
  BatchLoader loader(pipe, lc);
  CHECK(loader.batches_per_epoch() == 3);
  CHECK(loader.epoch() == 0);
  auto e0 = epoch_batches(loader);
  REQUIRE(e0.size() == 3);
  CHECK(loader.epoch() == 1);
  CHECK(e0[0].images.shape() == nn::Shape{4, 3, 64, 64});
  CHECK(e0[0].masks.shape() == nn::Shape{4, 3, 64, 64});
  CHECK(e0[2].images.shape() == nn::Shape{2, 3, 64, 64});  // 10 = 4 + 4 + 2
  std::multiset<int64_t> seen;
  for (auto& b : e0) {
    CHECK(b.epoch == 0);
    for (auto id : b.image_ids) seen.insert(id);
    REQUIRE(b.targets.dim() == 2);
    CHECK(b.targets.size(1) == 6);
    auto iv = b.images.to_vector();
    CHECK(*std::min_element(iv.begin(), iv.end()) >= 0.0);
    CHECK(*std::max_element(iv.begin(), iv.end()) <= 1.0);
    auto mv = b.masks.to_vector();
    for (double v : mv) REQUIRE((v == 0.0 || v == 1.0));
  }
  CHECK(seen.size() == 10);
  CHECK(std::set<int64_t>(seen.begin(), seen.end()).size() == 10);  // each image once per epoch

  // Batch content equals the pipeline's samples, in YOLOv5 target format.
  const Batch& b0 = e0[0];
  const std::vector<size_t> order = epoch_order(10, 5, 0, true);
  for (int64_t j = 0; j < 4; ++j) {
    Sample s = pipe->train_sample(5, 0, order[j]);
    CHECK(b0.image_ids[j] == s.image_id);
    const cv::Vec3b px = s.image.at<cv::Vec3b>(10, 20);
    CHECK(b0.images.at({j, 0, 10, 20}) == Approx(px[0] / 255.0));
    CHECK(b0.images.at({j, 2, 10, 20}) == Approx(px[2] / 255.0));
    for (int c = 0; c < 3; ++c) {
      double sum = 0;
      for (int y = 0; y < 64; ++y)
        for (int x = 0; x < 64; ++x) sum += b0.masks.at({j, c, y, x});
      CHECK(sum == cv::countNonZero(s.class_masks[c]));
    }
    std::vector<std::array<double, 5>> rows;
    for (int64_t r = 0; r < b0.targets.size(0); ++r)
      if (b0.targets.at({r, 0}) == double(j))
        rows.push_back({b0.targets.at({r, 1}), b0.targets.at({r, 2}), b0.targets.at({r, 3}), b0.targets.at({r, 4}), b0.targets.at({r, 5})});
    REQUIRE(rows.size() == s.boxes.size());
    for (size_t k = 0; k < rows.size(); ++k) {
      const Box& bx = s.boxes[k];
      CHECK(rows[k][0] == bx.class_id);
      CHECK(rows[k][1] == Approx((bx.x1 + bx.x2) / 2 / 64));
      CHECK(rows[k][2] == Approx((bx.y1 + bx.y2) / 2 / 64));
      CHECK(rows[k][3] == Approx((bx.x2 - bx.x1) / 64));
      CHECK(rows[k][4] == Approx((bx.y2 - bx.y1) / 64));
    }
  }
  // The next epoch is reshuffled and re-augmented.
  auto e1 = epoch_batches(loader);
  REQUIRE(e1.size() == 3);
  CHECK(e1[0].epoch == 1);
  CHECK(epoch_order(10, 5, 0, true) != epoch_order(10, 5, 1, true));
  CHECK(epoch_order(10, 5, 0, false) == std::vector<size_t>{0, 1, 2, 3, 4, 5, 6, 7, 8, 9});
  CHECK_FALSE(tensors_equal(e0[0].images, e1[0].images));

  // Resuming inside an epoch and cutting an epoch short give exactly the batches of a full run.
  {
    LoaderConfig rc = lc;
    rc.start_epoch = 0;
    rc.start_batch = 2;
    BatchLoader resumed(pipe, rc);
    auto rest = epoch_batches(resumed);
    REQUIRE(rest.size() == 1);
    CHECK(rest[0].index == 2);
    CHECK(tensors_equal(rest[0].images, e0[2].images));
    CHECK(tensors_equal(rest[0].targets, e0[2].targets));
    CHECK(resumed.epoch() == 1);
    auto next_epoch = epoch_batches(resumed);
    REQUIRE(next_epoch.size() == 3);
    CHECK(tensors_equal(next_epoch[0].images, e1[0].images));

    BatchLoader cut(pipe, lc);
    REQUIRE(cut.next().has_value());
    cut.skip_rest_of_epoch();
    CHECK_FALSE(cut.next().has_value());
    auto b = cut.next();
    REQUIRE(b.has_value());
    CHECK(b->epoch == 1);
    CHECK(b->index == 0);
    CHECK(tensors_equal(b->images, e1[0].images));
    cut.skip_rest_of_epoch();
    cut.skip_rest_of_epoch();  // twice: still one end-of-epoch marker
    CHECK_FALSE(cut.next().has_value());
    auto c2 = cut.next();
    REQUIRE(c2.has_value());
    CHECK(c2->epoch == 2);
    rc.start_batch = 3;
    CHECK_THROWS_WITH(BatchLoader(pipe, rc), Contains("start_batch 3"));
  }

  // drop_last, collate.
  lc.drop_last = true;
  BatchLoader dl(pipe, lc);
  CHECK(dl.batches_per_epoch() == 2);
  CHECK(epoch_batches(dl).size() == 2);
  Batch c = collate({pipe->val_sample(0), pipe->val_sample(1)}, 3);
  CHECK(c.images.shape() == nn::Shape{2, 3, 64, 64});
  CHECK(c.targets.size(0) == int64_t(pipe->val_sample(0).boxes.size() + pipe->val_sample(1).boxes.size()));
  lc.drop_last = true;
  lc.batch_size = 11;
  CHECK_THROWS_WITH(BatchLoader(pipe, lc), Contains("fewer than one batch"));
}

TEST_CASE("batch loader: identical batches across runs and worker counts", "[data][loader][determinism]") {
  PaintedSet set(9, 100, 100);
  PipelineConfig cfg;
  cfg.imgsz = 64;
  cfg.mixup = 0.3;
  auto pipe = std::make_shared<Pipeline>(set.ds, cfg);
  auto run_loader = [&](int workers, int prefetch, uint64_t seed, bool recycle = false) {
    LoaderConfig lc;
    lc.batch_size = 3;
    lc.workers = workers;
    lc.prefetch = prefetch;
    lc.seed = seed;
    BatchLoader l(pipe, lc);
    std::vector<Batch> out;
    std::set<const void*> recycled;
    int reused = 0;
    for (int e = 0; e < 2; ++e)
      while (auto b = l.next()) {
        reused += static_cast<int>(recycled.count(b->images.raw_data()));
        if (!recycle) {
          out.push_back(std::move(*b));
          continue;
        }
        // Keep copies; the buffers go back to the loader and are overwritten by later batches.
        Batch keep = *b;
        keep.images = b->images.clone();
        keep.masks = b->masks.clone();
        recycled.insert(b->images.raw_data());
        l.recycle(std::move(*b));
        CHECK_FALSE(b->images.defined());
        out.push_back(std::move(keep));
      }
    if (recycle) CHECK(reused >= 3);  // later batches were built in handed-back buffers (6 batches, prefetch 2)
    return out;
  };
  auto ref = run_loader(1, 1, 77);
  REQUIRE(ref.size() == 6);
  for (auto [w, p] : std::vector<std::pair<int, int>>{{1, 1}, {3, 2}, {4, 5}}) {
    INFO("workers " << w << " prefetch " << p);
    auto got = run_loader(w, p, 77);
    REQUIRE(got.size() == ref.size());
    for (size_t k = 0; k < ref.size(); ++k) {
      CHECK(got[k].image_ids == ref[k].image_ids);
      CHECK(tensors_equal(got[k].images, ref[k].images));
      CHECK(tensors_equal(got[k].masks, ref[k].masks));
      CHECK(tensors_equal(got[k].targets, ref[k].targets));
    }
  }
  {
    INFO("recycled buffers");
    auto got = run_loader(2, 2, 77, /*recycle=*/true);
    REQUIRE(got.size() == ref.size());
    for (size_t k = 0; k < ref.size(); ++k) {
      CHECK(tensors_equal(got[k].images, ref[k].images));
      CHECK(tensors_equal(got[k].masks, ref[k].masks));
      CHECK(tensors_equal(got[k].targets, ref[k].targets));
    }
  }
  auto other = run_loader(2, 2, 78);
  CHECK_FALSE(tensors_equal(other[0].images, ref[0].images));
}

TEST_CASE("distributed sampler: the ranks' slices of each global batch are the one-process batch", "[data][loader][distributed]") {
  PaintedSet set(11, 100, 100);  // 11 = 4 + 4 + 3: a last global batch that 2 and 3 ranks split unevenly
  PipelineConfig cfg;
  cfg.imgsz = 64;
  LoaderConfig lc;
  lc.batch_size = 4, lc.seed = 3, lc.start_epoch = 1;
  auto pipe = std::make_shared<Pipeline>(set.ds, cfg);
  BatchLoader one(pipe, lc);
  const std::vector<Batch> whole = epoch_batches(one);
  REQUIRE(whole.size() == 3);
  for (int world : {2, 3, 4}) {
    CAPTURE(world);
    std::vector<std::vector<Batch>> ranks;
    for (int r = 0; r < world; ++r) {
      LoaderConfig rc = lc;
      rc.rank = r, rc.world = world;
      BatchLoader l(pipe, rc);
      ranks.push_back(epoch_batches(l));
    }
    // A last batch of 3 images cannot give each of 4 ranks one: it is dropped.
    const size_t nb = world == 4 ? 2 : 3;
    for (int r = 0; r < world; ++r) REQUIRE(ranks[static_cast<size_t>(r)].size() == nb);
    for (size_t k = 0; k < nb; ++k) {
      std::vector<int64_t> joined;
      std::vector<float> pixels;
      for (int r = 0; r < world; ++r) {
        const Batch& b = ranks[static_cast<size_t>(r)][k];
        CHECK(b.images.size(0) >= 1);
        joined.insert(joined.end(), b.image_ids.begin(), b.image_ids.end());
        const float* p = b.images.data<float>();
        pixels.insert(pixels.end(), p, p + b.images.numel());
      }
      CHECK(joined == whole[k].image_ids);  // the same images in the same order
      REQUIRE(static_cast<int64_t>(pixels.size()) == whole[k].images.numel());
      CHECK(std::memcmp(pixels.data(), whole[k].images.data<float>(), pixels.size() * sizeof(float)) == 0);
    }
  }
  LoaderConfig bad = lc;
  bad.world = 5;
  CHECK_THROWS_WITH(BatchLoader(pipe, bad), Contains("5 ranks"));
}

TEST_CASE("batch loader: worker errors name the image - and shutdown is clean", "[data][loader][errors]") {
  PaintedSet set(6, 80, 80);
  PipelineConfig cfg = no_aug_config(64);
  auto pipe = std::make_shared<Pipeline>(set.ds, cfg);
  {
    // Destroyed with work in flight: joins without hanging.
    LoaderConfig lc;
    lc.batch_size = 2;
    lc.prefetch = 3;
    BatchLoader l(pipe, lc);
    REQUIRE(l.next().has_value());
  }
  {
    LoaderConfig lc;
    BatchLoader never_used(pipe, lc);
  }
  // Corrupt one image after the dataset was read.
  const std::string bad = set.ds->images[3].path;
  write_text(bad, "not a png any more");
  LoaderConfig lc;
  lc.batch_size = 2;
  lc.shuffle = false;
  BatchLoader l(pipe, lc);
  REQUIRE(l.next().has_value());  // images 0, 1
  CHECK_THROWS_WITH(l.next(), Contains(bad) && Contains("image id 4") && Contains("cannot decode"));
  REQUIRE(l.next().has_value());  // the loader goes on with images 4, 5
  CHECK_FALSE(l.next().has_value());
  // A removed image gives the same kind of message.
  fs::remove(bad);
  CHECK_THROWS_WITH(pipe->val_sample(3), Contains(bad));
  CHECK_THROWS_WITH(pipe->val_sample(99), Contains("out of range"));
}

// =================================================================================================
// Tool
// =================================================================================================

#ifdef AEROLITE_DATA_TOOL
TEST_CASE("aerolite-data stats and show", "[data][tool]") {
  TempDir d;
  blank_png(d / "images/img1.png", 40, 30);
  blank_png(d / "images/img2.png", 40, 30);
  const std::string text = R"({
    "images": [{"id": 1, "file_name": "img1.png", "width": 40, "height": 30},
               {"id": 2, "file_name": "img2.png", "width": 40, "height": 30},
               {"id": 3, "file_name": "gone.png", "width": 40, "height": 30}],
    "categories": [{"id": 1, "name": "Nest"}, {"id": 2, "name": "QRcode"}, {"id": 5, "name": "House"}],
    "annotations": [
      {"id": 1, "image_id": 1, "category_id": 1, "segmentation": [[2,3, 12,3, 12,10, 2,10]], "bbox": [2,3,10,7], "area": 70, "iscrowd": 0},
      {"id": 2, "image_id": 1, "category_id": 2, "segmentation": [[20,2, 24,2, 24,6, 20,6]], "bbox": [20,2,4,4], "area": 16, "iscrowd": 0},
      {"id": 3, "image_id": 2, "category_id": 1, "segmentation": {"counts": "T35d00jP1", "size": [30, 40]}, "iscrowd": 1},
      {"id": 4, "image_id": 2, "category_id": 5, "segmentation": {"counts": [160,5,25,5,25,5,975], "size": [30, 40]}, "iscrowd": 0}
    ]})";
  write_text(d / "annotations/instances_train.json", text);
  const std::string tool = AEROLITE_DATA_TOOL;
  Run r = run(tool + " stats --coco " + (d / "annotations/instances_train.json") + " --images " + (d / "images"));
  INFO(r.out);
  CHECK(r.status == 0);
  CHECK_THAT(r.out, Contains("images 2\n"));
  CHECK_THAT(r.out, Contains("\nnest 2 80\n"));  // 70 + crowd 10
  CHECK_THAT(r.out, Contains("\nqrcode 1 16\n"));
  CHECK_THAT(r.out, Contains("\nhouse 1 15\n"));
  CHECK_THAT(r.out, Contains("warning: ") && Contains("gone.png"));

  // No image of the annotation file where --images points: an error naming both, not "images 0" and success.
  fs::create_directories(d / "elsewhere");
  Run none = run(tool + " stats --coco " + (d / "annotations/instances_train.json") + " --images " + (d / "elsewhere"));
  INFO(none.out);
  CHECK(none.status == 1);
  CHECK_THAT(none.out, Contains("images 0\n") && Contains("none of its images is in") && Contains("elsewhere"));

  write_text(d / "broken.json", "{\"images\": [");
  Run bad = run(tool + " stats --coco " + (d / "broken.json") + " --images " + (d / "images"));
  CHECK(bad.status == 1);
  CHECK_THAT(bad.out, Contains("broken.json") && Contains("malformed JSON"));
  Run usage = run(tool + " stats --coco x.json");
  CHECK(usage.status == 2);
  CHECK_THAT(usage.out, Contains("--images is required") && Contains("aerolite-data stats --help"));
  CHECK(run(tool + " frobnicate").status == 2);
  CHECK(run(tool + " show --coco a --images b --out c --n zero").status == 2);

  Run show = run(tool + " show --coco " + (d / "annotations/instances_train.json") + " --images " + (d / "images") + " --out " +
                 (d / "out") + " --n 3 --imgsz 64 --seed 4");
  INFO(show.out);
  CHECK(show.status == 0);
  for (int i = 0; i < 3; ++i) {
    cv::Mat png = cv::imread(d / ("out/sample_00" + std::to_string(i) + ".png"));
    CHECK(png.size() == cv::Size(64, 64));
  }
  Run val = run(tool + " show --coco " + (d / "annotations/instances_train.json") + " --images " + (d / "images") + " --out " +
                (d / "val") + " --n 1 --imgsz 64 --no-augment");
  CHECK(val.status == 0);
  cv::Mat v = cv::imread(d / "val/sample_000.png");
  REQUIRE(v.size() == cv::Size(64, 64));
  // The nest in image 1 (2..12 x 3..10, letterboxed by 12 and 17) is drawn over: not the plain background.
  const cv::Vec3b plain_bgr(30, 20, 10);
  CHECK(v.at<cv::Vec3b>(17 + 12, 12 + 30) == plain_bgr);  // background of image 1, nothing drawn
  CHECK(v.at<cv::Vec3b>(17 + 6, 12 + 7) != plain_bgr);     // inside the nest: mask overlay
  // --plain: the sample's pixels only, nothing drawn over the nest
  Run plain = run(tool + " show --coco " + (d / "annotations/instances_train.json") + " --images " + (d / "images") + " --out " +
                  (d / "plain") + " --n 1 --imgsz 64 --no-augment --plain");
  CHECK(plain.status == 0);
  cv::Mat pv = cv::imread(d / "plain/sample_000.png");
  REQUIRE(pv.size() == cv::Size(64, 64));
  CHECK(pv.at<cv::Vec3b>(17 + 6, 12 + 7) == plain_bgr);
  CHECK(pv.at<cv::Vec3b>(17 + 12, 12 + 30) == plain_bgr);
}
#endif
