// Tests of the landing simulator: geometry, determinism, COCO output, landing ground truth.
// The landing checks recompute everything from the JSON with their own arithmetic (not the
// library's projection code).
#include <catch2/catch.hpp>

#include "aerolite/synth/cli.h"
#include "aerolite/synth/landing.h"
#include "aerolite/synth/look.h"
#include "aerolite/synth/qr.h"
#include "aerolite/synth/still.h"
#include "aerolite/synth/textures.h"
#include "aerolite/synth/util.h"

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <map>
#include <set>
#include <sstream>

#include <unistd.h>

#if AEROLITE_SYNTH_HAVE_COCO
#include "aerolite/data/coco.h"
#endif

using namespace aerolite::synth;
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

fs::path temp_root() { return fs::temp_directory_path() / ("aerolite_test_synth_" + std::to_string(::getpid())); }

// Removes this run's temporary files when the test program exits.
struct TempCleanup {
  ~TempCleanup() {
    std::error_code ec;
    fs::remove_all(temp_root(), ec);
  }
} temp_cleanup;

fs::path temp_dir(const std::string& name) {
  const fs::path p = temp_root() / name;
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

std::string read_text(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

json read_json(const fs::path& p) { return json::parse(read_text(p)); }

// --- independent small geometry for the checks -------------------------------------------------
struct V3 {
  double x, y, z;
};
V3 sub(V3 a, V3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
V3 v3(const json& j) { return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()}; }

struct Cam {
  double fx, fy, cx, cy, W, H;
  double R[9];  // camera -> world, row-major
  V3 C;
  V3 to_cam(V3 p) const {  // R^T (p - C)
    const V3 d = sub(p, C);
    return {R[0] * d.x + R[3] * d.y + R[6] * d.z, R[1] * d.x + R[4] * d.y + R[7] * d.z, R[2] * d.x + R[5] * d.y + R[8] * d.z};
  }
  bool project(V3 p, double& u, double& v) const {
    const V3 c = to_cam(p);
    if (c.z <= 1e-9) return false;
    u = fx * c.x / c.z + cx;
    v = fy * c.y / c.z + cy;
    return true;
  }
  V3 ray(double u, double v) const {  // R * K^-1 [u v 1]
    const double a = (u - cx) / fx, b = (v - cy) / fy;
    return {R[0] * a + R[1] * b + R[2], R[3] * a + R[4] * b + R[5], R[6] * a + R[7] * b + R[8]};
  }
  V3 hit_z(double u, double v, double z) const {
    const V3 d = ray(u, v);
    const double t = (z - C.z) / d.z;
    return {C.x + t * d.x, C.y + t * d.y, z};
  }
};

Cam cam_from(const json& video, const json& frame) {
  Cam c;
  const json& k = video["camera"];
  c.fx = k["fx"];
  c.fy = k["fy"];
  c.cx = k["cx"];
  c.cy = k["cy"];
  c.W = video["width"];
  c.H = video["height"];
  for (int i = 0; i < 9; ++i) c.R[i] = frame["camera"]["rotation"][i];
  c.C = v3(frame["camera"]["position"]);
  return c;
}

using P2 = std::pair<double, double>;

std::vector<P2> hull(std::vector<P2> p) {
  std::sort(p.begin(), p.end());
  p.erase(std::unique(p.begin(), p.end()), p.end());
  if (p.size() < 3) return p;
  auto cr = [](P2 o, P2 a, P2 b) { return (a.first - o.first) * (b.second - o.second) - (a.second - o.second) * (b.first - o.first); };
  std::vector<P2> h(2 * p.size());
  size_t k = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    while (k >= 2 && cr(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  for (size_t i = p.size() - 1, t = k + 1; i > 0; --i) {
    while (k >= t && cr(h[k - 2], h[k - 1], p[i - 1]) <= 0) --k;
    h[k++] = p[i - 1];
  }
  h.resize(k - 1);
  return h;
}

std::vector<P2> clip_to(const std::vector<P2>& poly, double W, double H) {
  std::vector<P2> r = poly;
  for (int e = 0; e < 4; ++e) {
    std::vector<P2> out;
    auto val = [&](P2 q) { return e == 0 ? q.first : e == 1 ? W - q.first : e == 2 ? q.second : H - q.second; };
    for (size_t i = 0; i < r.size(); ++i) {
      const P2 a = r[(i + r.size() - 1) % r.size()], b = r[i];
      const double va = val(a), vb = val(b);
      if (vb >= 0) {
        if (va < 0) out.push_back({a.first + (b.first - a.first) * va / (va - vb), a.second + (b.second - a.second) * va / (va - vb)});
        out.push_back(b);
      } else if (va >= 0) {
        out.push_back({a.first + (b.first - a.first) * va / (va - vb), a.second + (b.second - a.second) * va / (va - vb)});
      }
    }
    r = out;
  }
  return r;
}

double area_of(const std::vector<P2>& p) {
  double a = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    const P2 u = p[i], v = p[(i + 1) % p.size()];
    a += u.first * v.second - v.first * u.second;
  }
  return std::abs(a) / 2;
}

std::vector<P2> pairs(const json& flat) {
  std::vector<P2> p;
  for (size_t i = 0; i + 1 < flat.size(); i += 2) p.push_back({flat[i].get<double>(), flat[i + 1].get<double>()});
  return p;
}

// Projected outline of 3D points (all in front), clipped to the image; empty if some point is behind.
std::vector<P2> expected_outline(const Cam& c, const std::vector<V3>& pts, double* scale = nullptr) {
  std::vector<P2> q;
  double s = 0;
  for (const V3& p : pts) {
    double u, v;
    if (!c.project(p, u, v)) return {};
    q.push_back({u, v});
    s = std::max(s, std::max(std::abs(u), std::abs(v)));
  }
  if (scale) *scale = s;
  return clip_to(hull(q), c.W, c.H);
}

// `scale`: largest |coordinate| of the unclipped outline; intersections of very long edges with the
// image border are ill-conditioned, so the vertex tolerance grows with it.
void check_polygon_matches(const json& inst, const std::vector<P2>& expected, double scale) {
  const auto got = pairs(inst["polygon"]);
  const double tol = 0.05 + 2e-5 * scale;
  REQUIRE(expected.size() >= 3);
  double x0 = 1e9, y0 = 1e9, x1 = -1e9, y1 = -1e9;
  for (const P2& q : expected) {
    x0 = std::min(x0, q.first); x1 = std::max(x1, q.first);
    y0 = std::min(y0, q.second); y1 = std::max(y1, q.second);
  }
  const json& b = inst["bbox"];
  CHECK(b[0].get<double>() == Approx(x0).margin(0.02 + tol));
  CHECK(b[1].get<double>() == Approx(y0).margin(0.02 + tol));
  CHECK(b[2].get<double>() == Approx(x1 - x0).margin(0.03 + 2 * tol));
  CHECK(b[3].get<double>() == Approx(y1 - y0).margin(0.03 + 2 * tol));
  const double ea = area_of(expected);
  CHECK(area_of(got) == Approx(ea).epsilon(2e-3).margin(0.5 + 700 * tol));
  // every stored vertex lies on the expected outline (within rounding; distance to its boundary,
  // since where an edge nearly parallel to the image border crosses it is ill-conditioned)
  for (const P2& g : got) {
    double best = 1e9;
    for (size_t k = 0; k < expected.size(); ++k) {
      const P2 a = expected[k], b = expected[(k + 1) % expected.size()];
      const double dx = b.first - a.first, dy = b.second - a.second, L2 = dx * dx + dy * dy;
      double t = L2 > 0 ? ((g.first - a.first) * dx + (g.second - a.second) * dy) / L2 : 0;
      t = std::max(0.0, std::min(1.0, t));
      best = std::min(best, std::hypot(g.first - a.first - t * dx, g.second - a.second - t * dy));
    }
    CHECK(best < tol);
    if (best >= tol) {
      std::string m = "got:";
      for (const P2& q : got) m += " (" + std::to_string(q.first) + "," + std::to_string(q.second) + ")";
      m += " expected:";
      for (const P2& q : expected) m += " (" + std::to_string(q.first) + "," + std::to_string(q.second) + ")";
      WARN(m << " class " << inst["class"] << " scale " << scale);
    }
  }
}

// A small quiet still dataset of 320x240 frames.
StillOptions small_still(const fs::path& out, int train, int val, uint64_t seed) {
  StillOptions o;
  o.out = out.string();
  o.train = train;
  o.val = val;
  o.cfg.width = 320;
  o.cfg.height = 240;
  o.quiet = true;
  o.seed = seed;
  return o;
}

// Runs the CLI with stdout / stderr captured; returns the exit code, stderr in `err`.
int run_cli(std::vector<std::string> args, std::string& err) {
  std::stringstream es, os;
  auto* eold = std::cerr.rdbuf(es.rdbuf());
  auto* oold = std::cout.rdbuf(os.rdbuf());
  args.insert(args.begin(), "aerolite-synth");
  const int rc = cli_main(args);
  std::cerr.rdbuf(eold);
  std::cout.rdbuf(oold);
  err = es.str();
  return rc;
}

}  // namespace

// ------------------------------------------------------------------------------------------------

TEST_CASE("camera: projection rays and plane intersections agree", "[synth][camera]") {
  Camera cam;
  cam.K = Intrinsics::from_hfov(1280, 720, 75);
  CHECK(cam.K.cx == 640);
  CHECK(cam.K.cy == 360);
  CHECK(cam.K.hfov_deg() == Approx(75));
  cam.pose = Pose::from_ypr(Vec3(3, -2, 25), 0.7, deg2rad(4), deg2rad(-3));
  // R is a rotation
  const cv::Matx33d I = cam.pose.R.t() * cam.pose.R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) CHECK(I(i, j) == Approx(i == j ? 1.0 : 0.0).margin(1e-12));
  CHECK(cv::determinant(cam.pose.R) == Approx(1.0));
  for (double u : {0.0, 100.5, 640.0, 1279.0})
    for (double v : {0.0, 360.0, 719.0}) {
      Vec3 P;
      REQUIRE(cam.hit_plane_z(u, v, 1.5, P));
      CHECK(P[2] == Approx(1.5));
      Pt uv;
      REQUIRE(cam.project(P, uv));
      CHECK(uv.x == Approx(u).margin(1e-6));
      CHECK(uv.y == Approx(v).margin(1e-6));
    }
  // The homography of a plane maps plane coordinates like the projection does.
  const Vec3 O(1, 2, 0.5), du(0.01, 0.002, 0), dv(-0.002, 0.01, 0);
  const cv::Matx33d Hm = cam.plane_homography(O, du, dv);
  for (double s : {0.0, 35.0, 400.0})
    for (double t : {0.0, 120.0}) {
      const cv::Vec3d h = Hm * cv::Vec3d(s, t, 1);
      Pt uv;
      REQUIRE(cam.project(O + s * du + t * dv, uv));
      CHECK(h[0] / h[2] == Approx(uv.x).margin(1e-6));
      CHECK(h[1] / h[2] == Approx(uv.y).margin(1e-6));
    }
}

TEST_CASE("camera: attitude conventions", "[synth][camera]") {
  Camera cam;
  cam.K = Intrinsics::from_hfov(640, 640, 90);
  cam.pose = Pose::from_ypr(Vec3(0, 0, 10), 0, 0, 0);
  Pt n, e;
  REQUIRE(cam.project(Vec3(0, 5, 0), n));  // north
  REQUIRE(cam.project(Vec3(5, 0, 0), e));  // east
  CHECK(n.y < 320);                        // north is up
  CHECK(n.x == Approx(320));
  CHECK(e.x > 320);                        // east is right
  CHECK(cam.axis()[2] == Approx(-1));
  // positive pitch tilts the axis towards the image top (north at yaw 0)
  cam.pose = Pose::from_ypr(Vec3(0, 0, 10), 0, deg2rad(10), 0);
  CHECK(cam.axis()[1] > 0);
  // positive roll tilts it towards the image right (east at yaw 0)
  cam.pose = Pose::from_ypr(Vec3(0, 0, 10), 0, 0, deg2rad(10));
  CHECK(cam.axis()[0] > 0);
  // positive yaw turns the camera counter-clockwise: north moves to the image left
  cam.pose = Pose::from_ypr(Vec3(0, 0, 10), deg2rad(90), 0, 0);
  REQUIRE(cam.project(Vec3(0, 5, 0), n));
  CHECK(n.x > 320);
  CHECK(n.y == Approx(320).margin(1e-9));
}

TEST_CASE("geometry: clipping hull and areas", "[synth][geometry]") {
  const Poly sq = {{-5, -5}, {15, -5}, {15, 15}, {-5, 15}};
  const Poly c = clip_rect(sq, 0, 0, 10, 10);
  CHECK(polygon_area(c) == Approx(100));
  const Poly h = convex_hull({{0, 0}, {2, 0}, {1, 1}, {2, 2}, {0, 2}, {1, 0}});
  CHECK(h.size() == 4);
  CHECK(polygon_area(h) == Approx(4));
  CHECK(convex_overlap_area(rect_corners({0, 0}, 2, 2, 0), rect_corners({1, 1}, 2, 2, 0)) == Approx(1));
  CHECK(convex_overlap_area(rect_corners({0, 0}, 2, 2, 0), rect_corners({5, 5}, 2, 2, 0)) == 0);
  const auto near = clip_near({Vec3(0, 0, -1), Vec3(1, 0, 1), Vec3(0, 1, 1)}, 0.5);
  for (const Vec3& p : near) CHECK(p[2] >= 0.5 - 1e-12);
  CHECK(near.size() == 4);
  Instance in;
  REQUIRE(finalize_polygon({{-3, 1.234567}, {20, 1.234567}, {20, 9}}, 10, 10, in));
  CHECK(in.bbox.x == 0);
  CHECK(in.bbox.width == 10);
  CHECK(in.polygon[0].y == Approx(1.23));
}

TEST_CASE("qr: module grid has the QR function patterns", "[synth][qr]") {
  for (int version = 1; version <= 4; ++version) {
    Rng r(version);
    const QrGrid g = make_qr(version, r);
    REQUIRE(g.n == 17 + 4 * version);
    auto finder_ok = [&](int r0, int c0) {
      for (int y = 0; y < 7; ++y)
        for (int x = 0; x < 7; ++x) {
          const bool ring = y == 0 || y == 6 || x == 0 || x == 6, core = y >= 2 && y <= 4 && x >= 2 && x <= 4;
          if (g.at(r0 + y, c0 + x) != (ring || core)) return false;
        }
      return true;
    };
    CHECK(finder_ok(0, 0));
    CHECK(finder_ok(0, g.n - 7));
    CHECK(finder_ok(g.n - 7, 0));
    CHECK_FALSE(g.at(7, 7));  // separator
    for (int i = 8; i < g.n - 8; ++i) {
      CHECK(g.at(6, i) == (i % 2 == 0));  // timing patterns
      CHECK(g.at(i, 6) == (i % 2 == 0));
    }
    int dark = 0;
    for (auto d : g.dark) dark += d;
    CHECK(dark > g.n * g.n / 4);
    CHECK(dark < g.n * g.n * 3 / 4);
    // runs cover exactly the dark modules
    int run_modules = 0;
    for (const auto& run : g.runs()) run_modules += run.c1 - run.c0;
    CHECK(run_modules == dark);
  }
  Rng a(7), b(7);
  CHECK(make_qr(2, a).dark == make_qr(2, b).dark);
}

TEST_CASE("plan: class totals follow SPEC section 5", "[synth][plan]") {
  const ClassTargets t = spec_targets("train", 7506);
  CHECK(t.nest == 4872);
  CHECK(t.qr == 2143);
  CHECK(t.house == 4943);
  const ClassTargets v = spec_targets("val", 1636);
  CHECK(v.nest == 1087);
  CHECK(v.qr == 435);
  CHECK(v.house == 1132);
  for (auto [n, tt] : {std::pair<int, ClassTargets>{7506, t}, {1636, v}, {40, spec_targets("train", 40)}}) {
    const auto plan = make_plan(n, tt, 99);
    REQUIRE(static_cast<int>(plan.size()) == n);
    int nest = 0, qr = 0, house = 0, without_nest = 0;
    for (const auto& p : plan) {
      nest += p.nests;
      qr += (p.nests > 0 && p.qr[0]) + (p.nests > 1 && p.qr[1]);
      house += p.houses;
      without_nest += p.nests == 0;
      if (p.on_roof) CHECK(p.houses >= 1);
      CHECK(p.nests <= 2);
    }
    CHECK(nest == tt.nest);
    CHECK(qr == tt.qr);
    CHECK(house == tt.house);
    CHECK(without_nest > 0);
  }
  CHECK(make_plan(500, spec_targets("train", 500), 3).size() == 500);
}

TEST_CASE("still: COCO output is valid and matches the plan", "[synth][still]") {
  const fs::path out = temp_dir("still");
  StillOptions o;
  o.out = out.string();
  o.train = 16;
  o.val = 6;
  o.cfg.width = 480;
  o.cfg.height = 360;
  o.workers = 2;
  o.quiet = true;
  o.seed = 5;
  const auto summary = run_still(o);
  for (const std::string split : {"train", "val"}) {
    const json j = read_json(out / "annotations" / ("instances_" + split + ".json"));
    REQUIRE(j["categories"] == json::parse(R"([{"id":1,"name":"Nest"},{"id":2,"name":"QRcode"},{"id":3,"name":"House"}])"));
    const int n = split == "train" ? o.train : o.val;
    REQUIRE(j["images"].size() == static_cast<size_t>(n));
    std::map<int64_t, json> images;
    for (const json& im : j["images"]) {
      REQUIRE(images.count(im["id"]) == 0);
      images[im["id"]] = im;
      CHECK(im["width"] == 480);
      CHECK(im["height"] == 360);
      const fs::path file = out / "images" / split / im["file_name"].get<std::string>();
      REQUIRE(fs::exists(file));
      const cv::Mat img = cv::imread(file.string());
      REQUIRE(img.cols == 480);
      REQUIRE(img.rows == 360);
    }
    std::set<int64_t> ann_ids;
    int counts[3] = {0, 0, 0};
    for (const json& a : j["annotations"]) {
      REQUIRE(ann_ids.insert(a["id"].get<int64_t>()).second);
      REQUIRE(images.count(a["image_id"]) == 1);
      const int cat = a["category_id"];
      REQUIRE(cat >= 1);
      REQUIRE(cat <= 3);
      ++counts[cat - 1];
      CHECK(a["iscrowd"] == 0);
      REQUIRE(a["segmentation"].size() == 1);
      const auto poly = pairs(a["segmentation"][0]);
      REQUIRE(poly.size() >= 3);
      double x0 = 1e9, y0 = 1e9, x1 = -1e9, y1 = -1e9;
      for (const P2& q : poly) {
        CHECK(q.first >= 0);
        CHECK(q.first <= 480);
        CHECK(q.second >= 0);
        CHECK(q.second <= 360);
        x0 = std::min(x0, q.first); x1 = std::max(x1, q.first);
        y0 = std::min(y0, q.second); y1 = std::max(y1, q.second);
      }
      const json& b = a["bbox"];
      CHECK(b[0].get<double>() == Approx(x0).margin(1e-9));
      CHECK(b[1].get<double>() == Approx(y0).margin(1e-9));
      CHECK(b[2].get<double>() == Approx(x1 - x0).margin(0.011));
      CHECK(b[3].get<double>() == Approx(y1 - y0).margin(0.011));
      CHECK(a["area"].get<double>() > 0);
      CHECK(a["area"].get<double>() == Approx(area_of(poly)).margin(0.011));
      CHECK(a["area"].get<double>() <= b[2].get<double>() * b[3].get<double>() + 0.02);
    }
    const json& s = summary[split];
    const ClassTargets t = spec_targets(split, n);
    if (s["images_not_matching_plan"] == 0) {
      CHECK(counts[0] == t.nest);
      CHECK(counts[1] == t.qr);
      CHECK(counts[2] == t.house);
    } else {
      CHECK(std::abs(counts[0] - t.nest) <= 2);
      CHECK(std::abs(counts[1] - t.qr) <= 2);
      CHECK(std::abs(counts[2] - t.house) <= 3);
    }
    CHECK(s["instances"]["Nest"] == counts[0]);
  }
}

TEST_CASE("still: same seed gives identical files for any number of workers", "[synth][still][determinism]") {
  auto gen = [](const std::string& name, int workers) {
    const fs::path out = temp_dir(name);
    StillOptions o = small_still(out, 5, 2, 77);
    o.workers = workers;
    run_still(o);
    return out;
  };
  const fs::path a = gen("det_a", 1), b = gen("det_b", 2);
  for (const std::string split : {"train", "val"}) {
    const std::string ja = read_text(a / "annotations" / ("instances_" + split + ".json"));
    CHECK(ja == read_text(b / "annotations" / ("instances_" + split + ".json")));
    for (const auto& e : fs::directory_iterator(a / "images" / split))
      CHECK(read_text(e.path()) == read_text(b / "images" / split / e.path().filename()));
  }
}

TEST_CASE("landing: ground truth agrees with the geometry", "[synth][landing]") {
  LandingOptions o;
  o.width = 640;
  o.height = 480;
  o.fps = 15;
  o.seed = 21;
  o.delta = 0.5;
  int checked_dev = 0, checked_normal = 0;
  for (int index = 0; index < 6; ++index) {
    o.deviate_share = index % 2 ? 1.0 : 0.0;
    const LandingSim sim = simulate_landing(o, index, false);
    const json v = json::parse(landing_json(sim, o, "x.mp4").dump());  // through text, as a user reads it
    const double L = v["nest"]["length"], top = v["nest"]["top_z"], delta = v["delta"];
    const V3 T = v3(v["target"]);
    const V3 qc = v3(v["nest"]["qr"]["center"]);
    CHECK(T.x == qc.x);  // the target is the QR centre (the QR code is on the nest by construction)
    std::vector<V3> nest_corners, qr_corners;
    for (const json& c : v["nest"]["corners"]) nest_corners.push_back(v3(c));
    for (const json& c : v["nest"]["qr"]["corners"]) qr_corners.push_back(v3(c));
    const double fps = v["fps"];
    const double duration = v["duration"];
    CHECK(duration >= 20);
    CHECK(duration <= 60);
    const json& frames = v["frames"];
    REQUIRE(frames.size() == v["num_frames"].get<size_t>());
    int last_stage = 0;
    bool seen[5] = {false, false, false, false, false};
    int deviating_frames = 0;
    for (size_t i = 0; i < frames.size(); ++i) {
      const json& f = frames[i];
      CHECK(f["t"].get<double>() == Approx(i / fps).margin(1e-6));
      const int stage = f["stage"].get<std::string>()[1] - '1';
      CHECK(stage >= last_stage);
      last_stage = stage;
      seen[stage] = true;
      const Cam c = cam_from(v, f);
      CHECK(c.C.z - top == Approx(f["altitude"].get<double>()).margin(1e-5));
      // offset from the camera pose and the nest pose
      const V3 A = c.hit_z(c.cx, c.cy, top);
      CHECK(A.x == Approx(f["axis_hit"][0].get<double>()).margin(1e-4));
      CHECK(A.y == Approx(f["axis_hit"][1].get<double>()).margin(1e-4));
      const double off = std::hypot(A.x - T.x, A.y - T.y);
      CHECK(off == Approx(f["offset_m"].get<double>()).margin(1e-4));
      CHECK(off / L == Approx(f["offset_nest_lengths"].get<double>()).margin(1e-4));
      if (std::abs(off / L - delta) > 1e-3) CHECK(f["deviating"].get<bool>() == (off / L > delta));
      deviating_frames += f["deviating"].get<bool>();
      // offset from the projected target pixel and the intrinsics
      double u, w;
      REQUIRE(c.project(T, u, w));
      REQUIRE(!f["target_px"].is_null());
      CHECK(u == Approx(f["target_px"][0].get<double>()).margin(2e-3));
      CHECK(w == Approx(f["target_px"][1].get<double>()).margin(2e-3));
      const V3 Tb = c.hit_z(u, w, top);  // back-projection of the target pixel lands on the target
      CHECK(Tb.x == Approx(T.x).margin(1e-6));
      CHECK(Tb.y == Approx(T.y).margin(1e-6));
      const double depth = c.to_cam(T).z;  // small-angle: metres per pixel at the target depth
      const double d_px = std::hypot(u - c.cx, w - c.cy);
      CHECK(d_px * depth / c.fx == Approx(off).epsilon(0.06).margin(0.01));
      // instance polygons where the projection of the 3D corners says
      int nests = 0, qrs = 0;
      for (const json& in : f["instances"]) {
        const std::string cls = in["class"];
        if (cls == "nest") {
          ++nests;
          double sc = 0;
          const auto e = expected_outline(c, nest_corners, &sc);
          if (!e.empty()) check_polygon_matches(in, e, sc);
        } else if (cls == "qrcode") {
          ++qrs;
          double sc = 0;
          const auto e = expected_outline(c, qr_corners, &sc);
          if (!e.empty()) check_polygon_matches(in, e, sc);
        } else {
          REQUIRE(cls == "house");
          std::vector<V3> pts;
          for (const json& face : v["houses"][in["ref"].get<int>()]["roof_faces"])
            for (const json& p : face) pts.push_back(v3(p));
          double sc = 0;
          const auto e = expected_outline(c, pts, &sc);
          if (!e.empty()) check_polygon_matches(in, e, sc);
        }
      }
      // the nest is labelled iff enough of it is in view (area >= 16 px^2, box sides >= 2 px)
      const auto en = expected_outline(c, nest_corners);
      if (!en.empty()) {
        double x0 = 1e9, y0 = 1e9, x1 = -1e9, y1 = -1e9;
        for (const P2& q : en) {
          x0 = std::min(x0, q.first); x1 = std::max(x1, q.first);
          y0 = std::min(y0, q.second); y1 = std::max(y1, q.second);
        }
        const double a = en.size() >= 3 ? area_of(en) : 0, side = std::min(x1 - x0, y1 - y0);
        if (a > 16.5 && side > 2.05) CHECK(nests == 1);
        if (a < 15.5 || side < 1.95) CHECK(nests == 0);
      }
      // the QR code is labelled iff resolvable (>= 8 px side) and at least half of it is in view
      std::vector<P2> q;
      bool front = true;
      for (const V3& p : qr_corners) {
        double a = 0, b = 0;
        front = front && c.project(p, a, b);
        q.push_back({a, b});
      }
      if (front) {
        double side = 1e9;
        for (int k = 0; k < 4; ++k)
          side = std::min(side, std::hypot(q[k].first - q[(k + 1) % 4].first, q[k].second - q[(k + 1) % 4].second));
        const double vis = area_of(clip_to(q, c.W, c.H)) / area_of(q);
        if (std::abs(side - 8) > 0.05 && std::abs(vis - 0.5) > 0.01) CHECK(qrs == ((side >= 8 && vis >= 0.5) ? 1 : 0));
      }
    }
    for (bool s : seen) CHECK(s);
    CHECK(frames.back()["altitude"].get<double>() < 0.35);
    if (v["deviating"].get<bool>()) {
      ++checked_dev;
      REQUIRE(!v["onset_time"].is_null());
      REQUIRE(!v["deviation_time"].is_null());
      const double onset = v["onset_time"], first = v["deviation_time"];
      CHECK(first >= onset - 1e-9);
      CHECK(first - onset < 4.0);
      CHECK(v["cause"].get<std::string>().size() > 0);
      for (const json& f : frames)
        if (f["t"].get<double>() < onset - 1e-9) CHECK_FALSE(f["deviating"].get<bool>());
      CHECK(frames[v["deviation_frame"].get<size_t>()]["deviating"].get<bool>());
      CHECK(deviating_frames > 0);
    } else {
      ++checked_normal;
      CHECK(v["onset_time"].is_null());
      CHECK(v["cause"].is_null());
      CHECK(deviating_frames == 0);
    }
  }
  CHECK(checked_dev == 3);
  CHECK(checked_normal == 3);
}

TEST_CASE("landing: videos frames and index files are deterministic across workers", "[synth][landing][files]") {
  auto gen = [](const std::string& name, int workers) {
    const fs::path out = temp_dir(name);
    LandingOptions o;
    o.out = out.string();
    o.videos = 2;
    o.width = 320;
    o.height = 240;
    o.max_frames = 12;
    o.frames = true;
    o.workers = workers;
    o.quiet = true;
    o.seed = 3;
    run_landing(o);
    return out;
  };
  const fs::path a = gen("land_a", 2), b = gen("land_b", 1);
  const json idx = read_json(a / "landings.json");
  REQUIRE(idx["landings"].size() == 2);
  for (const json& e : idx["landings"]) {
    const std::string video = e["video"];
    REQUIRE(fs::exists(a / video));
    cv::VideoCapture cap((a / video).string());
    REQUIRE(cap.isOpened());
    int n = 0;
    cv::Mat f;
    while (cap.read(f)) {
      CHECK(f.cols == 320);
      CHECK(f.rows == 240);
      ++n;
    }
    CHECK(n == 12);
    const json v = read_json(a / e["annotation"].get<std::string>());
    CHECK(v["frames"].size() == 12);
    CHECK(v["video"] == video);
    const std::string stem = fs::path(video).stem().string();
    CHECK(fs::exists(a / (stem + "_frames") / "000011.png"));
    // identical ground truth and frames with 1 or 2 workers
    CHECK(read_text(a / e["annotation"].get<std::string>()) == read_text(b / e["annotation"].get<std::string>()));
    const cv::Mat fa = cv::imread((a / (stem + "_frames") / "000005.png").string());
    const cv::Mat fb = cv::imread((b / (stem + "_frames") / "000005.png").string());
    REQUIRE(!fa.empty());
    CHECK(cv::norm(fa, fb, cv::NORM_INF) == 0);
  }
  CHECK(read_text(a / "landings.json") == read_text(b / "landings.json"));
}

// At small frames the minimum house size (64 px) is hard to meet; make_still used to return a sample
// without a world when none of its first 8 worlds could place the plan, and rendering crashed
// (aerolite-synth still --imgsz 192 --hfov 35:49 --train 1000 --seed 7: image 203, 2 nests and 3 houses).
TEST_CASE("still: every plan item of a small-frame split gets a scene", "[synth][still]") {
  StillConfig cfg;
  cfg.width = cfg.height = 192;
  cfg.hfov_min = 35;
  cfg.hfov_max = 49;
  const int n = 1000;
  const uint64_t split_seed = mix_seed(7, 0x7124);  // run_still's train split
  const auto plan = make_plan(n, spec_targets("train", n), split_seed);
  int checked = 0;
  for (int i = 150; i < 230; ++i) {
    const StillSample s = make_still(mix_seed(split_seed, static_cast<uint64_t>(i) + 1), plan[i], cfg);
    INFO("image " << i + 1 << ": " << plan[i].nests << " nests, " << plan[i].houses << " houses");
    REQUIRE(s.world != nullptr);
    ++checked;
  }
  CHECK(checked == 80);
}

TEST_CASE("render: conditions change the image as expected", "[synth][render]") {
  StillPlanItem plan;
  plan.nests = 1;
  plan.qr = {true, false};
  plan.houses = 0;
  StillConfig cfg;
  cfg.width = 320;
  cfg.height = 240;
  cfg.rain = cfg.fog = cfg.blur = 0;
  cfg.altitude_min = 8;
  cfg.altitude_max = 9;
  cfg.look.families &= ~(1u << static_cast<int>(Family::Camera));  // lighting only (gamma etc. tested below)
  // One scene under each lighting (forcing the lighting in make_still would draw another world each time).
  cfg.lighting = "day";
  const StillSample s = make_still(42, plan, cfg);
  auto mean_of = [&](const std::string& light) {
    World w = *s.world;
    Rng cr(7);
    w.cond = sample_conditions(cr, light, 0, 0, 0, cfg.look);
    Renderer r;
    cv::Mat img;
    FrameEffects fx;
    fx.seed = 1;
    r.render(w, s.cam, fx, img);
    cv::Mat img2;
    r.render(w, s.cam, fx, img2);
    CHECK(cv::norm(img, img2, cv::NORM_INF) == 0);  // deterministic
    return cv::mean(img);
  };
  const cv::Scalar day = mean_of("day"), low = mean_of("low"), night = mean_of("night");
  const double d = day[0] + day[1] + day[2], l = low[0] + low[1] + low[2], n = night[0] + night[1] + night[2];
  CHECK(d > l);
  CHECK(l > n * 0.8);
  CHECK(d > 150);
}

TEST_CASE("cli: bad options are reported with their name", "[synth][cli]") {
  const auto run = run_cli;
  std::string err;
  CHECK(run({"still", "--out", "/tmp/x", "--train", "abc"}, err) == 2);
  CHECK(err.find("--train") != std::string::npos);
  CHECK(run({"landing", "--out", "/tmp/x", "--delta", "-1"}, err) == 2);
  CHECK(err.find("--delta") != std::string::npos);
  CHECK(run({"landing", "--out", "/tmp/x", "--bogus"}, err) == 2);
  CHECK(err.find("--bogus") != std::string::npos);
  CHECK(run({"still", "--train", "3"}, err) == 2);
  CHECK(err.find("--out") != std::string::npos);
  CHECK(run({"still", "--out", "/tmp/x", "--width"}, err) == 2);
  CHECK(err.find("--width: missing value") != std::string::npos);
  CHECK(run({"landing", "--out", "/tmp/x", "--hfov", "90:40"}, err) == 2);
  CHECK(err.find("--hfov") != std::string::npos);
  CHECK(run({"still", "--out", "/tmp/x", "--altitude", "50"}, err) == 2);
  CHECK(err.find("--altitude: expected metres in [0.3, 40]") != std::string::npos);
  CHECK(run({"still", "--out", "/tmp/x", "--altitude", "30:8"}, err) == 2);
  CHECK(err.find("--altitude: range '30:8'") != std::string::npos);
  CHECK(run({"still", "--out", "/tmp/x", "--lighting", "dusk"}, err) == 2);
  CHECK(err.find("--lighting") != std::string::npos);
  CHECK(run({"fly"}, err) == 2);
  CHECK(run({"--help"}, err) == 0);
}

// --altitude MIN:MAX: every image at MIN or above; a nest image with few houses at MAX or below
// (more houses in view need a higher camera, see the option's help).
TEST_CASE("cli: still --altitude bounds the camera height", "[synth][cli]") {
  const fs::path out = temp_dir("altitude");
  std::string err;
  REQUIRE(run_cli({"still", "--out", out.string(), "--train", "0", "--val", "12", "--imgsz", "320", "--altitude", "6:9",
                   "--quiet"},
                  err) == 0);
  const json j = read_json(out / "annotations" / "instances_val.json");
  std::map<int, std::pair<int, int>> counts;  // image id -> (nests, houses)
  for (const auto& a : j["annotations"]) {
    auto& c = counts[a["image_id"].get<int>()];
    const int cat = a["category_id"].get<int>();
    if (cat == 1) ++c.first;
    if (cat == 3) ++c.second;
  }
  int bounded = 0;
  for (const auto& im : j["images"]) {
    const double h = im["synth"]["altitude_m"].get<double>();
    INFO("image " << im["id"] << " at " << h << " m");
    CHECK(h >= 6.0 - 1e-3);
    const auto c = counts[im["id"].get<int>()];
    if (c.first > 0 && c.second <= 1) {
      CHECK(h <= 9.0 + 1e-3);
      ++bounded;
    }
  }
  CHECK(bounded >= 3);
}

#if AEROLITE_SYNTH_HAVE_COCO
TEST_CASE("still: dataset reads back through aerolite::load_coco with identical boxes and masks", "[synth][coco]") {
  const fs::path out = temp_dir("coco");
  StillOptions o;
  o.out = out.string();
  o.train = 10;
  o.val = 3;
  o.cfg.width = 400;
  o.cfg.height = 300;
  o.quiet = true;
  o.seed = 9;
  run_still(o);
  for (const std::string split : {"train", "val"}) {
    const json j = read_json(out / "annotations" / ("instances_" + split + ".json"));
    const aerolite::data::CocoDataset ds =
        aerolite::data::load_coco((out / "annotations" / ("instances_" + split + ".json")).string(), (out / "images" / split).string());
    CHECK(ds.warnings.empty());
    for (const auto& w : ds.warnings) WARN(w);
    REQUIRE(ds.images.size() == j["images"].size());
    REQUIRE(ds.num_instances() == j["annotations"].size());
    std::map<int64_t, json> anns;
    for (const json& a : j["annotations"]) anns[a["id"]] = a;
    for (const auto& im : ds.images) {
      CHECK(im.width == 400);
      CHECK(im.height == 300);
      for (const auto& in : im.instances) {
        REQUIRE(anns.count(in.ann_id) == 1);
        const json& a = anns[in.ann_id];
        CHECK(in.class_id == a["category_id"].get<int>() - 1);  // Nest/QRcode/House -> nest/qrcode/house
        CHECK(in.category_id == a["category_id"].get<int>());
        const json& b = a["bbox"];
        CHECK(in.box[0] == Approx(b[0].get<double>()).margin(1e-3));
        CHECK(in.box[1] == Approx(b[1].get<double>()).margin(1e-3));
        CHECK(in.box[2] == Approx(b[0].get<double>() + b[2].get<double>()).margin(1e-3));
        CHECK(in.box[3] == Approx(b[1].get<double>() + b[3].get<double>()).margin(1e-3));
        REQUIRE(in.polygons.size() == 1);
        const json& seg = a["segmentation"][0];
        REQUIRE(in.polygons[0].size() == seg.size());
        for (size_t k = 0; k < seg.size(); ++k) CHECK(in.polygons[0][k] == Approx(seg[k].get<double>()).margin(1e-3));
        CHECK(in.area == Approx(a["area"].get<double>()).margin(1e-2));
        // the mask the reader rasterises covers the polygon: same area up to the boundary pixels,
        // inside the box
        const cv::Mat m = aerolite::data::rasterize_instance(in, im.width, im.height);
        const double area = cv::countNonZero(m);
        const auto poly = pairs(seg);
        double perim = 0;
        for (size_t k = 0; k < poly.size(); ++k)
          perim += std::hypot(poly[k].first - poly[(k + 1) % poly.size()].first, poly[k].second - poly[(k + 1) % poly.size()].second);
        CHECK(std::abs(area - a["area"].get<double>()) <= 0.75 * perim + 4);
        const cv::Rect r = aerolite::data::mask_bbox(m);
        if (r.area() > 0) {
          CHECK(r.x >= std::floor(b[0].get<double>()) - 1);
          CHECK(r.y >= std::floor(b[1].get<double>()) - 1);
          CHECK(r.x + r.width <= std::ceil(b[0].get<double>() + b[2].get<double>()) + 1);
          CHECK(r.y + r.height <= std::ceil(b[1].get<double>() + b[3].get<double>()) + 1);
        }
      }
    }
  }
}
#endif

// ------------------------------------------------------------------------------------------------
// Appearance families (issue 17)

namespace {

// The test's own projection of a world point with a library camera (R camera->world, pinhole).
bool project_point(const Camera& cam, const Vec3& p, P2& uv) {
  Cam c;
  c.fx = cam.K.fx;
  c.fy = cam.K.fy;
  c.cx = cam.K.cx;
  c.cy = cam.K.cy;
  c.W = cam.K.width;
  c.H = cam.K.height;
  for (int i = 0; i < 9; ++i) c.R[i] = cam.pose.R(i / 3, i % 3);
  c.C = {cam.pose.C[0], cam.pose.C[1], cam.pose.C[2]};
  return c.project({p[0], p[1], p[2]}, uv.first, uv.second);
}

// Signed-area test: q inside (or within `tol` px of) the convex polygon p.
bool inside_convex(const std::vector<P2>& p, P2 q, double tol) {
  double sign = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    const P2 a = p[i], b = p[(i + 1) % p.size()];
    const double L = std::hypot(b.first - a.first, b.second - a.second);
    if (L < 1e-12) continue;
    const double cr = ((b.first - a.first) * (q.second - a.second) - (b.second - a.second) * (q.first - a.first)) / L;
    if (sign == 0 && std::abs(cr) > tol) sign = cr > 0 ? 1 : -1;
    if (sign != 0 && cr * sign < -tol) return false;
  }
  return true;
}

std::vector<P2> to_pairs(const Poly& p) {
  std::vector<P2> o;
  for (const Pt& q : p) o.push_back({q.x, q.y});
  return o;
}

// The nest coordinates (along the length, along the width) of a world point.
P2 nest_frame(const NestModel& n, const Vec3& p) {
  const double dx = p[0] - n.center.x, dy = p[1] - n.center.y;
  return {dx * std::cos(n.yaw) + dy * std::sin(n.yaw), -dx * std::sin(n.yaw) + dy * std::cos(n.yaw)};
}

// One frame of `w` seen by `cam`, with the frame effects of seed `fx_seed`.
cv::Mat render_frame(const World& w, const Camera& cam, uint64_t fx_seed) {
  Renderer ren;
  FrameEffects fx;
  fx.seed = fx_seed;
  cv::Mat img;
  ren.render(w, cam, fx, img);
  return img;
}

StillConfig look_cfg(LookKey key, int value) {
  StillConfig cfg;
  cfg.width = 320;
  cfg.height = 240;
  cfg.lighting = "day";
  cfg.rain = cfg.fog = cfg.blur = 0;
  cfg.look.allowed[static_cast<int>(key)] = 1u << value;
  return cfg;
}

bool is_nest_object(const Object& o) {
  for (const Face& f : o.faces)
    if (f.material == kMatNest || f.material == kMatQr) return true;
  return false;
}

// Renders the world twice, the second time with the faces `pick` selects darkened (same geometry,
// so the same per-pixel detail and exposure; no shadows, no glare), and counts the pixels that
// change inside and outside `label` (dilated by 3 px for the optics blur, sigma < 1 px).
struct ChangeCount {
  double in = 0, out = 0;
  int faces = 0;
};
ChangeCount darkened_change(const World& world, const Camera& cam, const std::function<bool(const Object&, const Face&)>& pick,
                            const Poly& label) {
  World with = world;
  with.cond.shadow_strength = 0;
  with.glares.clear();
  World without = with;
  ChangeCount n;
  for (Object& o : without.objects)
    for (Face& f : o.faces)
      if (pick(o, f)) {
        f.color *= 0.4f;
        f.shade *= 0.4f;
        ++n.faces;
      }
  Renderer ren;
  FrameEffects fx;
  fx.seed = 5;
  cv::Mat a, b, diff, changed;
  ren.render(with, cam, fx, a);
  ren.render(without, cam, fx, b);
  cv::absdiff(a, b, diff);
  cv::cvtColor(diff, changed, cv::COLOR_BGR2GRAY);
  changed = changed > 12;
  cv::Mat inside = cv::Mat::zeros(a.size(), CV_8U);
  std::vector<cv::Point> pts;
  for (const Pt& q : label) pts.emplace_back(cvRound(q.x), cvRound(q.y));
  cv::fillConvexPoly(inside, pts, cv::Scalar(255));
  cv::dilate(inside, inside, cv::Mat(), cv::Point(-1, -1), 3);
  n.in = cv::countNonZero(changed & inside);
  n.out = cv::countNonZero(changed & ~inside);
  return n;
}

}  // namespace

