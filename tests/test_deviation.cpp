// Landing deviation decision (SPEC section 4, paper Algorithm 1), its geometry, the alert
// confirmer, the real-time frame-skipping protocol and the warning metrics (AWD, ACC, FPR), on
// hand-computed cases. Crop 640x640 throughout: vision center (320, 320).
#include <nlohmann/json.hpp>

#include <catch2/catch.hpp>
#include <cmath>
#include <limits>
#include <random>

#include "aerolite/deviation.h"
#include "aerolite/landing_truth.h"
#include "nn/tensor.h"
#include "aerolite/postprocess.h"
#include "aerolite/warning_metrics.h"

using namespace aerolite;
using Case = Decision::Case;

namespace {

ObservedObject obj(int cls, float x1, float y1, float x2, float y2, float score = 0.9f, std::vector<Point2> poly = {}) {
  ObservedObject o;
  o.cls = cls;
  o.score = score;
  o.box[0] = x1;
  o.box[1] = y1;
  o.box[2] = x2;
  o.box[3] = y2;
  o.mask_polygon = std::move(poly);
  return o;
}
// Box of width w, height h centered at (cx, cy).
ObservedObject centered(int cls, float cx, float cy, float w, float h, float score = 0.9f) {
  return obj(cls, cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2, score);
}
FrameObservation frame(std::vector<ObservedObject> objects) {
  FrameObservation f;
  f.width = 640;
  f.height = 640;
  f.objects = std::move(objects);
  return f;
}
// Rectangle centered at (cx, cy), long axis along u = (0.6, 0.8): corners are exact in float when
// the half sides are multiples of 5.
std::vector<Point2> rect345(float cx, float cy, float half_len, float half_wid) {
  const float ux = 0.6f * half_len, uy = 0.8f * half_len, vx = -0.8f * half_wid, vy = 0.6f * half_wid;
  return {{cx + ux + vx, cy + uy + vy}, {cx - ux + vx, cy - uy + vy}, {cx - ux - vx, cy - uy - vy}, {cx + ux - vx, cy + uy - vy}};
}
ObservedObject with_poly(int cls, std::vector<Point2> poly, float score = 0.9f) {
  float x1 = 1e9f, y1 = 1e9f, x2 = -1e9f, y2 = -1e9f;
  for (auto& p : poly) {
    x1 = std::min(x1, p[0]);
    y1 = std::min(y1, p[1]);
    x2 = std::max(x2, p[0]);
    y2 = std::max(y2, p[1]);
  }
  return obj(cls, x1, y1, x2, y2, score, std::move(poly));
}

// O(n^2) reference: the best rectangle over every hull edge direction (one side of the optimum
// lies on a hull edge), projecting every point.
double brute_min_area(const std::vector<Point2>& pts) {
  const auto h = convex_hull(pts);
  double best = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < h.size(); ++i) {
    const auto& a = h[i];
    const auto& b = h[(i + 1) % h.size()];
    const double ex = double(b[0]) - a[0], ey = double(b[1]) - a[1], l = std::hypot(ex, ey);
    const double ux = ex / l, uy = ey / l;
    double lo_u = 1e18, hi_u = -1e18, lo_v = 1e18, hi_v = -1e18;
    for (const auto& p : pts) {
      const double U = p[0] * ux + p[1] * uy, V = -p[0] * uy + p[1] * ux;
      lo_u = std::min(lo_u, U), hi_u = std::max(hi_u, U), lo_v = std::min(lo_v, V), hi_v = std::max(hi_v, V);
    }
    best = std::min(best, (hi_u - lo_u) * (hi_v - lo_v));
  }
  return best;
}

FrameRecord rec(double t, int stage, bool gt, FramePrediction p, bool alert = false) {
  FrameRecord r;
  r.time_s = t;
  r.stage = stage;
  r.gt_deviating = gt;
  r.predicted = p;
  r.alert_fired = alert;
  return r;
}
constexpr FramePrediction N = FramePrediction::NotDeviating, D = FramePrediction::Deviating,
                          S = FramePrediction::Skipped;

}  // namespace

// ---------------------------------------------------------------------------------------------
// Geometry

TEST_CASE("convex hull: monotone chain drops interior - duplicate and collinear points", "[deviation][geometry]") {
  const std::vector<Point2> pts{{0, 0}, {2, 0}, {4, 0}, {4, 4}, {0, 4}, {1, 1}, {2, 2}, {4, 4}, {0, 2}};
  const auto h = convex_hull(pts);
  REQUIRE(h.size() == 4);
  CHECK(h[0] == Point2{0, 0});
  CHECK(h[1] == Point2{4, 0});
  CHECK(h[2] == Point2{4, 4});
  CHECK(h[3] == Point2{0, 4});
  CHECK(convex_hull({{1, 1}, {3, 3}, {2, 2}}).size() == 2);  // collinear -> the two ends
}

