// Scene layout (what stands where) and conversion of the models to textured 3D faces.
#include "aerolite/synth/textures.h"
#include "aerolite/synth/world.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

namespace aerolite::synth {

namespace {
Vec3 V(Pt p, double z) { return {p.x, p.y, z}; }
Pt axis_x(double yaw) { return {std::cos(yaw), std::sin(yaw)}; }
Pt axis_y(double yaw) { return {-std::sin(yaw), std::cos(yaw)}; }
cv::Vec3f gray(double v) { return cv::Vec3f(static_cast<float>(v), static_cast<float>(v), static_cast<float>(v)); }
cv::Vec3f bgr(double b, double g, double r) { return cv::Vec3f(static_cast<float>(b), static_cast<float>(g), static_cast<float>(r)); }
cv::Vec3f vary(const cv::Vec3f& c, Rng& rng, double a) {
  const double g = rng.uniform(1 - a, 1 + a);
  return cv::Vec3f(static_cast<float>(c[0] * g * rng.uniform(1 - a / 3, 1 + a / 3)), static_cast<float>(c[1] * g),
                   static_cast<float>(c[2] * g * rng.uniform(1 - a / 3, 1 + a / 3)));
}
int round16(double v) { return std::max(16, static_cast<int>(std::ceil(v / 16.0)) * 16); }
double dist_to_poly(const Poly& p, Pt q) {
  if (point_in_polygon(p, q)) return 0;
  double d = 1e300;
  for (size_t i = 0; i < p.size(); ++i) d = std::min(d, point_segment_distance(q, p[i], p[(i + 1) % p.size()]));
  return d;
}
Poly circle_poly(Pt c, double r, int n = 12) {
  Poly p;
  for (int i = 0; i < n; ++i) p.push_back(c + r * Pt(std::cos(2 * kPi * i / n), std::sin(2 * kPi * i / n)));
  return p;
}
}  // namespace

// ------------------------------------------------------------------------------------------------
// Model geometry

std::array<Vec3, 8> NestModel::corners() const {
  const Poly r = rect_corners(center, length, width, yaw);
  std::array<Vec3, 8> c;
  for (int i = 0; i < 4; ++i) {
    c[i] = V(r[i], base_z);
    c[i + 4] = V(r[i], top_z());
  }
  return c;
}

std::array<Vec3, 4> NestModel::qr_corners() const {
  const Poly r = rect_corners(qr_center, qr_side, qr_side, qr_yaw);
  return {V(r[0], top_z()), V(r[1], top_z()), V(r[2], top_z()), V(r[3], top_z())};
}

Vec3 NestModel::target() const { return has_qr ? V(qr_center, top_z()) : V(center, top_z()); }

std::array<Vec3, 8> BoxModel::corners() const {
  const Poly r = rect_corners(center, length, width, yaw);
  std::array<Vec3, 8> c;
  for (int i = 0; i < 4; ++i) {
    c[i] = V(r[i], base_z);
    c[i + 4] = V(r[i], base_z + height);
  }
  return c;
}

std::vector<std::vector<Vec3>> HouseModel::roof_faces() const {
  const Pt ax = axis_x(yaw), ay = axis_y(yaw);
  const double hl = 0.5 * length, hw = 0.5 * width;
  if (roof == RoofType::Flat) {
    std::vector<Vec3> q;
    for (const Pt& p : footprint()) q.push_back(V(p, eave_z + parapet));
    return {q};
  }
  const double k = (ridge_z - eave_z) / hw;
  const double ze = eave_z - overhang * k;
  const double wo = hw + overhang;
  if (roof == RoofType::Gable) {
    const double lo = hl + 0.6 * overhang;
    return {{V(center - lo * ax - wo * ay, ze), V(center + lo * ax - wo * ay, ze), V(center + lo * ax, ridge_z), V(center - lo * ax, ridge_z)},
            {V(center + lo * ax + wo * ay, ze), V(center - lo * ax + wo * ay, ze), V(center - lo * ax, ridge_z), V(center + lo * ax, ridge_z)}};
  }
  const double lo = hl + overhang;
  const double hr = std::max(0.0, hl - hw);
  const Vec3 e0 = V(center - lo * ax - wo * ay, ze), e1 = V(center + lo * ax - wo * ay, ze),
             e2 = V(center + lo * ax + wo * ay, ze), e3 = V(center - lo * ax + wo * ay, ze);
  const Vec3 r0 = V(center - hr * ax, ridge_z), r1 = V(center + hr * ax, ridge_z);
  std::vector<std::vector<Vec3>> f = {{e0, e1, r1, r0}, {e2, e3, r0, r1}, {e1, e2, r1}, {e3, e0, r0}};
  if (hr < 1e-6) f = {{e0, e1, r1}, {e2, e3, r0}, {e1, e2, r1}, {e3, e0, r0}};
  return f;
}

std::vector<Vec3> HouseModel::all_vertices() const {
  std::vector<Vec3> v;
  for (const Pt& p : footprint()) v.push_back(V(p, 0));
  for (const auto& f : roof_faces())
    for (const Vec3& q : f) v.push_back(q);
  return v;
}

void Object::update_bounds() {
  bmin = Vec3(1e300, 1e300, 1e300);
  bmax = Vec3(-1e300, -1e300, -1e300);
  for (const Face& f : faces)
    for (const Vec3& p : f.pts)
      for (int i = 0; i < 3; ++i) {
        bmin[i] = std::min(bmin[i], p[i]);
        bmax[i] = std::max(bmax[i], p[i]);
      }
}

// ------------------------------------------------------------------------------------------------
// Layout

WorldBuilder::WorldBuilder(uint64_t seed, SceneType type, const Conditions& cond) : w_(new World), rng_(seed) {
  w_->type = type;
  w_->cond = cond;
  grid_yaw_ = rng_.uniform(0, kPi / 2);
  w_->grid_yaw = grid_yaw_;
}

bool WorldBuilder::free_xy(const Poly& p, int blocking) const {
  for (const Occ& o : occ_)
    if ((o.kind & blocking) && convex_overlap_area(p, o.poly) > 1e-9) return false;
  return true;
}

bool WorldBuilder::height_ok(const Poly& p, double top, const PopulateOptions& opt, bool support) const {
  if (top > opt.max_top_z) return false;
  if (opt.view || w_->nests.empty() || support) return true;
  const double nest_top = w_->nests[0].top_z();
  double d = 1e300;
  for (const NestModel& n : w_->nests) d = std::min(d, dist_to_poly(p, n.center));
  return top <= nest_top - 0.05 + std::max(0.0, d - opt.clear_radius);
}

Poly project_points_hull(const Camera& cam, const std::vector<Vec3>& pts) {
  Poly q;
  for (const Vec3& p : pts) {
    Pt uv;
    if (cam.project(p, uv)) q.push_back(uv);
  }
  return q.size() >= 3 ? convex_hull(q) : Poly{};
}

// Still mode: the projection of `pts` must not overlap the nests (and, optionally, the houses).
bool WorldBuilder::view_clear(const std::vector<Vec3>& pts, const PopulateOptions& opt, bool check_houses) const {
  if (!opt.view) return true;
  const Poly s = project_points_hull(*opt.view, pts);
  if (s.size() < 3) return true;
  for (const NestModel& n : w_->nests) {
    const auto c = n.corners();
    const Poly h = project_points_hull(*opt.view, std::vector<Vec3>(c.begin(), c.end()));
    if (convex_overlap_area(s, h) > 0) return false;
  }
  if (check_houses)
    for (const HouseModel& h : w_->houses) {
      const Poly hs = project_points_hull(*opt.view, h.all_vertices());
      if (convex_overlap_area(s, hs) > 0) return false;
    }
  return true;
}

HouseModel WorldBuilder::random_house(Pt center, double yaw, bool force_flat, bool landing) {
  HouseModel h;
  h.center = center;
  h.yaw = yaw;
  Rng& r = rng_;
  double p_flat = 0.5, p_gable = 0.35;
  switch (w_->type) {
    case SceneType::Urban:
      h.length = r.uniform(10, 28); h.width = r.uniform(8, 16); h.eave_z = r.uniform(5, landing ? 16 : 20);
      p_flat = 0.78; p_gable = 0.17; break;
    case SceneType::Suburban:
      h.length = r.uniform(8, 15); h.width = r.uniform(6.5, 10.5); h.eave_z = r.uniform(2.8, 6.5);
      p_flat = 0.3; p_gable = 0.45; break;
    case SceneType::Industrial:
      h.length = r.uniform(18, 42); h.width = r.uniform(12, 26); h.eave_z = r.uniform(5, 12);
      p_flat = 0.8; p_gable = 0.2; break;
    case SceneType::Rural:
      h.length = r.uniform(8, 24); h.width = r.uniform(6, 13); h.eave_z = r.uniform(2.8, 7);
      p_flat = 0.3; p_gable = 0.55; break;
  }
  if (h.width > h.length) std::swap(h.width, h.length);
  const double u = r.uniform();
  h.roof = force_flat || u < p_flat ? RoofType::Flat : (u < p_flat + p_gable ? RoofType::Gable : RoofType::Hip);
  static const cv::Vec3f flat_colors[] = {gray(150), gray(85), bgr(150, 160, 168), gray(205), bgr(120, 135, 140), gray(120)};
  static const cv::Vec3f pitched_colors[] = {bgr(55, 85, 165), bgr(50, 68, 110), gray(82), bgr(125, 105, 85), bgr(45, 45, 140), bgr(75, 115, 70), bgr(160, 150, 140)};
  static const cv::Vec3f wall_colors[] = {bgr(170, 190, 205), gray(212), gray(150), bgr(70, 90, 150), bgr(150, 175, 190), gray(185)};
  if (h.roof == RoofType::Flat) {
    h.roof_style = w_->type == SceneType::Industrial && r.chance(0.5) ? 4 : r.integer(0, 4);
    cv::Vec3f c = flat_colors[r.integer(0, 5)];
    if (h.roof_style == 3) c = gray(r.uniform(195, 220));
    if (h.roof_style == 4) c = r.chance(0.5) ? gray(r.uniform(150, 190)) : bgr(r.uniform(120, 160), r.uniform(110, 130), r.uniform(80, 100));
    h.roof_color = vary(c, r, 0.1);
    if (r.chance(w_->type == SceneType::Urban ? 0.75 : 0.45)) {
      h.parapet = r.uniform(0.25, 1.0);
      h.parapet_w = r.uniform(0.2, 0.35);
    }
  } else {
    h.roof_style = r.integer(0, 2);
    h.roof_color = vary(pitched_colors[r.integer(0, 6)], r, 0.12);
    const double pitch = deg2rad(w_->type == SceneType::Industrial ? r.uniform(8, 16) : r.uniform(18, 38));
    h.ridge_z = h.eave_z + 0.5 * h.width * std::tan(pitch);
    h.overhang = r.uniform(0.25, 0.6);
  }
  h.wall_color = vary(wall_colors[r.integer(0, 5)], r, 0.08);
  return h;
}

void WorldBuilder::place_nests(int n_nests, bool on_roof, const std::array<bool, 2>& qr_printed, bool landing) {
  World& w = *w_;
  Rng& r = rng_;
  if (n_nests <= 0) return;
  NestModel n;
  n.length = r.uniform(1.0, 1.7);
  n.width = n.length * r.uniform(0.46, 0.58);
  n.height = r.uniform(0.32, 0.6) * std::sqrt(n.length / 1.3);
  n.yaw = r.chance(0.65) ? grid_yaw_ + r.integer(0, 3) * kPi / 2 + deg2rad(r.normal(0, 2)) : r.uniform(0, 2 * kPi);
  const bool seam = r.chance(0.5);
  n.qr_side = std::min(n.width * r.uniform(0.68, 0.86), seam ? 0.4 * n.length : 0.5 * n.length);
  n.qr_version = r.weighted({0.15, 0.45, 0.3, 0.1}) + 1;
  const Pt ax = axis_x(n.yaw), ay = axis_y(n.yaw);
  const double along = seam ? (r.chance(0.5) ? 0.25 : -0.25) * n.length
                            : r.uniform(-1, 1) * std::max(0.0, 0.5 * n.length - 0.5 * n.qr_side - 0.06) * 0.4;
  n.center = Pt(0, 0);
  n.qr_center = n.center + along * ax;
  n.qr_yaw = n.yaw + r.integer(0, 3) * kPi / 2;
  n.has_qr = qr_printed[0];
  n.lid_seam = seam;
  n.qr = make_qr(n.qr_version, r);
  w.nests.push_back(n);
  if (n_nests >= 2) {
    NestModel m = n;
    const double gap = r.uniform(0.8, 2.5);
    m.center = n.center + (n.width + gap) * ay;
    m.qr_center = m.center + (n.qr_center - n.center);
    m.has_qr = qr_printed[1];
    m.qr = make_qr(m.qr_version, r);
    w.nests.push_back(m);
  }
  // Bounds of the nests in the support frame.
  const double syaw = grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2) + deg2rad(r.normal(0, 1));
  const Pt sx = axis_x(syaw), sy = axis_y(syaw);
  double u0 = 1e9, u1 = -1e9, v0 = 1e9, v1 = -1e9;
  for (const NestModel& m : w.nests)
    for (const Pt& p : rect_corners(m.center, m.length, m.width, m.yaw)) {
      u0 = std::min(u0, p.dot(sx)); u1 = std::max(u1, p.dot(sx));
      v0 = std::min(v0, p.dot(sy)); v1 = std::max(v1, p.dot(sy));
    }
  const Pt mid = 0.5 * (u0 + u1) * sx + 0.5 * (v0 + v1) * sy;
  const double eu = u1 - u0, ev = v1 - v0;
  if (on_roof) {
    w.nest_on_roof = true;
    HouseModel h = random_house(Pt(0, 0), syaw, true, landing);
    const double margin = landing ? 3.0 : 1.2;
    h.length = std::max(h.length, eu + 2 * margin + 2 * h.parapet_w);
    h.width = std::max(h.width, ev + 2 * margin + 2 * h.parapet_w);
    if (h.width > h.length) {  // keep the frame: length along sx
      std::swap(h.width, h.length);
      h.length = std::max(h.length, eu + 2 * margin + 2 * h.parapet_w);
      h.width = std::max(h.width, ev + 2 * margin + 2 * h.parapet_w);
    }
    if (landing) {
      h.eave_z = std::min(h.eave_z, 12.0);
      h.parapet = std::min(h.parapet, std::max(0.0, n.height - 0.1));
    }
    const double su = std::max(0.0, 0.5 * h.length - h.parapet_w - margin - 0.5 * eu);
    const double sv = std::max(0.0, 0.5 * h.width - h.parapet_w - margin - 0.5 * ev);
    h.center = mid - r.uniform(-su, su) * sx - r.uniform(-sv, sv) * sy;
    h.supports_nest = true;
    for (NestModel& m : w.nests) m.base_z = h.eave_z;
    w.houses.push_back(h);
    add_occ(h.footprint(), h.top_z(), kOHouse);
  } else {
    w.nest_on_roof = false;
    Pad pad;
    pad.size = std::max(eu, ev) + r.uniform(1.5, 3.5);
    pad.yaw = syaw;
    pad.center = mid;
    pad.rect = rect_corners(pad.center, pad.size, pad.size, pad.yaw);
    pad.marking = r.integer(0, 2);
    w.pads.push_back(pad);
    add_occ(pad.rect, 0, kOPad);
  }
  for (const NestModel& m : w.nests) add_occ(rect_corners(m.center, m.length, m.width, m.yaw), m.top_z(), kONest);
}

