// Landing deviation decision (SPEC section 4) and the geometry it needs. See deviation.h.
#include "aerolite/deviation.h"

#include <algorithm>
#include <cstdarg>
#include <cmath>
#include <cstdio>
#include <limits>
#include <stdexcept>

#include "aerolite/postprocess.h"

namespace aerolite {

namespace {

struct P {
  double x, y;
};
inline double cross(const P& o, const P& a, const P& b) { return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x); }
inline Point2 to_f(double x, double y) { return {static_cast<float>(x), static_cast<float>(y)}; }

}  // namespace

std::vector<Point2> convex_hull(std::vector<Point2> pts) {
  std::sort(pts.begin(), pts.end(), [](const Point2& a, const Point2& b) { return a[0] < b[0] || (a[0] == b[0] && a[1] < b[1]); });
  pts.erase(std::unique(pts.begin(), pts.end()), pts.end());
  const size_t n = pts.size();
  if (n < 3) return pts;
  std::vector<P> p(n);
  for (size_t i = 0; i < n; ++i) p[i] = {pts[i][0], pts[i][1]};
  std::vector<size_t> h(2 * n);
  size_t k = 0;
  for (size_t i = 0; i < n; ++i) {  // lower chain
    while (k >= 2 && cross(p[h[k - 2]], p[h[k - 1]], p[i]) <= 0) --k;
    h[k++] = i;
  }
  for (size_t i = n - 1, t = k + 1; i-- > 0;) {  // upper chain
    while (k >= t && cross(p[h[k - 2]], p[h[k - 1]], p[i]) <= 0) --k;
    h[k++] = i;
  }
  // k - 1 vertices (the first one is repeated at the end). All points collinear: the chain
  // collapses to the two extreme points.
  std::vector<Point2> out;
  out.reserve(k - 1);
  for (size_t i = 0; i + 1 < k; ++i) out.push_back(pts[h[i]]);
  return out;
}

RotatedRect min_area_rect(const std::vector<Point2>& pts) {
  RotatedRect r;
  const std::vector<Point2> hull = convex_hull(pts);
  const int n = static_cast<int>(hull.size());
  if (n == 0) return r;
  if (n == 1) {
    r.cx = hull[0][0];
    r.cy = hull[0][1];
    r.corners = {hull[0], hull[0], hull[0], hull[0]};
    return r;
  }
  if (n == 2) {
    const double dx = double(hull[1][0]) - hull[0][0], dy = double(hull[1][1]) - hull[0][1];
    r.w = std::hypot(dx, dy);
    r.angle = std::atan2(dy, dx);
    r.cx = 0.5 * (double(hull[0][0]) + hull[1][0]);
    r.cy = 0.5 * (double(hull[0][1]) + hull[1][1]);
    r.corners = {hull[0], hull[1], hull[1], hull[0]};
    return r;
  }
  // Coordinates relative to the first vertex (less cancellation for large pixel values).
  const double ox = hull[0][0], oy = hull[0][1];
  std::vector<P> p(n);
  for (int i = 0; i < n; ++i) p[i] = {hull[i][0] - ox, hull[i][1] - oy};
  auto at = [&](long k) -> const P& { return p[static_cast<size_t>(k % n)]; };
  auto proj = [&](long k, double ux, double uy) { const P& q = at(k); return q.x * ux + q.y * uy; };

  // The hull is counter-clockwise (y up), so the interior lies to the left of each edge: normal
  // v = (-uy, ux). For edge i -> i+1 the caliper pointers are, in cyclic order after i:
  // a = max projection on u, b = max projection on v (farthest from the edge), c = min projection
  // on u. All three only move forward as i advances (unbounded counters, indices mod n).
  long a = 1, b = 1, c = 1;
  double best = std::numeric_limits<double>::infinity();
  double bu[2] = {1, 0}, bmin_u = 0, bmax_u = 0, bmin_v = 0, bmax_v = 0;
  for (long i = 0; i < n; ++i) {
    const P& p0 = at(i);
    const P& p1 = at(i + 1);
    const double ex = p1.x - p0.x, ey = p1.y - p0.y, len = std::hypot(ex, ey);
    const double ux = ex / len, uy = ey / len, vx = -uy, vy = ux;
    a = std::max(a, i + 1);
    for (int s = 0; s < n && proj(a + 1, ux, uy) >= proj(a, ux, uy); ++s) ++a;
    b = std::max(b, a);
    for (int s = 0; s < n && proj(b + 1, vx, vy) >= proj(b, vx, vy); ++s) ++b;
    c = std::max(c, b);
    for (int s = 0; s < n && proj(c + 1, ux, uy) <= proj(c, ux, uy); ++s) ++c;
    const double min_u = proj(c, ux, uy), max_u = proj(a, ux, uy);
    const double min_v = proj(i, vx, vy), max_v = proj(b, vx, vy);
    const double area = (max_u - min_u) * (max_v - min_v);
    if (area < best) {
      best = area;
      bu[0] = ux;
      bu[1] = uy;
      bmin_u = min_u;
      bmax_u = max_u;
      bmin_v = min_v;
      bmax_v = max_v;
    }
  }
  const double ux = bu[0], uy = bu[1], vx = -uy, vy = ux;
  auto pt = [&](double U, double V) { return to_f(ox + ux * U + vx * V, oy + uy * U + vy * V); };
  r.w = bmax_u - bmin_u;
  r.h = bmax_v - bmin_v;
  r.angle = std::atan2(uy, ux);
  const double mu = 0.5 * (bmin_u + bmax_u), mv = 0.5 * (bmin_v + bmax_v);
  r.cx = ox + ux * mu + vx * mv;
  r.cy = oy + uy * mu + vy * mv;
  r.corners = {pt(bmin_u, bmin_v), pt(bmax_u, bmin_v), pt(bmax_u, bmax_v), pt(bmin_u, bmax_v)};
  return r;
}