TEST_CASE("min-area rectangle of a rotated 2:1 rectangle has its true length", "[deviation][geometry]") {
  // Exact corners (3-4-5 rotation): length 100, width 50.
  const RotatedRect r = min_area_rect(rect345(320, 320, 50, 25));
  CHECK(std::fabs(r.longer() - 100.0) <= 1e-6);
  CHECK(std::fabs(r.shorter() - 50.0) <= 1e-6);
  CHECK(r.cx == Approx(320).margin(1e-6));
  CHECK(r.cy == Approx(320).margin(1e-6));
  // The longer side points along (0.6, 0.8) (either sense).
  const double along = r.w > r.h ? r.angle : r.angle + M_PI / 2;
  CHECK(std::fabs(std::sin(along - std::atan2(0.8, 0.6))) <= 1e-9);
  // A generic angle (30 degrees) with float-rounded corners, plus interior points.
  std::vector<Point2> p;
  const double c = std::cos(M_PI / 6), s = std::sin(M_PI / 6);
  for (double U : {-60.0, 60.0})
    for (double V : {-30.0, 30.0}) p.push_back({float(200 + U * c - V * s), float(150 + U * s + V * c)});
  p.push_back({200, 150});
  p.push_back({210, 160});
  const RotatedRect q = min_area_rect(p);
  CHECK(q.longer() == Approx(120).margin(1e-4));
  CHECK(q.shorter() == Approx(60).margin(1e-4));
}

TEST_CASE("rotating calipers equal the brute-force minimum on random point sets", "[deviation][geometry]") {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> U(0, 640);
  for (int trial = 0; trial < 200; ++trial) {
    std::vector<Point2> pts(3 + trial % 40);
    for (auto& q : pts) q = {U(rng), U(rng)};
    const RotatedRect r = min_area_rect(pts);
    const double ref = brute_min_area(pts);
    INFO("trial " << trial);
    CHECK(r.area() == Approx(ref).epsilon(1e-9).margin(1e-6));
    // Every point lies inside the returned rectangle (checked in its own frame).
    const double ux = std::cos(r.angle), uy = std::sin(r.angle);
    for (const auto& q : pts) {
      const double du = (q[0] - r.cx) * ux + (q[1] - r.cy) * uy, dv = -(q[0] - r.cx) * uy + (q[1] - r.cy) * ux;
      CHECK(std::fabs(du) <= r.w / 2 + 1e-3);
      CHECK(std::fabs(dv) <= r.h / 2 + 1e-3);
    }
  }
  // Degenerate inputs.
  CHECK(min_area_rect({}).area() == 0);
  CHECK(min_area_rect({{3, 4}}).cx == 3);
  const RotatedRect seg = min_area_rect({{0, 0}, {3, 4}, {6, 8}});
  CHECK(seg.w == Approx(10));
  CHECK(seg.h == 0);
}

TEST_CASE("point in polygon: non-convex polygons - boundary counts as inside", "[deviation][geometry]") {
  const std::vector<Point2> L{{200, 200}, {440, 200}, {440, 260}, {260, 260}, {260, 440}, {200, 440}};
  CHECK(point_in_polygon(L, 220, 400));
  CHECK(point_in_polygon(L, 400, 220));
  CHECK_FALSE(point_in_polygon(L, 320, 320));  // the notch
  CHECK(point_in_polygon(L, 440, 230));        // on an edge
  CHECK(point_in_polygon(L, 200, 200));        // on a vertex
  CHECK_FALSE(point_in_polygon(L, 441, 230));
  CHECK_FALSE(point_in_polygon({{0, 0}, {1, 1}}, 0, 0));
}

TEST_CASE("mask outline: pixel squares of the mask inside the window", "[deviation][geometry]") {
  const int W = 64, H = 48;
  std::vector<float> m(W * H, 0.f);
  for (int y = 10; y < 20; ++y)
    for (int x = 5; x < 25; ++x) m[y * W + x] = 0.9f;
  m[30 * W + 40] = 0.9f;  // noise outside the window
  m[9 * W + 5] = 0.5f;    // exactly at the threshold: not in the mask
  const auto o = mask_outline(m.data(), W, H, 0.5f, 0, 0, 30, 25);
  // Exactly the block's outer pixel corners: x 5..25, y 10..20.
  CHECK(o == std::vector<Point2>{{5, 10}, {25, 10}, {25, 20}, {5, 20}});
  const RotatedRect r = min_area_rect(o);
  CHECK(r.longer() == Approx(20).margin(1e-9));
  CHECK(r.shorter() == Approx(10).margin(1e-9));
  CHECK(r.cx == Approx(15));
  CHECK(r.cy == Approx(15));
  CHECK(mask_outline(m.data(), W, H, 0.5f, 30, 0, 64, 25).empty());
  CHECK(min_area_rect(mask_outline(m.data(), W, H, 0.5f, 0, 0, W, H)).area() > 20 * 10 + 1);  // noise included
}