TEST_CASE("look: the help lists every key's values from the name tables", "[synth][look]") {
  const std::string h = look_values_help();
  CHECK(h.find("marker=qr|aruco|apriltag|datamatrix|aztec|hpad|rings") != std::string::npos);
  CHECK(h.find("roof=flat|gable|hip|pitched") != std::string::npos);
  for (int k = 0; k < static_cast<int>(LookKey::kCount); ++k)
    CHECK(h.find(std::string(look_key_name(static_cast<LookKey>(k))) + "=") != std::string::npos);
  // every listed value parses as a filter of its key
  int values = 0;
  size_t at = 0;
  while (at < h.size()) {
    size_t end = h.find(", ", at);
    if (end == std::string::npos) end = h.size();
    const std::string item = h.substr(at, end - at);  // key=v1|v2|...
    const size_t eq = item.find('=');
    REQUIRE(eq != std::string::npos);
    size_t v0 = eq + 1;
    for (;;) {
      const size_t bar = item.find('|', v0);
      const std::string value = item.substr(v0, bar == std::string::npos ? std::string::npos : bar - v0);
      const LookFilter f = parse_look_filter("--holdout", item.substr(0, eq + 1) + value);
      CHECK(std::string(look_key_name(f.key)) == item.substr(0, eq));
      CHECK(f.mask != 0);
      ++values;
      if (bar == std::string::npos) break;
      v0 = bar + 1;
    }
    at = end + 2;
  }
  CHECK(values == 4 + 4 + 7 + 4 + 8);  // designs, colours, marker kinds, roofs + "pitched", grounds
  CHECK(parse_look_filter("--holdout", "marker=hpad+rings").mask == 0b1100000u);
}