bool point_in_polygon(const std::vector<Point2>& poly, double x, double y) {
  const size_t n = poly.size();
  if (n < 3) return false;
  constexpr double kEps = 1e-9;
  bool inside = false;
  for (size_t i = 0, j = n - 1; i < n; j = i++) {
    const double xi = poly[i][0], yi = poly[i][1], xj = poly[j][0], yj = poly[j][1];
    // On the edge j -> i?
    const double ex = xi - xj, ey = yi - yj, l2 = ex * ex + ey * ey;
    double t = l2 > 0 ? ((x - xj) * ex + (y - yj) * ey) / l2 : 0.0;
    t = std::min(1.0, std::max(0.0, t));
    if (std::hypot(x - (xj + t * ex), y - (yj + t * ey)) <= kEps) return true;
    if ((yi > y) != (yj > y) && x < xj + (y - yj) * ex / ey) inside = !inside;
  }
  return inside;
}

std::vector<Point2> mask_outline(const float* prob, int width, int height, float threshold, int x0, int y0, int x1,
                                 int y1) {
  x0 = std::max(0, x0);
  y0 = std::max(0, y0);
  x1 = std::min(width, x1);
  y1 = std::min(height, y1);
  std::vector<Point2> corners;
  if (!prob || x0 >= x1 || y0 >= y1) return corners;
  for (int y = y0; y < y1; ++y) {
    const float* row = prob + static_cast<size_t>(y) * width;
    int l = x0;
    while (l < x1 && !(row[l] > threshold)) ++l;
    if (l == x1) continue;
    int r = x1 - 1;
    while (!(row[r] > threshold)) --r;
    const float fy = static_cast<float>(y);
    corners.push_back({float(l), fy});
    corners.push_back({float(l), fy + 1});
    corners.push_back({float(r + 1), fy});
    corners.push_back({float(r + 1), fy + 1});
  }
  return convex_hull(std::move(corners));
}