TEST_CASE("rasterised rotated nest mask: min-area rect recovers its size within a pixel", "[deviation][geometry]") {
  const int W = 640, H = 640;
  std::vector<float> m(W * H, 0.f);
  // Rectangle 200 x 100 centered at (320, 320), long axis along (0.6, 0.8); pixel centers inside.
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const double dx = x + 0.5 - 320, dy = y + 0.5 - 320;
      if (std::fabs(dx * 0.6 + dy * 0.8) <= 100 && std::fabs(-dx * 0.8 + dy * 0.6) <= 50) m[y * W + x] = 1.f;
    }
  const RotatedRect r = min_area_rect(mask_outline(m.data(), W, H, 0.5f, 0, 0, W, H));
  CHECK(std::fabs(r.longer() - 200) < 1.5);
  CHECK(std::fabs(r.shorter() - 100) < 1.5);
  const double along = r.w > r.h ? r.angle : r.angle + M_PI / 2;
  CHECK(std::fabs(std::sin(along - std::atan2(0.8, 0.6))) < 0.01);
}

// ---------------------------------------------------------------------------------------------
// Decision: houses only

TEST_CASE("houses only - polygon variant: inside a house mask vs inside its box only", "[deviation]") {
  DeviationConfig cfg;
  // Triangle with x + y <= 700 contains (320, 320).
  Decision in = decide(frame({with_poly(kClassHouse, {{200, 200}, {500, 200}, {200, 500}})}), cfg);
  CHECK(in.rule == Case::HousesOnly);
  CHECK(in.center_in_house);
  CHECK_FALSE(in.deviating);
  // Triangle with x + y <= 600: its box (200..400) contains the center, the mask does not.
  Decision out = decide(frame({with_poly(kClassHouse, {{200, 200}, {400, 200}, {200, 400}})}), cfg);
  CHECK(out.rule == Case::HousesOnly);
  CHECK_FALSE(out.center_in_house);
  CHECK(out.deviating);
  // Non-convex house: the center in the notch of an L is outside.
  Decision notch = decide(
      frame({with_poly(kClassHouse, {{200, 200}, {440, 200}, {440, 260}, {260, 260}, {260, 440}, {200, 440}})}), cfg);
  CHECK(notch.deviating);
}

TEST_CASE("houses only - box variant: any house containing the center counts", "[deviation]") {
  DeviationConfig cfg;
  Decision in = decide(frame({obj(kClassHouse, 300, 300, 400, 400)}), cfg);
  CHECK(in.rule == Case::HousesOnly);
  CHECK_FALSE(in.deviating);
  CHECK(in.target[0] == 350);
  CHECK(in.d == Approx(std::hypot(30, 30)));
  Decision edge = decide(frame({obj(kClassHouse, 320, 100, 600, 320)}), cfg);  // center on the corner
  CHECK_FALSE(edge.deviating);
  Decision out = decide(frame({obj(kClassHouse, 330, 0, 640, 640)}), cfg);
  CHECK(out.deviating);
  CHECK_FALSE(out.center_in_house);
  // The best-scoring house misses the center, a second one contains it.
  Decision two = decide(frame({obj(kClassHouse, 0, 0, 100, 100, 0.95f), obj(kClassHouse, 250, 250, 350, 350, 0.5f)}), cfg);
  CHECK_FALSE(two.deviating);
  CHECK(two.house == 1);
}

// ---------------------------------------------------------------------------------------------
// Decision: nest and QR code

TEST_CASE("nest only: centered - offset by 0.4 l - 0.5 l (boundary) and 0.6 l", "[deviation]") {
  DeviationConfig cfg;  // delta 0.5
  Decision c = decide(frame({centered(kClassNest, 320, 320, 100, 50)}), cfg);
  CHECK(c.rule == Case::NestOrQr);
  CHECK_FALSE(c.deviating);
  CHECK(c.d == 0);
  CHECK(c.l == 100);
  CHECK(c.ratio == 0);
  Decision a = decide(frame({centered(kClassNest, 360, 320, 100, 50)}), cfg);
  CHECK(a.d == Approx(40));
  CHECK(a.ratio == Approx(0.4));
  CHECK_FALSE(a.deviating);
  Decision b = decide(frame({centered(kClassNest, 320, 370, 50, 100)}), cfg);  // longer side is vertical
  CHECK(b.l == 100);
  CHECK(b.ratio == 0.5);
  CHECK_FALSE(b.deviating);  // d / l > delta is strict
  Decision o = decide(frame({centered(kClassNest, 380, 320, 100, 50)}), cfg);
  CHECK(o.d == Approx(60));
  CHECK(o.l == 100);
  CHECK(o.ratio == Approx(0.6));
  CHECK(o.deviating);
  CHECK(o.target[0] == 380);
  CHECK(o.target[1] == 320);
}