bool WorldBuilder::populate(const PopulateOptions& opt) {
  World& w = *w_;
  Rng& r = rng_;
  const bool landing = opt.view == nullptr;
  // Area to fill.
  Poly area;
  if (landing) {
    area = rect_corners(opt.region_center, 2 * opt.region_half, 2 * opt.region_half, 0);
  } else {
    std::vector<Vec3> fp;
    if (!opt.view->footprint(0, fp)) return false;
    for (const Vec3& p : fp) area.push_back(Pt(p[0], p[1]));
    area = convex_hull(area);
  }
  const cv::Rect2d ab = polygon_bounds(area);
  const double area_m2 = polygon_area(area);
  const Pt ac(ab.x + ab.width / 2, ab.y + ab.height / 2);
  const double half = 0.5 * std::max(ab.width, ab.height);
  auto random_in_area = [&](double grow) {
    return Pt(ac.x + r.uniform(-0.5, 0.5) * ab.width * grow, ac.y + r.uniform(-0.5, 0.5) * ab.height * grow);
  };

  // Roads.
  int n_roads = 0;
  switch (w.type) {
    case SceneType::Urban: n_roads = r.integer(1, 3); break;
    case SceneType::Suburban: n_roads = r.integer(1, 2); break;
    case SceneType::Industrial: n_roads = r.integer(0, 2); break;
    case SceneType::Rural: n_roads = r.integer(0, 1); break;
  }
  for (int i = 0; i < n_roads; ++i) {
    for (int attempt = 0; attempt < 15; ++attempt) {
      Road rd;
      const double dir = grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2);
      const Pt d = axis_x(dir), nrm = axis_y(dir);
      const double off = r.uniform(-0.8, 0.8) * half;
      const Pt c0 = ac + off * nrm;
      switch (w.type) {
        case SceneType::Urban: rd.width = r.uniform(7, 12); rd.sidewalk = r.uniform(1.5, 3.0); break;
        case SceneType::Suburban: rd.width = r.uniform(5, 7); rd.sidewalk = r.chance(0.5) ? r.uniform(1.2, 2) : 0; break;
        case SceneType::Industrial: rd.width = r.uniform(7, 10); break;
        case SceneType::Rural: rd.width = r.uniform(3, 6); rd.dirt = r.chance(0.65); break;
      }
      rd.center_line = !rd.dirt && rd.width > 5.5;
      rd.a = c0 - 1.6 * half * d;
      rd.b = c0 + 1.6 * half * d;
      const Poly strip = rect_corners(c0, 3.2 * half, rd.width + 2 * rd.sidewalk, dir);
      const Poly grown = rect_corners(c0, 3.2 * half, rd.width + 2 * rd.sidewalk + 2.0, dir);
      if (!free_xy(grown, kOHouse | kOPad | kONest)) continue;
      w.roads.push_back(rd);
      add_occ(strip, 0, kORoad);
      break;
    }
  }

  // Houses.
  const double gap = landing ? 4.0 : (w.type == SceneType::Urban ? 2.0 : 3.0);
  auto try_house = [&](Pt c, double yaw) -> bool {
    HouseModel h = random_house(c, yaw, false, landing);
    const Poly fp = h.footprint();
    if (!height_ok(fp, h.top_z(), opt)) return false;
    if (!free_xy(rect_corners(c, h.length + 2 * gap, h.width + 2 * gap, yaw), kOHouse | kORoad | kOPad | kONest | kOLot)) return false;
    if (!landing) {
      Poly roof;
      for (const auto& f : h.roof_faces())
        for (const Vec3& p : f) {
          Pt uv;
          if (opt.view->project(p, uv)) roof.push_back(uv);
        }
      roof = convex_hull(roof);
      const Poly vis = clip_rect(roof, 0, 0, opt.view->K.width, opt.view->K.height);
      if (vis.size() < 3 || polygon_area(vis) < opt.min_house_px) return false;
      if (!view_clear(h.all_vertices(), opt, true)) return false;
    }
    w.houses.push_back(h);
    add_occ(fp, h.top_z(), kOHouse);
    return true;
  };
  auto house_yaw = [&]() {
    return r.chance(0.85) ? grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2) + deg2rad(r.normal(0, 2)) : r.uniform(0, kPi);
  };
  if (!landing) {
    const int have = static_cast<int>(w.houses.size());
    const int need = opt.houses_in_view - have;
    if (need < 0) return false;
    for (int k = 0; k < need; ++k) {
      bool ok = false;
      for (int attempt = 0; attempt < 80 && !ok; ++attempt) ok = try_house(random_in_area(1.15), house_yaw());
      if (!ok) return false;
    }
  } else {
    int n = opt.landing_houses;
    if (n < 0) {
      const double per = w.type == SceneType::Urban ? 700 : w.type == SceneType::Suburban ? 800
                        : w.type == SceneType::Industrial ? 1800 : 3500;
      n = static_cast<int>(area_m2 / per * r.uniform(0.6, 1.3));
    }
    for (int k = 0; k < n; ++k)
      for (int attempt = 0; attempt < 40; ++attempt)
        if (try_house(random_in_area(1.0), house_yaw())) break;
  }

  // Fields (rural / some suburban): drawn into the ground texture.
  if (w.type == SceneType::Rural || (w.type == SceneType::Suburban && r.chance(0.2))) {
    const int nf = r.integer(2, 5);
    static const cv::Vec3f crops[] = {bgr(60, 125, 85), bgr(75, 140, 118), bgr(90, 158, 182), bgr(68, 88, 110), bgr(58, 76, 96)};
    for (int i = 0; i < nf; ++i) {
      Field f;
      const double yaw = grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2);
      f.rect = rect_corners(random_in_area(1.2), r.uniform(20, 60), r.uniform(15, 40), yaw);
      f.row_dir = yaw + (r.chance(0.5) ? 0 : kPi / 2);
      f.row_spacing = r.uniform(0.6, 1.2);
      f.c1 = vary(crops[r.integer(0, 4)], r, 0.1);
      f.c2 = f.c1 * static_cast<float>(r.uniform(0.75, 0.9));
      w.fields.push_back(f);
    }
  }

  // Roof items on flat roofs.
  for (size_t i = 0; i < w.houses.size(); ++i) add_roof_items(i, opt);
  add_ground_items(opt, area, area_m2);
  add_lights(opt, area);
  return true;
}