TEST_CASE("look: families and held-out values are parsed with clear errors", "[synth][look]") {
  CHECK(parse_families("--families", "all") == 63u);
  CHECK(parse_families("--families", "none") == 0u);
  const unsigned nm = parse_families("--families", "nest,marker");
  LookOptions o;
  o.families = nm;
  CHECK(o.on(Family::Nest));
  CHECK(o.on(Family::Marker));
  CHECK_FALSE(o.on(Family::Camera));
  o.families = parse_families("--families", "-camera,-geometry");
  CHECK(o.on(Family::House));
  CHECK_FALSE(o.on(Family::Camera));
  CHECK_FALSE(o.on(Family::Geometry));
  CHECK(families_list(nm) == "nest,marker");
  try {
    parse_families("--families", "nest,lights");
    FAIL("no error for an unknown family");
  } catch (const std::invalid_argument& e) {
    const std::string m = e.what();
    CHECK(m.find("--families") != std::string::npos);
    CHECK(m.find("'lights'") != std::string::npos);
    CHECK(m.find("nest, marker, house, ground, camera, geometry") != std::string::npos);
  }
  const LookFilter pitched = parse_look_filter("--holdout", "roof=pitched");
  CHECK(pitched.key == LookKey::Roof);
  CHECK(pitched.mask == ((1u << static_cast<int>(RoofType::Gable)) | (1u << static_cast<int>(RoofType::Hip))));
  CHECK(parse_look_filter("--holdout", "marker=aruco+apriltag").mask == 0b110u);
  try {
    parse_look_filter("--holdout", "nest=tent");
    FAIL("no error for an unknown value");
  } catch (const std::invalid_argument& e) {
    const std::string m = e.what();
    CHECK(m.find("--holdout") != std::string::npos);
    CHECK(m.find("box, open, pad, hangar") != std::string::npos);
  }
  CHECK_THROWS_AS(parse_look_filter("--holdout", "roof"), std::invalid_argument);
  CHECK_THROWS_AS(parse_look_filter("--holdout", "sky=blue"), std::invalid_argument);
  // split looks: train never draws the held-out values, val only them; excluded values neither
  const LookOptions base;
  const LookFilter hangar = parse_look_filter("--holdout", "nest=hangar");
  const LookFilter snow = parse_look_filter("--exclude", "ground=snow");
  const LookOptions tr = split_look(base, {hangar}, {snow}, false), va = split_look(base, {hangar}, {snow}, true);
  for (int d = 0; d < static_cast<int>(NestDesign::kCount); ++d) {
    CHECK(tr.allows(LookKey::Nest, d) == (d != static_cast<int>(NestDesign::Hangar)));
    CHECK(va.allows(LookKey::Nest, d) == (d == static_cast<int>(NestDesign::Hangar)));
  }
  CHECK_FALSE(tr.allows(LookKey::Ground, static_cast<int>(GroundKind::Snow)));
  CHECK_FALSE(va.allows(LookKey::Ground, static_cast<int>(GroundKind::Snow)));
  CHECK(va.allows(LookKey::Ground, static_cast<int>(GroundKind::Grass)));
  LookOptions no_nest;
  no_nest.families = parse_families("--families", "-nest");
  CHECK_THROWS_AS(split_look(no_nest, {hangar}, {}, false), std::invalid_argument);
  CHECK_THROWS_AS(split_look(base, {hangar}, {hangar}, true), std::invalid_argument);  // val left empty
  Rng r(3);
  for (int i = 0; i < 200; ++i) CHECK(va.pick(LookKey::Nest, {0.4, 0.2, 0.2, 0.2}, r) == static_cast<int>(NestDesign::Hangar));
}