TEST_CASE("nest length comes from the mask's min-area rectangle - not the box", "[deviation]") {
  DeviationConfig cfg;
  // Rotated nest, length 100 (box 110 wide), centered at (375, 320): d = 55.
  ObservedObject nest = with_poly(kClassNest, rect345(375, 320, 50, 25));
  CHECK(nest.box[2] - nest.box[0] == 100);
  CHECK(nest.box[3] - nest.box[1] == 110);
  Decision m = decide(frame({nest}), cfg);
  CHECK(m.l == Approx(100).margin(1e-6));
  CHECK(m.ratio == Approx(0.55));
  CHECK(m.deviating);
  nest.mask_polygon.clear();  // boxes only: l = longer box side = 110 -> ratio 0.5, not deviating
  Decision b = decide(frame({nest}), cfg);
  CHECK(b.l == 110);
  CHECK(b.ratio == Approx(0.5));
  CHECK_FALSE(b.deviating);
}

TEST_CASE("QR code inside the nest is the target (outcome differs from the nest center)", "[deviation]") {
  DeviationConfig cfg;
  cfg.delta = 0.3;
  // Nest centered on the vision center (ratio 0), QR code inside it at (400, 320): ratio 80/200.
  Decision q = decide(frame({centered(kClassNest, 320, 320, 200, 100), centered(kClassQr, 400, 320, 20, 20)}), cfg);
  CHECK(q.qr_in_nest);
  CHECK(q.qr == 1);
  CHECK(q.target[0] == 400);
  CHECK(q.target[1] == 320);
  CHECK(q.l == 200);
  CHECK(q.ratio == Approx(0.4));
  CHECK(q.deviating);
  // And the other way round: the nest center is 80 px off, the QR code in it sits on the center.
  Decision r = decide(frame({centered(kClassNest, 400, 320, 200, 100), centered(kClassQr, 320, 320, 20, 20)}), cfg);
  CHECK(r.qr_in_nest);
  CHECK(r.d == 0);
  CHECK_FALSE(r.deviating);
}

TEST_CASE("QR code outside the nest: the nest center is the target", "[deviation]") {
  DeviationConfig cfg;
  cfg.delta = 0.3;
  Decision q = decide(frame({centered(kClassQr, 400, 320, 20, 20), centered(kClassNest, 320, 320, 100, 50)}), cfg);
  CHECK_FALSE(q.qr_in_nest);
  CHECK(q.nest == 1);
  CHECK(q.target[0] == 320);
  CHECK(q.d == 0);
  CHECK_FALSE(q.deviating);
  // QR center inside the nest box but outside the rotated nest mask: not "in the nest".
  DeviationConfig c0;
  ObservedObject nest = with_poly(kClassNest, rect345(320, 320, 50, 25));  // box 270..370 x 265..375
  Decision m = decide(frame({nest, centered(kClassQr, 365, 270, 6, 6)}), c0);
  CHECK_FALSE(m.qr_in_nest);
  CHECK(m.target[0] == 320);
  nest.mask_polygon.clear();
  Decision b = decide(frame({nest, centered(kClassQr, 365, 270, 6, 6)}), c0);
  CHECK(b.qr_in_nest);
  CHECK(b.target[0] == 365);
}

TEST_CASE("only a QR code: l = QR side * nest/QR ratio", "[deviation]") {
  DeviationConfig cfg;  // ratio 4
  Decision q = decide(frame({centered(kClassQr, 400, 320, 20, 20)}), cfg);
  CHECK(q.rule == Case::NestOrQr);
  CHECK(q.nest == -1);
  CHECK(q.l == 80);
  CHECK(q.d == 80);
  CHECK(q.ratio == 1.0);
  CHECK(q.deviating);
  cfg.nest_qr_ratio = 10;
  Decision r = decide(frame({centered(kClassQr, 400, 320, 20, 20)}), cfg);
  CHECK(r.l == 200);
  CHECK(r.ratio == Approx(0.4));
  CHECK_FALSE(r.deviating);
  // Rotated QR mask, side 20 (box 28): l = 80 from the mask.
  cfg.nest_qr_ratio = 4;
  Decision p = decide(frame({with_poly(kClassQr, rect345(400, 320, 10, 10))}), cfg);
  CHECK(p.l == Approx(80).margin(1e-5));
}

TEST_CASE("nothing recognised: deviating", "[deviation]") {
  DeviationConfig cfg;
  Decision n = decide(frame({}), cfg);
  CHECK(n.rule == Case::Nothing);
  CHECK(n.deviating);
  Decision u = decide(frame({centered(7, 320, 320, 50, 50)}), cfg);  // unknown class: ignored
  CHECK(u.rule == Case::Nothing);
  CHECK(u.deviating);
}

TEST_CASE("low-score objects are ignored - the best-scoring nest is used", "[deviation]") {
  DeviationConfig cfg;  // min_score 0.25
  // A far-off nest below the threshold does not trigger rule 1: the house rule decides.
  Decision h = decide(frame({centered(kClassNest, 600, 600, 50, 50, 0.2f), obj(kClassHouse, 200, 200, 440, 440, 0.9f)}), cfg);
  CHECK(h.rule == Case::HousesOnly);
  CHECK_FALSE(h.deviating);
  Decision e = decide(frame({centered(kClassNest, 600, 600, 50, 50, 0.25f), obj(kClassHouse, 200, 200, 440, 440, 0.9f)}), cfg);
  CHECK(e.rule == Case::NestOrQr);  // >= min_score counts
  CHECK(e.deviating);
  Decision z = decide(frame({centered(kClassHouse, 320, 320, 50, 50, 0.1f)}), cfg);
  CHECK(z.rule == Case::Nothing);
  // Two nests: the higher score (offset) wins over the centered one.
  Decision t = decide(frame({centered(kClassNest, 320, 320, 100, 50, 0.5f), centered(kClassNest, 400, 320, 100, 50, 0.8f)}), cfg);
  CHECK(t.nest == 1);
  CHECK(t.ratio == Approx(0.8));
  CHECK(t.deviating);
}