void WorldBuilder::add_roof_items(size_t hi, const PopulateOptions& opt) {
  World& w = *w_;
  Rng& r = rng_;
  const HouseModel h = w.houses[hi];
  if (h.roof != RoofType::Flat) return;
  const Pt ax = axis_x(h.yaw), ay = axis_y(h.yaw);
  const double il = 0.5 * h.length - h.parapet_w - 0.4, iw = 0.5 * h.width - h.parapet_w - 0.4;
  if (il < 1 || iw < 1) return;
  const Poly inner = rect_corners(h.center, 2 * il, 2 * iw, h.yaw);
  const int n = std::min(9, static_cast<int>(4 * il * iw / 45.0 * r.uniform(0.3, 1.4) * opt.distractor_density));
  const double z = h.eave_z;
  auto inside = [&](const Poly& p) {
    for (const Pt& q : p) {
      const Pt d = q - h.center;
      if (std::abs(d.dot(ax)) > il || std::abs(d.dot(ay)) > iw) return false;
    }
    return true;
  };
  for (int k = 0; k < n; ++k) {
    const int type = r.weighted({0.35, 0.18, 0.13, 0.1, 0.12, 0.12});
    for (int attempt = 0; attempt < 12; ++attempt) {
      const Pt c = h.center + r.uniform(-il, il) * ax + r.uniform(-iw, iw) * ay;
      const double yaw = h.yaw + (r.chance(0.3) ? kPi / 2 : 0);
      if (type == 5) {  // solar panel array
        PanelArray pa;
        pa.center = c;
        pa.base_z = z;
        pa.yaw = yaw;
        pa.rows = r.integer(1, 3);
        pa.cols = r.integer(2, 6);
        pa.tilt = deg2rad(r.uniform(10, 30));
        const double L = pa.cols * (pa.panel_l + 0.05), W = pa.rows * pa.panel_w * 2.0;
        const Poly fp = rect_corners(c, L, W, yaw);
        const double top = z + 0.2 + pa.panel_w * std::sin(pa.tilt);
        if (!inside(fp) || !free_xy(rect_corners(c, L + 1, W + 1, yaw), kORoof | kONest) || !height_ok(fp, top, opt)) continue;
        if (!view_clear({V(fp[0], top), V(fp[1], top), V(fp[2], top), V(fp[3], top)}, opt, false)) continue;
        w.panels.push_back(pa);
        add_occ(fp, top, kORoof);
        break;
      }
      if (type == 3) {  // tank
        TankModel t;
        t.center = c;
        t.base_z = z;
        t.radius = r.uniform(0.5, 1.1);
        t.height = r.uniform(0.9, 2.0);
        static const cv::Vec3f tank_colors[] = {gray(225), bgr(170, 120, 60), gray(40), gray(175)};
        t.color = vary(tank_colors[r.integer(0, 3)], r, 0.05);
        const Poly fp = circle_poly(c, t.radius, 8);
        if (!inside(fp) || !free_xy(circle_poly(c, t.radius + 0.6, 8), kORoof | kONest) || !height_ok(fp, z + t.height, opt)) continue;
        std::vector<Vec3> top;
        for (const Pt& p : fp) top.push_back(V(p, z + t.height));
        if (!view_clear(top, opt, false)) continue;
        w.tanks.push_back(t);
        add_occ(fp, z + t.height, kORoof);
        break;
      }
      BoxModel b;
      b.center = c;
      b.base_z = z;
      b.yaw = yaw;
      if (type == 0) {  // AC unit with a fan
        b.length = r.uniform(0.8, 1.5); b.width = b.length * r.uniform(0.75, 1.0); b.height = r.uniform(0.6, 1.1);
        b.top_color = gray(r.uniform(150, 215)); b.decoration = 1;
      } else if (type == 1) {  // vent
        b.length = r.uniform(0.3, 0.7); b.width = b.length * r.uniform(0.8, 1.0); b.height = r.uniform(0.25, 0.7);
        b.top_color = gray(r.uniform(90, 170));
      } else if (type == 2) {  // skylight
        b.length = r.uniform(0.9, 2.5); b.width = b.length * r.uniform(0.5, 1.0); b.height = r.uniform(0.12, 0.3);
        b.top_color = bgr(r.uniform(120, 150), r.uniform(115, 135), r.uniform(100, 120)); b.material = kMatPanel;
      } else {  // white box distractor: square-ish or elongated (never 1:2 like a nest)
        b.length = r.uniform(0.7, 1.8);
        b.width = b.length * (r.chance(0.6) ? r.uniform(0.75, 1.0) : r.uniform(0.25, 0.38));
        b.height = r.uniform(0.4, 1.2);
        b.top_color = gray(r.uniform(215, 245));
        b.decoration = r.chance(0.3) ? 3 : 0;
      }
      b.side_color = b.top_color * 0.92f;
      const Poly fp = rect_corners(c, b.length, b.width, yaw);
      if (!inside(fp) || !free_xy(rect_corners(c, b.length + 0.8, b.width + 0.8, yaw), kORoof) ||
          !free_xy(rect_corners(c, b.length + 2.6, b.width + 2.6, yaw), kONest) || !height_ok(fp, z + b.height, opt))
        continue;
      const auto bc = b.corners();
      if (!view_clear(std::vector<Vec3>(bc.begin(), bc.end()), opt, false)) continue;
      w.boxes.push_back(b);
      add_occ(fp, z + b.height, kORoof);
      break;
    }
  }
}