FrameObservation observe_predictions(const std::vector<Detection>& dets, int width, int height,
                                     const float* mask_probs, int nc, float mask_threshold) {
  if (width <= 0 || height <= 0) throw std::invalid_argument("observe_predictions: crop size must be positive");
  FrameObservation obs;
  obs.width = width;
  obs.height = height;
  obs.objects.reserve(dets.size());
  const size_t plane = static_cast<size_t>(width) * height;
  for (const Detection& d : dets) {
    ObservedObject o;
    o.cls = d.cls;
    o.score = d.score;
    o.box[0] = d.x1;
    o.box[1] = d.y1;
    o.box[2] = d.x2;
    o.box[3] = d.y2;
    if (mask_probs && d.cls >= 0 && d.cls < nc) {
      // Crop window as in the validator: [floor(x1), ceil(x2)) x [floor(y1), ceil(y2)).
      o.mask_polygon = mask_outline(mask_probs + static_cast<size_t>(d.cls) * plane, width, height, mask_threshold,
                                    static_cast<int>(std::floor(d.x1)), static_cast<int>(std::floor(d.y1)),
                                    static_cast<int>(std::ceil(d.x2)), static_cast<int>(std::ceil(d.y2)));
    }
    obs.objects.push_back(std::move(o));
  }
  return obs;
}

FrameObservation observe_ground_truth(const std::vector<GtInstance>& gt, int width, int height, float offset_x,
                                      float offset_y) {
  if (width <= 0 || height <= 0) throw std::invalid_argument("observe_ground_truth: crop size must be positive");
  FrameObservation obs;
  obs.width = width;
  obs.height = height;
  for (const GtInstance& g : gt) {
    ObservedObject o;
    o.cls = g.cls;
    o.score = 1.f;
    o.box[0] = g.box[0] - offset_x;
    o.box[1] = g.box[1] - offset_y;
    o.box[2] = g.box[2] - offset_x;
    o.box[3] = g.box[3] - offset_y;
    std::vector<Point2> v;
    for (const auto& poly : g.polygons) {
      if (poly.size() % 2 != 0) throw std::invalid_argument("observe_ground_truth: polygon with an odd number of coordinates");
      for (size_t i = 0; i + 1 < poly.size(); i += 2) v.push_back({poly[i] - offset_x, poly[i + 1] - offset_y});
    }
    o.mask_polygon = convex_hull(std::move(v));
    if (o.mask_polygon.size() < 3) o.mask_polygon.clear();  // degenerate outline: use the box
    obs.objects.push_back(std::move(o));
  }
  return obs;
}

namespace {

bool has_polygon(const ObservedObject& o) { return o.mask_polygon.size() >= 3; }

// Inside the object's region: its mask polygon, or its box (boundary inclusive) without one.
bool inside(const ObservedObject& o, double x, double y) {
  if (has_polygon(o)) return point_in_polygon(o.mask_polygon, x, y);
  return x >= o.box[0] && x <= o.box[2] && y >= o.box[1] && y <= o.box[3];
}

// Longer side of the minimum-area rectangle of the mask polygon; the longer box side without a
// (non-degenerate) polygon.
double object_length(const ObservedObject& o) {
  if (has_polygon(o)) {
    const double len = min_area_rect(o.mask_polygon).longer();
    if (len > 0) return len;
  }
  return std::max(double(o.box[2]) - o.box[0], double(o.box[3]) - o.box[1]);
}

void box_center(const ObservedObject& o, float out[2]) {
  out[0] = 0.5f * (o.box[0] + o.box[2]);
  out[1] = 0.5f * (o.box[1] + o.box[3]);
}

std::string fmt(const char* f, ...) __attribute__((format(printf, 1, 2)));
std::string fmt(const char* f, ...) {
  char buf[256];
  va_list ap;
  va_start(ap, f);
  std::vsnprintf(buf, sizeof buf, f, ap);
  va_end(ap);
  return buf;
}

}  // namespace