TEST_CASE("observations from detections + class masks: mask cropped to the box", "[deviation]") {
  const int W = 640, H = 640;
  std::vector<float> probs(3 * W * H, 0.f);
  float* nest = probs.data();
  // Nest mask: 100 x 50 block at x 330..429, y 295..344, plus noise of the same class outside the box.
  for (int y = 295; y < 345; ++y)
    for (int x = 330; x < 430; ++x) nest[y * W + x] = 0.8f;
  for (int y = 295; y < 345; ++y) nest[y * W + 600] = 0.8f;
  // A QR mask somewhere else (another class: ignored for the nest).
  for (int y = 0; y < 10; ++y)
    for (int x = 0; x < 10; ++x) probs[W * H + y * W + x] = 0.9f;
  std::vector<Detection> dets{{325.2f, 290.7f, 435.f, 350.f, 0.9f, kClassNest, 0}};
  FrameObservation o = observe_predictions(dets, W, H, probs.data());
  REQUIRE(o.objects.size() == 1);
  const RotatedRect r = min_area_rect(o.objects[0].mask_polygon);
  CHECK(r.longer() == Approx(100));  // the noise column at x = 600 is cropped away
  CHECK(r.shorter() == Approx(50));
  Decision d = decide(o, DeviationConfig{});
  CHECK(d.l == Approx(100));
  CHECK(d.target[0] == Approx(380.1f));  // box center
  CHECK(d.ratio == Approx(std::hypot(60.1, 0.35) / 100).epsilon(1e-5));
  CHECK(d.deviating);
  // Without masks: box only.
  FrameObservation b = observe_predictions(dets, W, H);
  CHECK(b.objects[0].mask_polygon.empty());
  CHECK(decide(b, DeviationConfig{}).l == Approx(435.f - 325.2f));
}

TEST_CASE("observations from ground truth: polygons (with crop offset) and boxes", "[deviation]") {
  // A 1280x720 frame center-cropped to 640x640: crop origin (320, 40).
  GtInstance nest;
  nest.cls = kClassNest;
  nest.box[0] = 640 - 50 + 320;
  nest.box[1] = 320 - 50 + 40;
  nest.box[2] = 640 + 50 + 320;
  nest.box[3] = 320 + 50 + 40;
  std::vector<float> poly;
  for (const auto& p : rect345(640, 320, 50, 25)) {
    poly.push_back(p[0] + 320);
    poly.push_back(p[1] + 40);
  }
  nest.polygons = {poly};
  FrameObservation o = observe_ground_truth({nest}, 640, 640, 320, 40);
  REQUIRE(o.objects.size() == 1);
  CHECK(o.objects[0].score == 1.f);
  CHECK(o.objects[0].box[0] == 590);
  CHECK(o.objects[0].mask_polygon.size() == 4);
  CHECK(point_in_polygon(o.objects[0].mask_polygon, 640, 320));  // polygon moved by the crop offset too
  CHECK(min_area_rect(o.objects[0].mask_polygon).cx == Approx(640));
  Decision d = decide(o, DeviationConfig{});
  CHECK(d.l == Approx(100).margin(1e-6));  // from the polygon (the box is 100 x 100)
  CHECK(d.target[0] == 640);
  CHECK(d.ratio == Approx(3.2));
  CHECK(d.deviating);
  GtInstance house;
  house.cls = kClassHouse;
  house.box[0] = 300;
  house.box[1] = 300;
  house.box[2] = 340;
  house.box[3] = 340;
  CHECK_FALSE(decide(observe_ground_truth({house}, 640, 640), DeviationConfig{}).deviating);
}

// ---------------------------------------------------------------------------------------------
// Alert confirmation