void WorldBuilder::add_ground_items(const PopulateOptions& opt, const Poly& area, double area_m2) {
  World& w = *w_;
  Rng& r = rng_;
  const bool landing = opt.view == nullptr;
  const cv::Rect2d ab = polygon_bounds(area);
  const Pt ac(ab.x + ab.width / 2, ab.y + ab.height / 2);
  static const cv::Vec3f car_colors[] = {gray(228), gray(215), gray(180), gray(120), gray(38), bgr(95, 55, 30),
                                         bgr(40, 40, 170), bgr(150, 165, 175), bgr(60, 90, 60), gray(150)};
  auto add_car = [&](Pt c, double yaw) {
    CarModel car;
    car.center = c;
    car.yaw = yaw;
    car.length = r.uniform(4.0, 5.0);
    car.width = r.uniform(1.72, 1.95);
    if (r.chance(0.08)) { car.length = r.uniform(5.5, 7); car.width = 2.1; }  // van
    car.color = vary(car_colors[r.weighted({0.2, 0.12, 0.14, 0.12, 0.16, 0.07, 0.06, 0.05, 0.03, 0.05})], r, 0.06);
    const Poly fp = rect_corners(c, car.length, car.width, yaw);
    const double top = car.length > 5.2 ? 2.2 : 1.5;
    if (!height_ok(fp, top, opt)) return;
    if (!free_xy(rect_corners(c, car.length + 0.4, car.width + 0.3, yaw), kOHouse | kOPad | kONest | kOCar | kOBox)) return;
    if (!free_xy(rect_corners(c, car.length + 3, car.width + 3, yaw), kONest | kOPad)) return;
    std::vector<Vec3> pts;
    for (const Pt& p : fp) pts.push_back(V(p, top));
    if (!view_clear(pts, opt, false)) return;
    w.cars.push_back(car);
    add_occ(fp, top, kOCar);
  };
  // Parking lot with cars.
  const double p_lot = w.type == SceneType::Industrial ? 0.6 : w.type == SceneType::Urban ? 0.35 : 0.08;
  if (r.chance(p_lot)) {
    for (int attempt = 0; attempt < 10; ++attempt) {
      ParkingLot lot;
      lot.yaw = grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2);
      lot.length = r.uniform(15, 40);
      lot.width = r.uniform(13, 17);
      lot.center = Pt(ac.x + r.uniform(-0.5, 0.5) * ab.width, ac.y + r.uniform(-0.5, 0.5) * ab.height);
      const Poly fp = rect_corners(lot.center, lot.length, lot.width, lot.yaw);
      if (!free_xy(rect_corners(lot.center, lot.length + 2, lot.width + 2, lot.yaw), kOHouse | kORoad | kOPad | kONest)) continue;
      w.lots.push_back(lot);
      add_occ(fp, 0, kOLot);
      const Pt ax = axis_x(lot.yaw), ay = axis_y(lot.yaw);
      const double occ = r.uniform(0.3, 0.9) * opt.distractor_density;
      for (int side = -1; side <= 1; side += 2)
        for (double s = -lot.length / 2 + 1.6; s <= lot.length / 2 - 1.3; s += 2.6)
          if (r.chance(occ))
            add_car(lot.center + s * ax + side * (lot.width / 2 - 2.6 + r.uniform(-0.2, 0.2)) * ay,
                    lot.yaw + kPi / 2 + (r.chance(0.5) ? kPi : 0) + deg2rad(r.normal(0, 2)));
      break;
    }
  }
  // Cars on roads.
  for (const Road& rd : w.roads) {
    if (rd.dirt && r.chance(0.7)) continue;
    const double len = std::hypot(rd.b.x - rd.a.x, rd.b.y - rd.a.y);
    const Pt d = (rd.b - rd.a) * (1.0 / len), n(-d.y, d.x);
    const double spacing = (w.type == SceneType::Urban ? 14 : 30) / std::max(0.2, opt.distractor_density);
    for (double t = r.uniform(0, spacing); t < len; t += r.uniform(0.5, 1.5) * spacing) {
      const Pt c = rd.a + t * d;
      if (!point_in_polygon(rect_corners(ac, ab.width * 1.3, ab.height * 1.3, 0), c)) continue;
      const bool parked = w.type == SceneType::Urban && r.chance(0.5) && rd.width > 8;
      const int lane = r.chance(0.5) ? 1 : -1;
      const double off = parked ? lane * (rd.width / 2 - 1.2) : lane * rd.width / 4;
      add_car(c + off * n, std::atan2(d.y, d.x) + (lane > 0 ? kPi : 0) + deg2rad(r.normal(0, 1.5)));
    }
  }
  // Ground boxes (white boxes, containers).
  int nb = 0;
  switch (w.type) {
    case SceneType::Industrial: nb = r.integer(1, 6); break;
    case SceneType::Urban: nb = r.integer(0, 2); break;
    default: nb = r.integer(0, 2); break;
  }
  nb = static_cast<int>(std::lround(nb * opt.distractor_density * std::min(2.0, area_m2 / 1500.0 + 0.3)));
  for (int k = 0; k < nb; ++k) {
    for (int attempt = 0; attempt < 12; ++attempt) {
      BoxModel b;
      b.center = Pt(ac.x + r.uniform(-0.55, 0.55) * ab.width, ac.y + r.uniform(-0.55, 0.55) * ab.height);
      b.yaw = r.chance(0.7) ? grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2) : r.uniform(0, kPi);
      if (w.type == SceneType::Industrial && r.chance(0.45)) {  // shipping container
        b.length = r.chance(0.5) ? 6.06 : 12.2; b.width = 2.44; b.height = 2.6;
        static const cv::Vec3f cc[] = {gray(225), bgr(40, 60, 160), bgr(140, 90, 40), bgr(60, 120, 60), gray(140)};
        b.top_color = vary(cc[r.integer(0, 4)], r, 0.06);
        b.decoration = 2;
      } else {
        b.length = r.uniform(0.8, 2.6);
        b.width = b.length * (r.chance(0.6) ? r.uniform(0.75, 1.0) : r.uniform(0.25, 0.38));
        b.height = r.uniform(0.5, 1.6);
        b.top_color = gray(r.uniform(210, 245));
        b.decoration = r.chance(0.3) ? 3 : 0;
      }
      b.side_color = b.top_color * 0.93f;
      const Poly fp = rect_corners(b.center, b.length, b.width, b.yaw);
      if (!height_ok(fp, b.height, opt)) continue;
      if (!free_xy(rect_corners(b.center, b.length + 1, b.width + 1, b.yaw), kOHouse | kORoad | kOCar | kOBox | kOLot)) continue;
      if (!free_xy(rect_corners(b.center, b.length + 4, b.width + 4, b.yaw), kONest | kOPad)) continue;
      const auto bc = b.corners();
      if (!view_clear(std::vector<Vec3>(bc.begin(), bc.end()), opt, false)) continue;
      w.boxes.push_back(b);
      add_occ(fp, b.height, kOBox);
      break;
    }
  }
  // Trees.
  double density = 0;
  switch (w.type) {
    case SceneType::Urban: density = 0.0015; break;
    case SceneType::Suburban: density = 0.005; break;
    case SceneType::Industrial: density = 0.0007; break;
    case SceneType::Rural: density = 0.003; break;
  }
  const int nt = std::min(landing ? 250 : 60, static_cast<int>(area_m2 * density * r.uniform(0.3, 1.6) * opt.distractor_density));
  std::vector<Pt> clusters;
  for (int i = 0; i < 4; ++i) clusters.push_back(Pt(ac.x + r.uniform(-0.6, 0.6) * ab.width, ac.y + r.uniform(-0.6, 0.6) * ab.height));
  static const cv::Vec3f tree_colors[] = {bgr(48, 88, 52), bgr(55, 105, 70), bgr(40, 75, 50), bgr(62, 112, 88), bgr(45, 100, 140)};
  for (int k = 0; k < nt; ++k) {
    for (int attempt = 0; attempt < 6; ++attempt) {
      TreeModel t;
      t.center = r.chance(0.5) ? clusters[r.integer(0, 3)] + Pt(r.normal(0, 8), r.normal(0, 8))
                               : Pt(ac.x + r.uniform(-0.6, 0.6) * ab.width, ac.y + r.uniform(-0.6, 0.6) * ab.height);
      t.radius = r.uniform(1.2, 4.0);
      t.height = std::max(t.radius * 1.3, r.uniform(3, 12));
      t.color = vary(tree_colors[r.weighted({0.3, 0.25, 0.25, 0.15, 0.05})], r, 0.1);
      t.shape_seed = r.next();
      const Poly fp = circle_poly(t.center, t.radius, 8);
      if (!height_ok(fp, t.height, opt)) continue;
      if (!free_xy(circle_poly(t.center, t.radius + 0.8, 8), kOHouse | kOPad | kONest | kOCar | kOBox | kOLot)) continue;
      if (!free_xy(circle_poly(t.center, t.radius * 0.3, 6), kORoad)) continue;
      std::vector<Vec3> top;
      for (const Pt& p : fp) top.push_back(V(p, t.height));
      if (!view_clear(top, opt, true)) continue;
      w.trees.push_back(t);
      add_occ(circle_poly(t.center, t.radius * 0.7, 8), t.height, kOTree);
      break;
    }
  }
}

