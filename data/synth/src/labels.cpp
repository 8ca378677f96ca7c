#include "aerolite/synth/world.h"

#include <cmath>

namespace aerolite::synth {

const char* class_name(int cls) {
  switch (cls) {
    case kNest: return "nest";
    case kQr: return "qrcode";
    case kHouse: return "house";
  }
  return "?";
}

const char* coco_category_name(int cls) {
  switch (cls) {
    case kNest: return "Nest";
    case kQr: return "QRcode";
    case kHouse: return "House";
  }
  return "?";
}

namespace {
constexpr double kNear = 1e-3;
Poly project_faces_hull(const Camera& cam, const std::vector<std::vector<Vec3>>& faces) {
  Poly pts;
  for (const auto& f : faces) {
    std::vector<Vec3> c;
    c.reserve(f.size());
    for (const Vec3& p : f) c.push_back(cam.to_camera(p));
    for (const Vec3& q : clip_near(c, kNear)) pts.push_back(cam.image_of_camera_point(q));
  }
  return pts.size() >= 3 ? convex_hull(pts) : Poly{};
}
}  // namespace

Poly project_hull(const Camera& cam, const std::vector<Vec3>& pts) { return project_faces_hull(cam, {pts}); }

Poly project_nest(const Camera& cam, const NestModel& n) {
  const auto c = n.corners();
  // the six faces of the box
  const int F[6][4] = {{0, 1, 2, 3}, {4, 5, 6, 7}, {0, 1, 5, 4}, {1, 2, 6, 5}, {2, 3, 7, 6}, {3, 0, 4, 7}};
  std::vector<std::vector<Vec3>> faces;
  for (const auto& f : F) faces.push_back({c[f[0]], c[f[1]], c[f[2]], c[f[3]]});
  return project_faces_hull(cam, faces);
}

Poly project_qr(const Camera& cam, const NestModel& n) {
  const auto q = n.qr_corners();
  return project_faces_hull(cam, {{q[0], q[1], q[2], q[3]}});
}

bool finalize_polygon(Poly poly, double W, double H, Instance& out) {
  for (Pt& p : poly) {
    p.x = std::round(std::min(W, std::max(0.0, p.x)) * 100.0) / 100.0;
    p.y = std::round(std::min(H, std::max(0.0, p.y)) * 100.0) / 100.0;
  }
  poly = simplify_polygon(poly, 1e-9);
  if (poly.size() < 3) return false;
  out.polygon = poly;
  out.bbox = polygon_bounds(poly);
  out.area = polygon_area(poly);
  return out.area > 0;
}

std::vector<Instance> compute_labels(const World& w, const Camera& cam, const LabelOptions& opt) {
  const double W = cam.K.width, H = cam.K.height;
  std::vector<Instance> nests, qrs, houses;
  auto accept = [&](const Instance& in) {
    return in.area >= opt.min_area && in.bbox.width >= opt.min_side && in.bbox.height >= opt.min_side;
  };
  for (size_t i = 0; i < w.nests.size(); ++i) {
    const NestModel& n = w.nests[i];
    Instance in;
    in.cls = kNest;
    in.ref = static_cast<int>(i);
    const Poly hull = project_nest(cam, n);
    if (hull.size() >= 3 && finalize_polygon(clip_rect(hull, 0, 0, W, H), W, H, in) && accept(in)) nests.push_back(in);
    if (!n.has_qr) continue;
    const Poly q = project_qr(cam, n);
    if (q.size() < 4) continue;  // partly behind the camera
    const double full = polygon_area(q);
    const Poly vis = clip_rect(q, 0, 0, W, H);
    if (full <= 0 || min_edge(q) < opt.qr_min_px || polygon_area(vis) < opt.qr_min_visible * full) continue;
    Instance qi;
    qi.cls = kQr;
    qi.ref = static_cast<int>(i);
    if (finalize_polygon(vis, W, H, qi) && accept(qi)) qrs.push_back(qi);
  }
  for (size_t i = 0; i < w.houses.size(); ++i) {
    const Poly hull = project_faces_hull(cam, w.houses[i].roof_faces());
    if (hull.size() < 3) continue;
    Instance in;
    in.cls = kHouse;
    in.ref = static_cast<int>(i);
    if (finalize_polygon(clip_rect(hull, 0, 0, W, H), W, H, in) && accept(in)) houses.push_back(in);
  }
  std::vector<Instance> all;
  all.insert(all.end(), nests.begin(), nests.end());
  all.insert(all.end(), qrs.begin(), qrs.end());
  all.insert(all.end(), houses.begin(), houses.end());
  return all;
}

}  // namespace aerolite::synth