TEST_CASE("markers: ArUco- and AprilTag-like grids have a dark border and a mixed interior", "[synth][qr]") {
  for (int bits = 4; bits <= 6; ++bits) {
    Rng r(bits);
    const QrGrid a = make_aruco(bits, r);
    REQUIRE(a.n == bits + 2);
    int dark = 0;
    for (int y = 0; y < a.n; ++y)
      for (int x = 0; x < a.n; ++x) {
        const bool border = y == 0 || x == 0 || y == a.n - 1 || x == a.n - 1;
        if (border) CHECK(a.at(y, x));
        else dark += a.at(y, x);
      }
    CHECK(4 * dark >= bits * bits);
    CHECK(4 * dark <= 3 * bits * bits);
  }
  Rng r(9);
  const QrGrid t = make_apriltag(r);
  CHECK(t.n == 8);
  for (int i = 0; i < 8; ++i) CHECK((t.at(0, i) && t.at(7, i) && t.at(i, 0) && t.at(i, 7)));
  CHECK_THROWS_AS(make_aruco(3, r), std::invalid_argument);
}

TEST_CASE("markers: Data Matrix-like L finder and clock track, Aztec-like bullseye and orientation marks", "[synth][qr]") {
  for (int n = 10; n <= 18; n += 2) {
    Rng r(n);
    const QrGrid d = make_datamatrix(n, r);
    REQUIRE(d.n == n);
    int dark = 0;
    for (int i = 0; i < n; ++i) {
      CHECK(d.at(i, 0));      // the solid left column
      CHECK(d.at(n - 1, i));  // and bottom row
      CHECK(d.at(0, i) == (i % 2 == 0));              // the clock along the top
      CHECK(d.at(i, n - 1) == ((n - 1 - i) % 2 == 0));  // and down the right side
    }
    for (int y = 1; y < n - 1; ++y)
      for (int x = 1; x < n - 1; ++x) dark += d.at(y, x);
    CHECK(dark > 0);
    CHECK(dark < (n - 2) * (n - 2));
  }
  Rng r(4);
  CHECK_THROWS_AS(make_datamatrix(11, r), std::invalid_argument);
  CHECK_THROWS_AS(make_datamatrix(20, r), std::invalid_argument);
  for (int layers = 1; layers <= 4; ++layers) {
    const QrGrid a = make_aztec(layers, r);
    REQUIRE(a.n == 11 + 4 * layers);
    const int m = a.n / 2;
    for (int y = m - 4; y <= m + 4; ++y)
      for (int x = m - 4; x <= m + 4; ++x)
        CHECK(a.at(y, x) == (std::max(std::abs(y - m), std::abs(x - m)) % 2 == 0));  // the rings
    // orientation: 3 dark at the top-left corner of the next ring, 2 at the top-right, 1 at the bottom-right
    CHECK((a.at(m - 5, m - 5) && a.at(m - 5, m - 4) && a.at(m - 4, m - 5)));
    CHECK((a.at(m - 5, m + 5) && a.at(m - 4, m + 5) && !a.at(m - 5, m + 4)));
    CHECK((a.at(m + 5, m + 5) && !a.at(m + 4, m + 5) && !a.at(m + 5, m + 4)));
    CHECK((!a.at(m + 5, m - 5) && !a.at(m + 4, m - 5) && !a.at(m + 5, m - 4)));
  }
  CHECK_THROWS_AS(make_aztec(5, r), std::invalid_argument);
}