void WorldBuilder::add_lights(const PopulateOptions& opt, const Poly& area) {
  World& w = *w_;
  Rng& r = rng_;
  const Conditions& c = w.cond;
  const cv::Rect2d ab = polygon_bounds(area);
  if (c.floodlight) {
    Light L;
    Vec3 tgt;
    if (!w.nests.empty()) {
      tgt = w.nests[0].target();
      if (w.nests.size() > 1) tgt = 0.5 * (w.nests[0].target() + w.nests[1].target());
    } else {
      tgt = Vec3(ab.x + r.uniform(0.2, 0.8) * ab.width, ab.y + r.uniform(0.2, 0.8) * ab.height, 0);
    }
    const double a = r.uniform(0, 2 * kPi), d = r.uniform(6, 12), hh = r.uniform(6, 10);
    L.pos = tgt + Vec3(d * std::cos(a), d * std::sin(a), hh);
    Vec3 dir = tgt - L.pos;
    const double dist = cv::norm(dir);
    L.dir = dir / dist;
    const double lit = r.uniform(3.5, 7);
    const double th = std::atan2(lit, dist);
    L.cos_outer = std::cos(th);
    L.cos_inner = std::cos(th * r.uniform(0.2, 0.5));
    const double cos_inc = hh / dist;
    L.intensity = r.uniform(0.9, 1.3) * dist * dist / cos_inc;
    L.color = r.chance(0.6) ? cv::Vec3f(1.0f, 0.98f, 0.94f) : cv::Vec3f(0.8f, 0.92f, 1.0f);
    w.lights.push_back(L);
  }
  if (c.streetlights) {
    const bool sodium = r.chance(0.6);
    for (const Road& rd : w.roads) {
      const double len = std::hypot(rd.b.x - rd.a.x, rd.b.y - rd.a.y);
      const Pt d = (rd.b - rd.a) * (1.0 / len), n(-d.y, d.x);
      const double step = r.uniform(24, 36);
      const int side = r.chance(0.5) ? 1 : -1;
      for (double t = r.uniform(0, step); t < len; t += step) {
        const Pt p = rd.a + t * d + side * (rd.width / 2 + 0.4) * n;
        if (!point_in_polygon(rect_corners(Pt(ab.x + ab.width / 2, ab.y + ab.height / 2), ab.width + 40, ab.height + 40, 0), p)) continue;
        Light L;
        const double hh = r.uniform(7, 9);
        L.pos = V(p, hh);
        L.dir = Vec3(0, 0, -1);
        L.cos_outer = std::cos(deg2rad(68));
        L.cos_inner = std::cos(deg2rad(30));
        L.intensity = r.uniform(0.35, 0.7) * hh * hh;
        L.color = sodium ? cv::Vec3f(0.45f, 0.75f, 1.0f) : cv::Vec3f(1.0f, 0.97f, 0.92f);
        w.lights.push_back(L);
      }
    }
  }
  (void)opt;
}

// ------------------------------------------------------------------------------------------------
// Faces

namespace {

struct FaceFactory {
  Vec3 sun;
  double amb = 0.5, dif = 0.5;
  double shadow_strength;
  bool shadows;