Decision decide(const FrameObservation& obs, const DeviationConfig& cfg) {
  if (obs.width <= 0 || obs.height <= 0) throw std::invalid_argument("decide: crop size must be positive");
  const double cx = 0.5 * obs.width, cy = 0.5 * obs.height;
  // Candidates per class, by descending score (stable: equal scores keep input order).
  std::vector<int> nests, qrs, houses;
  for (int i = 0; i < static_cast<int>(obs.objects.size()); ++i) {
    const ObservedObject& o = obs.objects[i];
    if (!(o.score >= cfg.min_score)) continue;
    if (o.cls == kClassNest) nests.push_back(i);
    else if (o.cls == kClassQr) qrs.push_back(i);
    else if (o.cls == kClassHouse) houses.push_back(i);
  }
  auto by_score = [&](int a, int b) { return obs.objects[a].score > obs.objects[b].score; };
  std::stable_sort(nests.begin(), nests.end(), by_score);
  std::stable_sort(qrs.begin(), qrs.end(), by_score);
  std::stable_sort(houses.begin(), houses.end(), by_score);

  Decision D;
  if (!nests.empty() || !qrs.empty()) {
    // (1) Nest or QR code.
    D.rule = Decision::Case::NestOrQr;
    if (!nests.empty()) {
      D.nest = nests.front();
      const ObservedObject& nest = obs.objects[D.nest];
      for (int q : qrs) {
        float qc[2];
        box_center(obs.objects[q], qc);
        if (inside(nest, qc[0], qc[1])) {
          D.qr = q;
          D.qr_in_nest = true;
          break;
        }
      }
      if (D.qr_in_nest) box_center(obs.objects[D.qr], D.target);
      else {
        if (!qrs.empty()) D.qr = qrs.front();  // reported, not used
        box_center(nest, D.target);
      }
      D.l = object_length(nest);
    } else {
      D.qr = qrs.front();
      box_center(obs.objects[D.qr], D.target);
      D.l = object_length(obs.objects[D.qr]) * cfg.nest_qr_ratio;
    }
    D.d = std::hypot(cx - D.target[0], cy - D.target[1]);
    D.ratio = D.l > 0 ? D.d / D.l : (D.d > 0 ? std::numeric_limits<double>::infinity() : 0.0);
    D.deviating = D.ratio > cfg.delta;
    const char* what = D.nest >= 0 ? (D.qr_in_nest ? "QR code in nest" : "nest") : "QR code only";
    D.reason = fmt("%s: d/l = %.1f/%.1f = %.3f %s %.3f", what, D.d, D.l, D.ratio, D.deviating ? ">" : "<=", cfg.delta);
    return D;
  }
  if (!houses.empty()) {
    // (2) Only houses.
    D.rule = Decision::Case::HousesOnly;
    D.house = houses.front();
    for (int h : houses) {
      if (inside(obs.objects[h], cx, cy)) {
        D.house = h;
        D.center_in_house = true;
        break;
      }
    }
    box_center(obs.objects[D.house], D.target);
    D.d = std::hypot(cx - D.target[0], cy - D.target[1]);
    D.deviating = !D.center_in_house;
    D.reason = D.center_in_house ? "houses only: vision center inside a house" : "houses only: vision center outside every house";
    return D;
  }
  // (3) Nothing recognised.
  D.rule = Decision::Case::Nothing;
  D.deviating = true;
  D.target[0] = static_cast<float>(cx);
  D.target[1] = static_cast<float>(cy);
  D.reason = "nothing recognised: target left the crop";
  return D;
}

const char* case_name(Decision::Case c) {
  switch (c) {
    case Decision::Case::NestOrQr: return "nest_or_qr";
    case Decision::Case::HousesOnly: return "houses_only";
    case Decision::Case::Nothing: return "nothing";
    case Decision::Case::Coasting: return "coasting";
    case Decision::Case::TargetLost: return "target_lost";
  }
  return "nothing";
}

AlertConfirmer::AlertConfirmer(int confirm_frames) : n_(confirm_frames) {
  if (confirm_frames < 1) throw std::invalid_argument("AlertConfirmer: confirm_frames must be >= 1");
}

bool AlertConfirmer::update(bool deviating) {
  if (deviating) {
    ++dev_run_;
    ok_run_ = 0;
  } else {
    ++ok_run_;
    dev_run_ = 0;
  }
  if (!active_ && dev_run_ >= n_) {
    active_ = true;
    return true;
  }
  if (active_ && ok_run_ >= n_) active_ = false;  // re-armed
  return false;
}

void AlertConfirmer::reset() {
  dev_run_ = ok_run_ = 0;
  active_ = false;
}

}  // namespace aerolite