namespace {
// A grid drawn as text ('#' dark, '.' light), row by row.
void check_grid(const QrGrid& g, const std::vector<std::string>& rows) {
  REQUIRE(g.n == static_cast<int>(rows.size()));
  for (int r = 0; r < g.n; ++r) {
    std::string got;
    for (int c = 0; c < g.n; ++c) got += g.at(r, c) ? '#' : '.';
    CHECK(got == rows[static_cast<size_t>(r)]);
  }
}
}  // namespace

TEST_CASE("markers: the H pad and the ring target are dark-bordered and carry their shape", "[synth][qr]") {
  check_grid(make_hpad(7, 1), {"#######", "#.....#", "#.#.#.#", "#.###.#", "#.#.#.#", "#.....#", "#######"});
  check_grid(make_hpad(11, 2), {"###########", "#.........#", "#.##...##.#", "#.##...##.#", "#.#######.#",
                                "#.#######.#", "#.#######.#", "#.##...##.#", "#.##...##.#", "#.........#",
                                "###########"});
  check_grid(make_rings(7), {"#######", "#.....#", "#.###.#", "#.#.#.#", "#.###.#", "#.....#", "#######"});
  // Every size make_marker draws: frame, light margin, the uprights and cross bar, open above and below it.
  for (int n = 7; n <= 13; n += 2)
    for (int bar = 1; bar <= (n >= 11 ? 2 : 1); ++bar) {
      const QrGrid h = make_hpad(n, bar);
      REQUIRE(h.n == n);
      const int m = n / 2;
      for (int i = 0; i < n; ++i) CHECK((h.at(0, i) && h.at(n - 1, i) && h.at(i, 0) && h.at(i, n - 1)));
      for (int i = 1; i < n - 1; ++i) CHECK((!h.at(1, i) && !h.at(n - 2, i) && !h.at(i, 1) && !h.at(i, n - 2)));
      for (int r = 2; r <= n - 3; ++r)
        for (int w = 0; w < bar; ++w) CHECK((h.at(r, 2 + w) && h.at(r, n - 3 - w)));  // uprights, bar wide
      for (int c = 2; c <= n - 3; ++c) CHECK(h.at(m, c));                                 // the cross bar
      CHECK(!h.at(2, m));
      CHECK(!h.at(n - 3, m));
      CHECK(!h.at(m - bar, m));  // the cross bar is 2*bar-1 thick
    }
  CHECK_THROWS_AS(make_hpad(5, 1), std::invalid_argument);
  CHECK_THROWS_AS(make_hpad(8, 1), std::invalid_argument);
  CHECK_THROWS_AS(make_hpad(15, 1), std::invalid_argument);
  CHECK_THROWS_AS(make_hpad(7, 2), std::invalid_argument);
  CHECK_THROWS_AS(make_hpad(9, 2), std::invalid_argument);  // no H left: the gap and openings one module
  CHECK_THROWS_AS(make_hpad(11, 3), std::invalid_argument);
  for (int n = 7; n <= 15; n += 2) {
    const QrGrid g = make_rings(n);
    REQUIRE(g.n == n);
    const int m = n / 2;
    for (int i = 0; i < n; ++i) CHECK((g.at(0, i) && g.at(i, 0) && g.at(n - 1, i) && g.at(i, n - 1)));  // border
    for (int i = 1; i < n - 1; ++i) CHECK((!g.at(1, i) && !g.at(i, 1)));                              // light ring
    for (int i = 2; i < n - 2; ++i) CHECK((g.at(2, i) && g.at(i, 2)));                                 // dark ring
    CHECK(g.at(m, m) == (m % 2 == 0));  // the centre: dark when an even number of rings lies outside it
  }
  CHECK_THROWS_AS(make_rings(5), std::invalid_argument);
  CHECK_THROWS_AS(make_rings(17), std::invalid_argument);
}