  float shade(const Vec3& n) const {
    const double nn = cv::norm(n);
    const double d = nn > 0 ? std::max(0.0, n.dot(sun) / nn) : 0;
    return static_cast<float>((amb + dif * d) / (amb + dif * std::max(0.05, sun[2])));
  }
  static Vec3 normal_of(const std::vector<Vec3>& p) {
    Vec3 n(0, 0, 0);
    for (size_t i = 0; i < p.size(); ++i) n += p[i].cross(p[(i + 1) % p.size()]);
    const double l = cv::norm(n);
    return l > 0 ? n / l : Vec3(0, 0, 1);
  }
  void flat(Object& o, const std::vector<Vec3>& pts, const cv::Vec3f& color, uint8_t mat, bool cull = false) const {
    Face f;
    f.pts = pts;
    f.normal = normal_of(pts);
    if (f.normal[2] < 0 && !cull) f.normal = -f.normal;
    f.color = color * shade(f.normal);
    f.material = mat;
    f.cull = cull;
    o.faces.push_back(std::move(f));
  }
  // Unshaded flat face (markings printed on a surface whose shading is `s`).
  void print(Object& o, const std::vector<Vec3>& pts, const cv::Vec3f& color, uint8_t mat, float s) const {
    Face f;
    f.pts = pts;
    f.color = color * s;
    f.material = mat;
    o.faces.push_back(std::move(f));
  }
  void textured(Object& o, const std::vector<Vec3>& pts, int tex, const Vec3& O, const Vec3& du, const Vec3& dv, uint8_t mat,
                bool cull = false) const {
    Face f;
    f.pts = pts;
    f.normal = normal_of(pts);
    if (f.normal[2] < 0) f.normal = -f.normal;
    f.texture = tex;
    f.O = O;
    f.du = du;
    f.dv = dv;
    f.shade = shade(f.normal);
    f.material = mat;
    f.cull = cull;
    o.faces.push_back(std::move(f));
  }
  // Vertical walls along a ccw footprint from z0 to z1 (outward normals, culled).
  void walls(Object& o, const Poly& fp, double z0, double z1, const cv::Vec3f& color, uint8_t mat) const {
    for (size_t i = 0; i < fp.size(); ++i) {
      const Pt a = fp[i], b = fp[(i + 1) % fp.size()];
      Face f;
      f.pts = {V(a, z0), V(b, z0), V(b, z1), V(a, z1)};
      const Pt d = b - a;
      f.normal = Vec3(d.y, -d.x, 0) / std::max(1e-12, std::hypot(d.x, d.y));
      f.color = color * shade(f.normal);
      f.material = mat;
      f.cull = true;
      o.faces.push_back(std::move(f));
    }
  }
  // Shadow of `casters` (3D points) on the plane z0, together with the base `base` (on z0).
  void shadow(Object& o, const Poly& base, const std::vector<Vec3>& casters, double z0, const Poly* clip = nullptr) const {
    if (!shadows) return;
    Poly pts = base;
    for (const Vec3& p : casters) {
      const double t = (p[2] - z0) / std::max(0.05, sun[2]);
      pts.push_back(Pt(p[0] - sun[0] * t, p[1] - sun[1] * t));
    }
    Poly h = convex_hull(pts);
    if (clip) h = clip_convex(h, *clip);
    if (h.size() < 3) return;
    Face f;
    for (const Pt& p : h) f.pts.push_back(V(p, z0 + 0.002));
    f.shadow = true;
    o.faces.push_back(std::move(f));
  }
};

}  // namespace