TEST_CASE("alert confirmer: fires after N consecutive deviating decisions - re-arms after N clean ones", "[deviation]") {
  AlertConfirmer c(3);
  const std::vector<int> in{1, 1, 0, 1, 1, 1, 1, 1, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1};
  const std::vector<int> fire{0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0};
  const std::vector<int> active{0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 1, 1};
  for (size_t i = 0; i < in.size(); ++i) {
    INFO("step " << i);
    CHECK(c.update(in[i]) == bool(fire[i]));
    CHECK(c.alert_active() == bool(active[i]));
  }
  c.reset();
  CHECK_FALSE(c.alert_active());
  CHECK_FALSE(c.update(true));
  AlertConfirmer one(1);
  CHECK(one.update(true));
  CHECK_FALSE(one.update(true));
  CHECK_FALSE(one.update(false));
  CHECK(one.update(true));
  CHECK_THROWS_AS(AlertConfirmer(0), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Real-time protocol

TEST_CASE("real-time protocol: 10 fps - 250 ms latency", "[deviation][realtime]") {
  // Inference 0 on frame 0 at 0.00 s -> free at 0.25 (frames 1, 2 arrived meanwhile); inference 1
  // starts at 0.25 on the latest one, frame 2 -> 0.50; frame 5 (t = 0.5) -> 0.75; frame 7 -> 1.00;
  // frame 10 -> 1.25; frame 12 -> 1.50; frame 14 -> 1.75.
  const RealtimeSchedule s = realtime_schedule(frame_times(15, 10.0), 250.0);
  CHECK(s.processed == std::vector<int>{0, 2, 5, 7, 10, 12, 14});
  const std::vector<double> start{0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5};
  REQUIRE(s.start_s.size() == start.size());
  for (size_t i = 0; i < start.size(); ++i) {
    CHECK(s.start_s[i] == Approx(start[i]));
    CHECK(s.done_s[i] == Approx(start[i] + 0.25));
  }
  CHECK(s.in_force == std::vector<int>{0, 0, 2, 2, 2, 5, 5, 7, 7, 7, 10, 10, 12, 12, 14});
  CHECK(s.in_force_latency == std::vector<int>{-1, -1, -1, 0, 0, 2, 2, 2, 5, 5, 7, 7, 7, 10, 10});

  // Faster than the frame rate: every frame; exactly two frame periods: every other frame.
  CHECK(realtime_schedule(frame_times(5, 10.0), 50.0).processed == std::vector<int>{0, 1, 2, 3, 4});
  CHECK(realtime_schedule(frame_times(7, 10.0), 200.0).processed == std::vector<int>{0, 2, 4, 6});
  // Per-inference latency: 50, 350, 50, ... ms. 0 -> 0.05; 1 (0.1) -> 0.45; 4 (0.4) -> 0.45 + 0.05
  // = 0.5 -> frame 5 -> 0.85 -> frame 8 -> 0.9 -> frame 9.
  const RealtimeSchedule v =
      realtime_schedule(frame_times(10, 10.0), [](int i, int) { return i % 2 == 0 ? 50.0 : 350.0; });
  CHECK(v.processed == std::vector<int>{0, 1, 4, 5, 8, 9});
  CHECK(v.start_s[2] == Approx(0.45));
  CHECK_THROWS(realtime_schedule({0.0, 0.2, 0.1}, 10.0));
}

TEST_CASE("real-time protocol drives the confirmer and the per-frame predictions", "[deviation][realtime]") {
  const RealtimeSchedule s = realtime_schedule(frame_times(15, 10.0), 250.0);
  LandingRecord L;
  L.name = "rt";
  L.onset_s = 0.5;
  for (int j = 0; j < 15; ++j) L.frames.push_back(rec(j / 10.0, 1 + j / 3, j >= 5, S));
  std::vector<int> seen;
  apply_realtime(s, [&](int k) { seen.push_back(k); return k >= 5; }, 2, L.frames);
  CHECK(seen == s.processed);  // the model only sees processed frames
  // Decisions N (0), N (2), D (5), D (7): the second consecutive D fires, on frame 7.
  for (int j = 0; j < 15; ++j) CHECK(L.frames[j].alert_fired == (j == 7));
  CHECK(L.frames[1].predicted == S);
  CHECK(L.frames[5].predicted == D);
  WarningMetrics m = compute_warning_metrics({L});
  CHECK(m.overall.acc() == 1.0);
  CHECK(m.awd_s == Approx(0.2));

  // Results in force only once the inference has finished: frames 0-2 have no decision, 5-7 are
  // still "not deviating" (results of frames 2, 2, 2), the alert of frame 7 comes out at 1.0 s (frame 10).
  apply_realtime(s, [](int k) { return k >= 5; }, 2, L.frames, ResultTiming::AtCompletion);
  for (int j = 0; j < 15; ++j) CHECK(L.frames[j].alert_fired == (j == 10));
  m = compute_warning_metrics({L});
  CHECK(m.frames_without_decision == 3);
  CHECK(m.overall.frames() == 12);
  CHECK(m.overall.fn == 3);
  CHECK(m.overall.tp == 7);
  CHECK(m.overall.tn == 2);
  CHECK(m.awd_s == Approx(0.5));
}

// ---------------------------------------------------------------------------------------------
// Metrics

TEST_CASE("AWD - ACC and FPR on three hand-made landings - overall and per stage", "[deviation][metrics]") {
  // A: 1 fps, stages P1 P1 P2 P2 P3 P3 P4 P4 P5 P5, onset 4 s; predicted deviating from 5 s, alert
  //    at 6 s (delay 2 s, onset stage P3).
  // B: no deviation; false positives at 1 s and 8 s, each inherited by the next (skipped) frame;
  //    an alert at 9 s (false-alarm landing).
  // C: 2 fps, stages - P1 P2 P2 P3 P3, onset 1.2 s (gt from 1.5 s); frame 0 skipped (no decision),
  //    alert at 1.0 s (early: delay -0.2 s, onset stage P2), frame 3 skipped inherits D.
  const int st[10] = {1, 1, 2, 2, 3, 3, 4, 4, 5, 5};
  LandingRecord A{"A", 4.0, {}}, B{"B", std::nullopt, {}}, C{"C", 1.2, {}};
  const FramePrediction pa[10] = {N, N, N, N, N, D, D, D, D, D};
  const FramePrediction pb[10] = {N, D, S, N, N, N, N, N, D, S};
  for (int j = 0; j < 10; ++j) {
    A.frames.push_back(rec(j, st[j], j >= 4, pa[j], j == 6));
    B.frames.push_back(rec(j, st[j], false, pb[j], j == 9));
  }
  const int sc[6] = {0, 1, 2, 2, 3, 3};
  const FramePrediction pc[6] = {S, N, D, S, D, N};
  for (int j = 0; j < 6; ++j) C.frames.push_back(rec(0.5 * j, sc[j], 0.5 * j >= 1.2, pc[j], j == 2));

  const WarningMetrics m = compute_warning_metrics({A, B, C});
  CHECK(m.landings == 3);
  CHECK(m.with_onset == 2);
  CHECK(m.detected == 2);
  CHECK(m.missed == 0);
  CHECK(m.early == 1);
  CHECK(m.false_alarm_landings == 1);
  CHECK(m.awd_s == Approx((2.0 + 0.2) / 2));
  CHECK(m.mean_delay_s == Approx((2.0 - 0.2) / 2));
  CHECK(m.per_landing[0].onset_stage == 3);
  CHECK(m.per_landing[2].onset_stage == 2);
  CHECK(*m.per_landing[2].delay_s == Approx(-0.2));
  CHECK(m.stage_awd_s[3] == Approx(2.0));
  CHECK(m.stage_awd_s[2] == Approx(0.2));
  CHECK(std::isnan(m.stage_awd_s[1]));
  CHECK(m.frames_without_decision == 1);

  // Overall: TP 7, FP 5, TN 11, FN 2.
  CHECK(m.overall.tp == 7);
  CHECK(m.overall.fp == 5);
  CHECK(m.overall.tn == 11);
  CHECK(m.overall.fn == 2);
  CHECK(m.overall.acc() == Approx(18.0 / 25));
  CHECK(m.overall.fpr() == Approx(5.0 / 16));
  // Per stage {tp, fp, tn, fn}.
  const int64_t expect[6][4] = {{0, 0, 0, 0}, {0, 1, 4, 0}, {1, 2, 3, 0}, {2, 0, 2, 2}, {2, 0, 2, 0}, {2, 2, 0, 0}};
  for (int s = 0; s <= 5; ++s) {
    INFO("stage " << s);
    CHECK(m.stage[s].tp == expect[s][0]);
    CHECK(m.stage[s].fp == expect[s][1]);
    CHECK(m.stage[s].tn == expect[s][2]);
    CHECK(m.stage[s].fn == expect[s][3]);
  }
  CHECK(m.stage[1].acc() == Approx(0.8));
  CHECK(m.stage[1].fpr() == Approx(0.2));
  CHECK(m.stage[2].acc() == Approx(4.0 / 6));
  CHECK(m.stage[2].fpr() == Approx(0.4));
  CHECK(m.stage[3].fpr() == 0);
  CHECK(m.stage[4].acc() == 1);
  CHECK(m.stage[5].acc() == 0.5);
  CHECK(m.stage[5].fpr() == 1);

  const std::string md = warning_metrics_markdown(m);
  INFO(md);
  CHECK(md.find("| overall | 1.10 | 2 | 72.0 |") != std::string::npos);
  CHECK(md.find("| P1 start descent | n/a | 0 | 80.0 | 20.0 | 5 |") != std::string::npos);
  CHECK(md.find("| P3 approaching the nest | 2.00 | 1 | 66.7 | 0.0 | 6 |") != std::string::npos);
  CHECK(md.find("| C | 1.20 | P2 | 1.00 | -0.20 | 1 | detected |") != std::string::npos);

  const auto j = nlohmann::json::parse(warning_metrics_json(m));
  CHECK(j["awd_s"].get<double>() == Approx(1.1));
  CHECK(j["overall"]["fp"] == 5);
  CHECK(j["overall"]["fpr"].get<double>() == Approx(0.3125));
  CHECK(j["stages"][4]["fpr"].get<double>() == 1.0);
  CHECK(j["stages"][0]["awd_s"].is_null());
  CHECK(j["landings"]["false_alarm"] == 1);
  CHECK(j["per_landing"][1]["outcome"] == "false alarm");
}

TEST_CASE("missed and quiet landings - no AWD without an alerted onset - bad input", "[deviation][metrics]") {
  LandingRecord M{"missed", 1.0, {rec(0, 1, false, N), rec(1, 1, true, N), rec(2, 2, true, N)}};
  LandingRecord Q{"quiet", std::nullopt, {rec(0, 1, false, N), rec(1, 1, false, N)}};
  const WarningMetrics m = compute_warning_metrics({M, Q});
  CHECK(m.missed == 1);
  CHECK(m.quiet_landings == 1);
  CHECK(m.detected == 0);
  CHECK(std::isnan(m.awd_s));
  CHECK(m.overall.fn == 2);
  CHECK(m.overall.fpr() == 0);
  CHECK(std::isnan(m.stage[3].acc()));
  CHECK(nlohmann::json::parse(warning_metrics_json(m))["awd_s"].is_null());
  CHECK(warning_metrics_markdown(m).find("| overall | n/a | 0 |") != std::string::npos);
  LandingRecord bad{"bad", std::nullopt, {rec(1, 1, false, N), rec(0, 1, false, N)}};
  CHECK_THROWS_AS(compute_warning_metrics({bad}), std::invalid_argument);
  LandingRecord stage{"stage", std::nullopt, {rec(0, 6, false, N)}};
  CHECK_THROWS_AS(compute_warning_metrics({stage}), std::invalid_argument);
}

TEST_CASE("landing truth: the reader of aerolite-synth's landing_NNN.json", "[deviation][landing_truth]") {
  using Catch::Contains;
  const std::vector<std::string> names = {"nest", "qrcode", "house"};
  const std::string text = R"({"width": 960, "height": 720, "fps": 25, "deviating": true, "deviation_time": 0.04,
    "camera": {"fx": 1}, "frames": [
      {"t": 0, "stage": "P1", "deviating": false, "instances": [
        {"class": "nest", "bbox": [10, 20, 30, 40], "polygon": [10, 20, 40, 20, 40, 60]},
        {"class": "house", "bbox": [0, 0, 5, 5], "polygon": [[0, 0], [5, 0], [5, 5]]}]},
      {"t": 0.04, "stage": "P5", "deviating": true, "instances": []}]})";
  const LandingTruth lt = parse_landing_truth(text, "l.json", names);
  CHECK(lt.width == 960);
  CHECK(lt.height == 720);
  CHECK(lt.fps == 25);
  REQUIRE(lt.deviation_time);
  CHECK(*lt.deviation_time == Approx(0.04));
  REQUIRE(lt.frames.size() == 2);
  CHECK(lt.frames[1].stage == 5);
  CHECK(lt.frames[1].deviating);
  REQUIRE(lt.frames[0].instances.size() == 2);
  const GtInstance& n = lt.frames[0].instances[0];
  CHECK(n.cls == 0);
  CHECK(n.box[2] == 40);
  CHECK(n.box[3] == 60);
  REQUIRE(n.polygons.size() == 1);
  CHECK(n.polygons[0].size() == 6);
  CHECK(lt.frames[0].instances[1].cls == 2);
  CHECK(lt.frames[0].instances[1].polygons[0] == std::vector<float>{0, 0, 5, 0, 5, 5});

  // Each error names the source and where: the key, the frame and the instance.
  auto err = [&](const std::string& t) {
    try {
      parse_landing_truth(t, "l.json", names);
    } catch (const nn::Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const std::string head = R"({"width": 8, "height": 8, "frames": [)";
  CHECK_THAT(err("{"), Contains("l.json: not valid JSON"));
  CHECK_THAT(err("[]"), Contains("must be a JSON object"));
  CHECK_THAT(err(R"({"width": 0, "height": 8, "frames": []})"), Contains("l.json: key \"width\""));
  CHECK_THAT(err(R"({"width": 8, "height": 8, "deviating": true, "frames": []})"), Contains("no \"deviation_time\""));
  CHECK_THAT(err(head + R"({"t": 0, "stage": "P6", "deviating": false, "instances": []}]})"),
             Contains("l.json frame 0 \"stage\""));
  CHECK_THAT(err(head + R"({"t": 0, "stage": "P1", "deviating": 1, "instances": []}]})"), Contains("\"deviating\""));
  CHECK_THAT(err(head + R"({"t": 0, "stage": "P1", "deviating": false, "instances": [{"class": "tree", "bbox": [0,0,1,1]}]}]})"),
             Contains("frame 0 instance 0 \"class\": unknown class \"tree\""));
  CHECK_THAT(err(head + R"({"t": 0, "stage": "P1", "deviating": false, "instances": [{"class": "nest", "bbox": [0,0,1]}]}]})"),
             Contains("\"bbox\""));
  CHECK_THAT(err(head + R"({"t": 0, "stage": "P1", "deviating": false, "instances": [{"class": "nest", "bbox": [0,0,1,1], "polygon": [1, 2, 3]}]}]})"),
             Contains("odd number of coordinates"));
  CHECK_THAT(err(head + R"({"t": 0, "stage": "P1", "deviating": false, "instances": [{"class": "nest", "bbox": [0,0,1,1], "polygon": [[1, 2, 3]]}]}]})"),
             Contains("a point must be [x, y]"));
}