// Every nest design with every marker kind: the marker (with its printed quiet zone) lies on the
// deck, the QRcode box inside the Nest polygon, the Nest polygon is the hull of the projected box,
// and rendering the nest changes the image only inside that polygon.
TEST_CASE("nests: every design and marker gives labels consistent with the rendering", "[synth][look][truth]") {
  StillPlanItem plan;
  plan.nests = 1;
  plan.qr = {true, false};
  int checked = 0, shadowed = 0;
  for (int d = 0; d < static_cast<int>(NestDesign::kCount); ++d)
    for (int k = 0; k < static_cast<int>(MarkerKind::kCount); ++k)
      for (int seed = 0; seed < 2; ++seed) {
        StillConfig cfg = look_cfg(LookKey::Nest, d);
        cfg.look.allowed[static_cast<int>(LookKey::Marker)] = 1u << k;
        cfg.look.families &= ~(1u << static_cast<int>(Family::Camera));  // no defocus / rolling bands
        cfg.altitude_min = 1.5 + seed;
        cfg.altitude_max = 3 + 2 * seed;
        plan.on_roof = seed == 1;
        plan.houses = plan.on_roof ? 1 : 0;
        INFO("design " << nest_design_name(static_cast<NestDesign>(d)) << ", marker " << marker_kind_name(static_cast<MarkerKind>(k))
                       << ", seed " << seed);
        StillSample s = make_still(1000 + 10 * d + k + 100 * seed, plan, cfg);
        REQUIRE(s.world->nests.size() == 1);
        const NestModel& n = s.world->nests[0];
        CHECK(static_cast<int>(n.design) == d);
        CHECK(static_cast<int>(n.marker) == k);
        CHECK(n.length >= 0.6 - 1e-9);
        CHECK(n.length <= 2.5 + 1e-9);
        shadowed += n.marker_shadow;
        // marker plate inside the deck, symbol 15-70 % of the deck's short side
        const double m = n.qr_side / n.qr.n, plate = n.qr_side + 2 * n.quiet * m;
        const Poly pc = rect_corners(n.qr_center, plate, plate, n.qr_yaw);
        for (const Pt& p : pc) {
          const P2 f = nest_frame(n, Vec3(p.x, p.y, 0));
          CHECK(std::abs(f.first) <= 0.5 * n.deck_length() + 1e-9);
          CHECK(std::abs(f.second) <= 0.5 * n.deck_width() + 1e-9);
        }
        CHECK(n.qr_side <= 0.70 * std::min(n.deck_length(), n.deck_width()) + 1e-9);
        CHECK(n.qr_side >= 0.15 * std::min(n.deck_length(), n.deck_width()) - 1e-9);
        // labels
        const Instance* nest = nullptr;
        const Instance* qr = nullptr;
        for (const Instance& l : s.labels) {
          if (l.cls == kNest) nest = &l;
          if (l.cls == kQr) qr = &l;
        }
        REQUIRE(nest != nullptr);
        REQUIRE(qr != nullptr);
        const auto np = to_pairs(nest->polygon);
        for (const P2& q : to_pairs(qr->polygon)) CHECK(inside_convex(np, q, 0.02));
        std::vector<P2> proj;
        for (const Vec3& c : n.corners()) {
          P2 uv;
          REQUIRE(project_point(s.cam, c, uv));
          proj.push_back(uv);
        }
        const auto expect = clip_to(hull(proj), s.cam.K.width, s.cam.K.height);
        CHECK(area_of(np) == Approx(area_of(expect)).epsilon(1e-3).margin(0.5));
        const ChangeCount ch = darkened_change(*s.world, s.cam, [](const Object& o, const Face&) { return is_nest_object(o); }, nest->polygon);
        REQUIRE(ch.faces > 0);
        const double changed_in = ch.in, changed_out = ch.out;
        CHECK(changed_out <= 0.002 * nest->area + 2);
        CHECK(changed_in >= 0.5 * nest->area);  // the nest is drawn where its label is
        ++checked;
      }
  CHECK(checked == 2 * static_cast<int>(NestDesign::kCount) * static_cast<int>(MarkerKind::kCount));
  CHECK(shadowed > 0);
}