std::unique_ptr<World> WorldBuilder::build(double x0, double y0, double x1, double y1, double ground_mpp, double detail_mpp) {
  World& w = *w_;
  Rng& r = rng_;
  const Conditions& c = w.cond;
  FaceFactory F;
  F.sun = Vec3(std::cos(c.sun_elevation) * std::cos(c.sun_azimuth), std::cos(c.sun_elevation) * std::sin(c.sun_azimuth),
               std::sin(c.sun_elevation));
  switch (c.lighting) {
    case Lighting::Day: F.amb = 0.45; break;
    case Lighting::Overcast: F.amb = 0.85; break;
    case Lighting::LowLight: F.amb = 0.6; break;
    case Lighting::Night: F.amb = 1.0; break;
  }
  F.dif = 1.0 - F.amb;
  F.shadow_strength = c.shadow_strength;
  F.shadows = c.shadow_strength > 0.01;

  // Ground texture.
  double mpp = ground_mpp;
  int tw = round16((x1 - x0) / mpp), th = round16((y1 - y0) / mpp);
  if (tw > 2048 || th > 2048) {
    mpp *= std::max(tw, th) / 2048.0;
    tw = round16((x1 - x0) / mpp);
    th = round16((y1 - y0) / mpp);
  }
  w.gx0 = x0;
  w.gy1 = y1;
  w.ground = make_texture(render_ground_texture(w, x0, y1, mpp, cv::Size(tw, th), r), mpp);

  Object ground_shadows;
  ground_shadows.sort_z = 0.0005;
  std::vector<Object> objs;

  // Houses.
  std::vector<int> roof_shadow_obj(w.houses.size(), -1);
  for (size_t hi = 0; hi < w.houses.size(); ++hi) {
    const HouseModel& h = w.houses[hi];
    Object o;
    o.sort_z = h.eave_z;
    const Poly fp = h.footprint();
    const Pt ax = axis_x(h.yaw), ay = axis_y(h.yaw);
    const double rmpp = std::max(detail_mpp, std::max(h.length, h.width) * 1.2 / 1024.0);
    const double tex_l = h.length + 2 * h.overhang + 0.5, tex_w = std::max(h.width + 2 * h.overhang + 0.5, tex_l);
    const cv::Size ts(round16(tex_l / rmpp), round16((h.roof == RoofType::Flat ? h.width + 0.5 : tex_w) / rmpp));
    w.textures.push_back(make_texture(render_roof_texture(h, ts, rmpp, r), rmpp));
    const int tex = static_cast<int>(w.textures.size()) - 1;
    if (h.roof == RoofType::Flat) {
      const double zt = h.eave_z + h.parapet;
      F.walls(o, fp, 0, zt, h.wall_color, kMatWall);
      const Vec3 O = V(fp[0], h.eave_z);
      if (h.parapet > 0) {
        const Poly in = rect_corners(h.center, h.length - 2 * h.parapet_w, h.width - 2 * h.parapet_w, h.yaw);
        F.textured(o, {V(in[0], h.eave_z), V(in[1], h.eave_z), V(in[2], h.eave_z), V(in[3], h.eave_z)}, tex, O,
                   V(ax * rmpp, 0), V(ay * rmpp, 0), kMatRoof);
        // inner parapet walls face inwards: reverse the footprint order
        Poly rin(in.rbegin(), in.rend());
        F.walls(o, rin, h.eave_z, zt, h.wall_color * 0.95f, kMatWall);
        const cv::Vec3f rim = h.wall_color * 1.08f;
        for (int i = 0; i < 4; ++i)
          F.flat(o, {V(fp[i], zt), V(fp[(i + 1) % 4], zt), V(in[(i + 1) % 4], zt), V(in[i], zt)}, rim, kMatWall);
      } else {
        F.textured(o, {V(fp[0], h.eave_z), V(fp[1], h.eave_z), V(fp[2], h.eave_z), V(fp[3], h.eave_z)}, tex, O,
                   V(ax * rmpp, 0), V(ay * rmpp, 0), kMatRoof);
      }
      F.shadow(ground_shadows, fp, {V(fp[0], zt), V(fp[1], zt), V(fp[2], zt), V(fp[3], zt)}, 0);
    } else {
      const double hl = h.length / 2, hw = h.width / 2;
      if (h.roof == RoofType::Gable) {
        // long walls to the eaves, gable ends up to the ridge
        const Vec3 g0 = V(h.center - hl * ax, h.ridge_z), g1 = V(h.center + hl * ax, h.ridge_z);
        std::vector<Face> tmp;
        Object wl;
        F.walls(wl, fp, 0, h.eave_z, h.wall_color, kMatWall);
        // fp order: 0 (-l,-w), 1 (+l,-w), 2 (+l,+w), 3 (-l,+w); edges 1-2 and 3-0 are the gable ends
        for (int i = 0; i < 4; ++i) {
          Face f = wl.faces[i];
          if (i == 1) f.pts = {V(fp[1], 0), V(fp[2], 0), V(fp[2], h.eave_z), g1, V(fp[1], h.eave_z)};
          if (i == 3) f.pts = {V(fp[3], 0), V(fp[0], 0), V(fp[0], h.eave_z), g0, V(fp[3], h.eave_z)};
          o.faces.push_back(f);
        }
      } else {
        F.walls(o, fp, 0, h.eave_z, h.wall_color, kMatWall);
      }
      const auto planes = h.roof_faces();
      for (size_t pi = 0; pi < planes.size(); ++pi) {
        const auto& p = planes[pi];
        // texture x along the eave edge, y up the slope
        const Vec3 e = p[1] - p[0];
        const Vec3 ex = e / cv::norm(e);
        Vec3 up = FaceFactory::normal_of(p).cross(ex);
        if (up[2] < 0) up = -up;
        // origin: eave corner p[0] moved so that the whole face has positive texture coordinates
        Vec3 O = p[0];
        double smin = 0;
        for (const Vec3& q : p) smin = std::min(smin, (q - p[0]).dot(ex));
        O += smin * ex;
        const double fl = 0.6 * hl * (pi % 2);  // decorrelate the planes a little
        O -= fl * ex;
        F.textured(o, p, tex, O, ex * rmpp, up * rmpp, kMatRoof, true);
      }
      std::vector<Vec3> top;
      for (const auto& p : planes)
        for (const Vec3& q : p) top.push_back(q);
      F.shadow(ground_shadows, fp, top, 0);
      (void)hw;
    }
    o.update_bounds();
    objs.push_back(std::move(o));
    if (h.roof == RoofType::Flat) {
      Object rs;
      rs.sort_z = h.eave_z + 1e-4;
      roof_shadow_obj[hi] = static_cast<int>(objs.size());
      objs.push_back(std::move(rs));
    }
  }
  auto shadow_target = [&](double base_z, Pt at) -> std::pair<Object*, const HouseModel*> {
    if (base_z < 0.01) return {&ground_shadows, nullptr};
    for (size_t hi = 0; hi < w.houses.size(); ++hi) {
      const HouseModel& h = w.houses[hi];
      if (roof_shadow_obj[hi] >= 0 && std::abs(h.eave_z - base_z) < 1e-6 && point_in_polygon(h.footprint(), at))
        return {&objs[roof_shadow_obj[hi]], &h};
    }
    return {nullptr, nullptr};
  };
  auto cast = [&](double base_z, Pt at, const Poly& base, const std::vector<Vec3>& top) {
    auto [obj, house] = shadow_target(base_z, at);
    if (!obj) return;
    if (house) {
      const Poly in = rect_corners(house->center, house->length - 2 * house->parapet_w, house->width - 2 * house->parapet_w, house->yaw);
      F.shadow(*obj, base, top, base_z, &in);
    } else {
      F.shadow(*obj, base, top, base_z);
    }
  };

  // Nests.
  for (const NestModel& n : w.nests) {
    Object o;
    o.sort_z = n.top_z();
    const auto cr = n.corners();
    const Poly fp = rect_corners(n.center, n.length, n.width, n.yaw);
    const cv::Vec3f side = gray(r.uniform(205, 228));
    F.walls(o, fp, n.base_z, n.top_z(), side, kMatNest);
    const double lmpp = 0.003;
    const cv::Size ls(round16(n.length / lmpp), round16(n.width / lmpp));
    w.textures.push_back(make_texture(render_lid_texture(ls, r), lmpp));
    const Pt ax = axis_x(n.yaw), ay = axis_y(n.yaw);
    F.textured(o, {cr[4], cr[5], cr[6], cr[7]}, static_cast<int>(w.textures.size()) - 1, cr[4], V(ax * lmpp, 0), V(ay * lmpp, 0), kMatNest);
    const float s = F.shade(Vec3(0, 0, 1));
    const double z = n.top_z() + 0.0005;
    // lid rim (gap between lid and body)
    const double rim = 0.012;
    const Poly in = rect_corners(n.center, n.length - 2 * rim, n.width - 2 * rim, n.yaw);
    const cv::Vec3f rimc = gray(170);
    for (int i = 0; i < 4; ++i) {
      const Pt a = fp[i], b = fp[(i + 1) % 4], ia = in[i], ib = in[(i + 1) % 4];
      const Pt ma = a + (ia - a) * 0.5, mb = b + (ib - b) * 0.5;
      F.print(o, {V(ma, z), V(mb, z), V(ib, z), V(ia, z)}, rimc, kMatNest, s);
    }
    // seam between the two lid halves when the QR code sits on one half
    if (n.lid_seam) {
      const double sw = 0.006;
      F.print(o, {V(n.center - sw * ax - (n.width / 2 - rim) * ay, z), V(n.center + sw * ax - (n.width / 2 - rim) * ay, z),
                  V(n.center + sw * ax + (n.width / 2 - rim) * ay, z), V(n.center - sw * ax + (n.width / 2 - rim) * ay, z)},
              gray(120), kMatNest, s);
    }
    if (n.has_qr) {
      const double m = n.qr_side / n.qr.n;
      const Pt qx = axis_x(n.qr_yaw), qy = axis_y(n.qr_yaw);
      const Pt q0 = n.qr_center - 0.5 * n.qr_side * qx + 0.5 * n.qr_side * qy;  // top-left module corner
      const cv::Vec3f ink = gray(r.uniform(18, 40));
      const double zq = n.top_z() + 0.001;
      for (const auto& run : n.qr.runs()) {
        const Pt a = q0 + run.c0 * m * qx - run.row * m * qy;
        const Pt b = q0 + run.c1 * m * qx - run.row * m * qy;
        F.print(o, {V(a, zq), V(b, zq), V(b - m * qy, zq), V(a - m * qy, zq)}, ink, kMatQr, s);
      }
    }
    o.update_bounds();
    objs.push_back(std::move(o));
    cast(n.base_z, n.center, fp, {cr[4], cr[5], cr[6], cr[7]});
  }

  // Boxes.
  for (const BoxModel& b : w.boxes) {
    Object o;
    o.sort_z = b.base_z + b.height;
    const Poly fp = rect_corners(b.center, b.length, b.width, b.yaw);
    const auto cr = b.corners();
    F.walls(o, fp, b.base_z, b.base_z + b.height, b.side_color, b.material);
    const std::vector<Vec3> top = {cr[4], cr[5], cr[6], cr[7]};
    const Pt ax = axis_x(b.yaw), ay = axis_y(b.yaw);
    if (b.decoration == 2) {
      const double tm = 0.01;
      w.textures.push_back(make_texture(render_ribbed_texture(cv::Size(round16(b.length / tm), round16(b.width / tm)), b.top_color, 0.3 / tm, r), tm));
      F.textured(o, top, static_cast<int>(w.textures.size()) - 1, cr[4], V(ax * tm, 0), V(ay * tm, 0), b.material);
    } else {
      F.flat(o, top, b.top_color, b.material);
    }
    const float s = F.shade(Vec3(0, 0, 1));
    const double z = b.base_z + b.height + 0.001;
    if (b.decoration == 1) {  // fan: dark disc with a lighter hub
      const double fr = 0.36 * std::min(b.length, b.width);
      const Pt fc = b.center + 0.12 * b.length * ax;
      std::vector<Vec3> disc, hub;
      for (const Pt& p : circle_poly(fc, fr, 20)) disc.push_back(V(p, z));
      for (const Pt& p : circle_poly(fc, fr * 0.3, 12)) hub.push_back(V(p, z + 0.0005));
      F.print(o, disc, gray(45), b.material, s);
      F.print(o, hub, b.top_color * 0.8f, b.material, s);
    } else if (b.decoration == 3) {  // a lid seam
      const double sw = 0.01;
      F.print(o, {V(b.center - sw * ax - b.width / 2 * ay, z), V(b.center + sw * ax - b.width / 2 * ay, z),
                  V(b.center + sw * ax + b.width / 2 * ay, z), V(b.center - sw * ax + b.width / 2 * ay, z)},
              b.top_color * 0.6f, b.material, s);
    }
    o.update_bounds();
    objs.push_back(std::move(o));
    cast(b.base_z, b.center, fp, top);
  }

  // Tanks.
  for (const TankModel& t : w.tanks) {
    Object o;
    o.sort_z = t.base_z + t.height;
    Poly rim = circle_poly(t.center, t.radius, 16);
    F.walls(o, rim, t.base_z, t.base_z + t.height, t.color, kMatBox);
    std::vector<Vec3> top;
    for (const Pt& p : rim) top.push_back(V(p, t.base_z + t.height));
    F.flat(o, top, t.color * 1.03f, kMatBox);
    std::vector<Vec3> lid;
    for (const Pt& p : circle_poly(t.center, t.radius * 0.25, 10)) lid.push_back(V(p, t.base_z + t.height + 0.001));
    F.print(o, lid, t.color * 0.7f, kMatBox, F.shade(Vec3(0, 0, 1)));
    o.update_bounds();
    objs.push_back(std::move(o));
    cast(t.base_z, t.center, rim, top);
  }

  // Solar panels.
  if (!w.panels.empty()) {
    w.textures.push_back(make_texture(render_panel_texture(r), 0.01, 4));
    const int tex = static_cast<int>(w.textures.size()) - 1;
    for (const PanelArray& pa : w.panels) {
      const Pt ax = axis_x(pa.yaw), ay = axis_y(pa.yaw);
      const double depth = pa.panel_w * std::cos(pa.tilt), rise = pa.panel_w * std::sin(pa.tilt);
      const double L = pa.cols * (pa.panel_l + 0.05);
      for (int row = 0; row < pa.rows; ++row) {
        Object o;
        o.sort_z = pa.base_z + 0.2 + rise;
        const double v0 = -pa.rows * pa.panel_w + row * 2.0 * pa.panel_w;
        std::vector<Vec3> shadow_top;
        Poly base;
        for (int col = 0; col < pa.cols; ++col) {
          const double u0 = -L / 2 + col * (pa.panel_l + 0.05);
          const Pt a = pa.center + u0 * ax + v0 * ay, b = a + pa.panel_l * ax;
          const Pt c2 = b + depth * ay, d = a + depth * ay;
          const double zl = pa.base_z + 0.2, zh = zl + rise;
          const std::vector<Vec3> q = {V(a, zl), V(b, zl), V(c2, zh), V(d, zh)};
          const Vec3 up = (V(d, zh) - V(a, zl)) / pa.panel_w;
          F.textured(o, q, tex, V(d, zh), V(ax * 0.01 * (pa.panel_l / 1.76), 0), -up * 0.01 * (pa.panel_w / 1.12), kMatPanel);
          for (const Vec3& p : q) shadow_top.push_back(p);
          base.push_back(a);
          base.push_back(b);
        }
        o.update_bounds();
        objs.push_back(std::move(o));
        cast(pa.base_z, pa.center, Poly{}, shadow_top);
        (void)base;
      }
    }
  }

  // Cars.
  for (const CarModel& car : w.cars) {
    Object o;
    const bool van = car.length > 5.2;
    const double zb = van ? 1.9 : 0.85, zr = van ? 2.2 : 1.45;
    o.sort_z = zr;
    const Pt ax = axis_x(car.yaw), ay = axis_y(car.yaw);
    const Poly body = rect_corners(car.center, car.length, car.width, car.yaw);
    F.walls(o, body, 0.25, zb, car.color * 0.9f, kMatCar);
    std::vector<Vec3> top;
    for (const Pt& p : body) top.push_back(V(p, zb));
    F.flat(o, top, car.color, kMatCar);
    const Pt cc = car.center - (van ? -0.25 : 0.1) * car.length * ax;
    const Poly cab0 = rect_corners(cc, (van ? 0.75 : 0.58) * car.length, 0.9 * car.width, car.yaw);
    const Poly cab1 = rect_corners(cc - (van ? 0.0 : 0.03) * car.length * ax, (van ? 0.68 : 0.4) * car.length, 0.76 * car.width, car.yaw);
    const cv::Vec3f glass = bgr(48, 42, 38);
    for (int i = 0; i < 4; ++i) {
      const std::vector<Vec3> q = {V(cab0[i], zb + 0.002), V(cab0[(i + 1) % 4], zb + 0.002), V(cab1[(i + 1) % 4], zr), V(cab1[i], zr)};
      Face f;
      f.pts = q;
      Vec3 nrm = FaceFactory::normal_of(q);
      if (nrm[2] < 0) nrm = -nrm;
      f.normal = nrm;
      f.color = glass * F.shade(nrm) * 1.1f;
      f.material = kMatCar;
      f.cull = true;
      o.faces.push_back(f);
    }
    std::vector<Vec3> roof;
    for (const Pt& p : cab1) roof.push_back(V(p, zr));
    F.flat(o, roof, car.color * 1.02f, kMatCar);
    o.update_bounds();
    objs.push_back(std::move(o));
    std::vector<Vec3> st = top;
    st.insert(st.end(), roof.begin(), roof.end());
    F.shadow(ground_shadows, body, st, 0);
    (void)ay;
  }

  // Trees: a dark crown with many small leaf clumps on top, lit from the sun side.
  for (const TreeModel& t : w.trees) {
    Object o;
    o.sort_z = t.height;
    Rng tr(t.shape_seed);
    auto blob = [&](Pt c, double rad, int nv, double irregular) {
      Poly p;
      const double ph = tr.uniform(0, 2 * kPi);
      for (int i = 0; i < nv; ++i) {
        const double a = ph + 2 * kPi * i / nv;
        p.push_back(c + rad * tr.uniform(1 - irregular, 1.0) * Pt(std::cos(a), std::sin(a)));
      }
      return convex_hull(p);
    };
    const double zc = t.height * 0.8;
    // crown outline: union-like cluster of a few big lobes
    const int lobes = tr.integer(1, 3);
    std::vector<Vec3> shadow_pts;
    const Pt sun_xy(F.sun[0], F.sun[1]);
    const double sl = std::max(1e-6, std::hypot(sun_xy.x, sun_xy.y));
    const Pt sdir = sun_xy * (1.0 / sl);
    const float light_gain = static_cast<float>(F.dif * 1.6);
    for (int l = 0; l < lobes; ++l) {
      const Pt lc = t.center + (l == 0 ? Pt(0, 0) : t.radius * 0.45 * Pt(std::cos(tr.uniform(0, 2 * kPi)), std::sin(tr.uniform(0, 2 * kPi))));
      const double lr = t.radius * (l == 0 ? 1.0 : tr.uniform(0.55, 0.8));
      const Poly crown = blob(lc, lr, 20, 0.22);
      std::vector<Vec3> cz;
      for (const Pt& p : crown) cz.push_back(V(p, zc));
      F.print(o, cz, t.color * 0.55f, kMatTree, 1.f);
      for (const Vec3& q : cz) shadow_pts.push_back(q);
    }
    const int nb = std::max(8, std::min(40, static_cast<int>(t.radius * t.radius * 3.0)));
    for (int i = 0; i < nb; ++i) {
      const double a = tr.uniform(0, 2 * kPi), d = std::sqrt(tr.uniform()) * 0.8 * t.radius;
      const Pt off = d * Pt(std::cos(a), std::sin(a));
      const double br = t.radius * tr.uniform(0.14, 0.3);
      const Poly b = blob(t.center + off, br, 9, 0.3);
      const double dir = off.dot(sdir) / std::max(1e-6, t.radius);  // -1 .. 1
      const float g = static_cast<float>(0.72 + light_gain * 0.5 * (dir + 0.3) + tr.uniform(-0.12, 0.12));
      std::vector<Vec3> bz;
      const double zb = zc + (t.height - zc) * (1.0 - d / t.radius) * tr.uniform(0.6, 1.0);
      for (const Pt& p : b) bz.push_back(V(p, zb));
      F.print(o, bz, t.color * std::max(0.5f, std::min(1.5f, g)), kMatTree, 1.f);
    }
    o.update_bounds();
    objs.push_back(std::move(o));
    F.shadow(ground_shadows, Poly{}, shadow_pts, 0);
  }

  ground_shadows.update_bounds();
  for (Object& o : objs) o.update_bounds();
  w.objects.clear();
  if (!ground_shadows.faces.empty()) w.objects.push_back(std::move(ground_shadows));
  for (Object& o : objs)
    if (!o.faces.empty()) w.objects.push_back(std::move(o));
  std::stable_sort(w.objects.begin(), w.objects.end(), [](const Object& a, const Object& b) { return a.sort_z < b.sort_z; });
  return std::move(w_);
}

}  // namespace aerolite::synth