// Every roof type: the House label is the hull of the projected roof planes, the roof is drawn
// only inside it, and the flush items on pitched roofs (panels, windows, ridge tiles) lie inside it.
TEST_CASE("houses: every roof type gives labels consistent with the roof geometry", "[synth][look][truth]") {
  StillPlanItem plan;
  plan.houses = 2;
  int slope_items = 0, fronts = 0;
  for (int t = 0; t < 3; ++t)
    for (int seed = 0; seed < 4; ++seed) {
      StillConfig cfg = look_cfg(LookKey::Roof, t);
      StillSample s = make_still(2000 + 10 * t + seed, plan, cfg);
      INFO("roof type " << t << ", seed " << seed);
      const World& w = *s.world;
      int houses = 0;
      for (const Instance& l : s.labels) {
        if (l.cls != kHouse) continue;
        ++houses;
        const HouseModel& h = w.houses[static_cast<size_t>(l.ref)];
        CHECK(static_cast<int>(h.roof) == t);
        if (t != 0) CHECK(h.ridge_z > h.eave_z);
        std::vector<P2> proj;
        bool front = true;
        for (const auto& f : h.roof_faces())
          for (const Vec3& p : f) {
            P2 uv;
            front = front && project_point(s.cam, p, uv);
            proj.push_back(uv);
          }
        if (!front) continue;
        const auto lp = to_pairs(l.polygon);
        CHECK(area_of(lp) == Approx(area_of(clip_to(hull(proj), s.cam.K.width, s.cam.K.height))).epsilon(1e-3).margin(0.5));
        const auto full = hull(proj);
        // darkening this house's roof surfaces changes the image only inside its House polygon
        const Poly grown = rect_corners(h.center, h.length + 2 * h.overhang + 0.02, h.width + 2 * h.overhang + 0.02, h.yaw);
        auto on_roof = [&](const Object&, const Face& f) {
          if (f.material != kMatRoof) return false;
          for (const Vec3& p : f.pts)
            if (!point_in_polygon(grown, Pt(p[0], p[1]))) return false;
          return true;
        };
        const ChangeCount ch = darkened_change(w, s.cam, on_roof, l.polygon);
        REQUIRE(ch.faces > 0);
        CHECK(ch.out <= 0.002 * l.area + 2);
        // The label is the convex hull of the roof: seen from a gable end it also covers the gable
        // wall under the ridge. When the projected planes fill their hull, the roof fills the
        // polygon (roof items and parapets cover the rest).
        double planes_area = 0;
        bool all_front = true;  // a plane facing away is hidden by the others (and overlaps them)
        for (const auto& f : h.roof_faces()) {
          Vec3 nrm = (f[1] - f[0]).cross(f[2] - f[0]);
          if (nrm[2] < 0) nrm = -nrm;
          all_front = all_front && (s.cam.pose.C - f[0]).dot(nrm) > 0;
          std::vector<P2> q;
          for (const Vec3& p : f) {
            P2 uv;
            project_point(s.cam, p, uv);
            q.push_back(uv);
          }
          planes_area += area_of(q);
        }
        const bool convex = all_front && planes_area >= 0.97 * area_of(full);
        if (convex) CHECK(ch.in >= 0.5 * l.area);
        fronts += convex;
        for (const SlopeItem& it : w.slope_items) {
          if (it.house != l.ref) continue;
          ++slope_items;
          const auto planes = h.roof_faces();
          const auto& p = planes[static_cast<size_t>(it.plane)];
          const Vec3 top0 = p.size() > 3 ? p[3] : p[2];
          for (double u : {it.u0, it.u1})
            for (double v : {it.v0, it.v1}) {
              const Vec3 a = p[0] + u * (p[1] - p[0]), b = top0 + u * (p[2] - top0);
              P2 uv;
              REQUIRE(project_point(s.cam, a + v * (b - a), uv));
              CHECK(inside_convex(full, uv, 0.05));
            }
        }
      }
      CHECK(houses == 2);
    }
  CHECK(slope_items > 0);
  CHECK(fronts >= 18);  // most of the 24 houses are seen with all planes facing the camera
}

// Hard negatives (decoy pads, white boxes) and ground materials never produce labels.
TEST_CASE("ground: hard negatives never get labels", "[synth][look][truth]") {
  StillPlanItem plan;  // no nest, no house
  int decoys = 0, kinds = 0, ponds = 0;
  for (int g = 1; g < static_cast<int>(GroundKind::kCount); ++g)
    for (int seed = 0; seed < 3; ++seed) {
      StillConfig cfg = look_cfg(LookKey::Ground, g);
      StillSample s = make_still(3000 + 10 * g + seed, plan, cfg);
      const World& w = *s.world;
      CHECK(static_cast<int>(w.ground_kind) == g);
      kinds += static_cast<int>(w.ground_kind) == g;
      CHECK(w.nests.empty());
      decoys += static_cast<int>(w.pads.size());
      CHECK(s.labels.empty());
      if (g == static_cast<int>(GroundKind::Water)) ponds += !w.water.empty();  // (none when a road fills the view)
    }
  CHECK(kinds == 21);
  CHECK(decoys > 0);
  CHECK(ponds > 0);
}

// Camera family: each effect moves the image the way it should, against the same frame without it.
TEST_CASE("render: camera family effects change the image as expected", "[synth][render][look]") {
  StillPlanItem plan;
  plan.nests = 1;
  plan.qr = {true, false};
  StillConfig cfg = look_cfg(LookKey::Nest, 0);
  cfg.altitude_min = 6;
  cfg.altitude_max = 8;
  StillSample s = make_still(77, plan, cfg);
  auto render = [&](const std::function<void(Conditions&)>& tweak) {
    World w = *s.world;
    w.cond.white_balance = cv::Vec3f(1, 1, 1);
    w.cond.gamma = 1;
    w.cond.defocus_px = w.cond.rolling_amp = w.cond.rolling_ramp = 0;
    w.cond.noise_read = w.cond.noise_shot = 0;  // sensor noise would dominate the sharpness measure
    w.glares.clear();
    tweak(w.cond);
    return render_frame(w, s.cam, 3);
  };
  auto sharpness = [](const cv::Mat& img) {
    cv::Mat g, lap;
    cv::cvtColor(img, g, cv::COLOR_BGR2GRAY);
    cv::Laplacian(g, lap, CV_32F);
    cv::Scalar m, sd;
    cv::meanStdDev(lap, m, sd);
    return sd[0];
  };
  // spread of the row means of img / base (exposure banding)
  auto row_spread = [](const cv::Mat& img, const cv::Mat& base) {
    cv::Mat a, b, ra, rb;
    img.convertTo(a, CV_32FC3);
    base.convertTo(b, CV_32FC3);
    cv::reduce(a.reshape(1, a.rows), ra, 1, cv::REDUCE_AVG);
    cv::reduce(b.reshape(1, b.rows), rb, 1, cv::REDUCE_AVG);
    cv::Mat q = (ra + 1) / (rb + 1);
    cv::Scalar m, sd;
    cv::meanStdDev(q, m, sd);
    return sd[0];
  };
  const cv::Mat base = render([](Conditions&) {});
  const cv::Scalar mb = cv::mean(base);
  const cv::Scalar warm = cv::mean(render([](Conditions& c) { c.white_balance = cv::Vec3f(0.8f, 1.f, 1.2f); }));
  CHECK(warm[2] / warm[0] > 1.2 * mb[2] / mb[0]);  // more red than blue
  const cv::Scalar bright = cv::mean(render([](Conditions& c) { c.gamma = 1.25; }));
  CHECK(bright[1] > mb[1] + 5);  // gamma > 1 lifts the mid-tones
  CHECK(sharpness(render([](Conditions& c) { c.defocus_px = 3; })) < 0.7 * sharpness(base));
  const cv::Mat banded = render([](Conditions& c) { c.rolling_amp = 0.08; c.rolling_period = 0.1; });
  CHECK(row_spread(banded, base) > 0.03);
  CHECK(row_spread(base, base) < 1e-6);
}

// Surface grain (issue 17): a model that saw grainy ground and clean roofs only took clean ground for
// roofs. The ground family draws the ground's grain and the house family the roofs' grime per image;
// each changes the textures and the render-time detail the way it says, and off they are the original.
TEST_CASE("look: the ground's grain and the roofs' grime", "[synth][render][look]") {
  StillPlanItem plan;
  plan.houses = 2;
  StillConfig on = look_cfg(LookKey::Ground, static_cast<int>(GroundKind::Grass));
  int clean = 0, grimy = 0;
  for (int seed = 0; seed < 40; ++seed) {
    const StillSample s = make_still(5000 + seed, plan, on);
    INFO("seed " << seed);
    CHECK(s.world->ground_grain >= 0.03f);
    CHECK(s.world->ground_grain <= 1.f);
    CHECK((s.world->roof_grime == 0.f || (s.world->roof_grime >= 0.05f && s.world->roof_grime <= 0.22f)));
    clean += s.world->ground_grain < 0.5f;
    grimy += s.world->roof_grime > 0.f;
  }
  CHECK(clean >= 10);  // about 56 % of 40 below 0.5 (70 % drawn log-uniform in [0.03, 1], 30 % at 1)
  CHECK(clean <= 35);
  CHECK(grimy >= 8);  // about half
  CHECK(grimy <= 32);
  StillConfig off = on;
  off.look.families = 0;
  const StillSample s0 = make_still(5000, plan, off);
  CHECK(s0.world->ground_grain == 1.f);
  CHECK(s0.world->roof_grime == 0.f);

  // contrast: the standard deviation of the grey image, and of its fine part (minus a 9x9 box blur)
  auto contrast = [](const cv::Mat& img, bool fine) {
    cv::Mat g, b;
    cv::cvtColor(img, g, cv::COLOR_BGR2GRAY);
    g.convertTo(g, CV_32F);
    if (fine) {
      cv::blur(g, b, cv::Size(9, 9));
      g = g - b;
    }
    cv::Scalar m, sd;
    cv::meanStdDev(g, m, sd);
    return sd[0];
  };
  // the ground's own texture (a world without roads, houses or trees: only the material's grain)
  World bare;
  bare.ground_kind = GroundKind::Grass;
  bare.type = SceneType::Rural;  // no verges or garden beds
  auto ground = [&](float grain) {
    bare.ground_grain = grain;
    Rng rng(9);
    return render_ground_texture(bare, 0, 25.6, 0.05, cv::Size(512, 512), rng);
  };
  const cv::Mat grainy = ground(1.f), smooth = ground(0.1f);
  CHECK(contrast(smooth, false) < 0.6 * contrast(grainy, false));
  CHECK(contrast(smooth, true) < 0.6 * contrast(grainy, true));

  const StillSample s = make_still(5100, plan, on);
  const World& w = *s.world;
  REQUIRE(!w.houses.empty());
  Rng r1(4);
  const cv::Mat roof = render_roof_texture(w.houses[0], cv::Size(256, 256), 0.05, r1);
  cv::Mat same = roof.clone(), stained = roof.clone();
  Rng r2 = r1;
  add_roof_grime(same, 0.05, 0.f, r2);
  CHECK(cv::norm(same, roof, cv::NORM_INF) == 0);
  CHECK(r2.next() == r1.next());  // no grime, no draws: the rest of the world is unchanged
  add_roof_grime(stained, 0.05, 0.2f, r2);
  CHECK(contrast(stained, false) > contrast(roof, false) + 2);
  CHECK(contrast(stained, true) > contrast(roof, true));

  // render-time detail: the same world (textures built already) with less ground grain is smoother
  auto frame = [&](float grain) {
    World v = *s.world;
    v.ground_grain = grain;
    v.cond.noise_read = v.cond.noise_shot = 0;
    return render_frame(v, s.cam, 3);
  };
  CHECK(contrast(frame(0.1f), true) < contrast(frame(1.f), true));
}

TEST_CASE("holdout: train never shows the held-out value, val shows only it", "[synth][look][holdout]") {
  auto run = [](const std::string& name, const std::string& filter) {
    const fs::path out = temp_dir(name);
    StillOptions o = small_still(out, 14, 8, 11);
    o.holdout.push_back(parse_look_filter("--holdout", filter));
    const auto summary = run_still(o);
    CHECK(summary["holdout"][0] == filter);
    return out;
  };
  {
    const fs::path out = run("hold_roof", "roof=pitched");
    int val_roofs = 0;
    for (const std::string split : {"train", "val"}) {
      const json j = read_json(out / "annotations" / ("instances_" + split + ".json"));
      for (const json& im : j["images"])
        for (const json& roof : im["synth"]["look"]["roofs"]) {
          if (split == "train") CHECK(roof == "flat");
          else CHECK(roof != "flat");
          val_roofs += split == "val";
        }
      if (split == "val")
        for (const json& im : j["images"]) CHECK(im["synth"]["nest_on"] != "roof");  // nests need a flat roof
    }
    CHECK(val_roofs > 0);
  }
  {
    const fs::path out = run("hold_nest", "nest=hangar");
    int val_nests = 0, train_nests = 0;
    for (const std::string split : {"train", "val"}) {
      const json j = read_json(out / "annotations" / ("instances_" + split + ".json"));
      for (const json& im : j["images"]) {
        const json& look = im["synth"]["look"];
        if (!look.contains("nest")) continue;
        if (split == "train") {
          CHECK(look["nest"] != "hangar");
          ++train_nests;
        } else {
          CHECK(look["nest"] == "hangar");
          ++val_nests;
        }
      }
    }
    CHECK(train_nests > 0);
    CHECK(val_nests > 0);
  }
}

TEST_CASE("cli: bad family options are reported with their name and the valid values", "[synth][cli][look]") {
  struct Case {
    std::vector<std::string> args;
    std::vector<std::string> message;  // parts the error must contain
  };
  const Case cases[] = {
      {{"still", "--out", "/tmp/x", "--families", "nest,sky"}, {"--families: unknown family 'sky'", "geometry"}},
      {{"still", "--out", "/tmp/x", "--holdout", "roof=round"}, {"--holdout", "pitched"}},
      {{"still", "--out", "/tmp/x", "--families", "-house", "--holdout", "roof=flat"}, {"'house' family"}},
      {{"landing", "--out", "/tmp/x", "--families", "bogus"}, {"--families"}},
      {{"preview", "--out", "/tmp/x", "--only", "family_sky"}, {"family_nest"}},
  };
  for (const Case& c : cases) {
    std::string err;
    INFO(c.args[3] << " " << c.args[4]);
    CHECK(run_cli(c.args, err) == 2);
    for (const std::string& m : c.message) CHECK(err.find(m) != std::string::npos);
  }
}
