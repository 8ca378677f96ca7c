// Scene layout: what stands where (roads, houses, roof items, ground items, lights).
#include "scene_util.h"
#include "aerolite/synth/textures.h"

namespace aerolite::synth {

using namespace scene;

namespace {
// Ground family: how often each GroundKind is drawn (the scene's own mix most often).
const std::vector<double> kGroundWeights = {0.4, 0.1, 0.1, 0.08, 0.08, 0.1, 0.07, 0.07};
// Pitched roofs: chances of a solar array / a roof window per long roof plane, and of ridge tiles.
constexpr double kPSlopePanel = 0.3, kPSlopeWindow = 0.3, kPRidgeCap = 0.8;

// White box distractors (hard negatives): sizes and the darkest white.
struct WhiteBoxSpec {
  double len_lo, len_hi, h_lo, h_hi, gray_lo;
};
// Square-ish or elongated, never 1:2 like a nest; a lid seam on some.
void white_box(BoxModel& b, Rng& r, const WhiteBoxSpec& s) {
  b.length = r.uniform(s.len_lo, s.len_hi);
  b.width = b.length * (r.chance(0.6) ? r.uniform(0.75, 1.0) : r.uniform(0.25, 0.38));
  b.height = r.uniform(s.h_lo, s.h_hi);
  b.top_color = gray(r.uniform(s.gray_lo, 245));
  b.decoration = r.chance(0.3) ? 3 : 0;
}
}  // namespace

WorldBuilder::WorldBuilder(uint64_t seed, SceneType type, const Conditions& cond, const LookOptions& look)
    : w_(new World), rng_(seed) {
  w_->type = type;
  w_->cond = cond;
  w_->look = look;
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
  const bool varied = w_->look.on(Family::House);
  if (force_flat) {
    h.roof = RoofType::Flat;
  } else if (varied) {  // the scene's mix restricted to the allowed roof types (held-out protocol)
    h.roof = static_cast<RoofType>(w_->look.pick(LookKey::Roof, {p_flat, p_gable, std::max(0.0, 1 - p_flat - p_gable)}, r));
  } else {
    const double u = r.uniform();
    h.roof = u < p_flat ? RoofType::Flat : (u < p_flat + p_gable ? RoofType::Gable : RoofType::Hip);
  }
  // The first colours are the original look; the house family adds the rest (dark membranes,
  // light metal, slate, blue metal, sand-coloured tiles).
  static const cv::Vec3f flat_colors[] = {gray(150), gray(85), bgr(150, 160, 168), gray(205), bgr(120, 135, 140), gray(120),
                                          gray(58), bgr(185, 188, 192), bgr(100, 118, 145)};
  static const cv::Vec3f pitched_colors[] = {bgr(55, 85, 165), bgr(50, 68, 110), gray(82), bgr(125, 105, 85), bgr(45, 45, 140), bgr(75, 115, 70), bgr(160, 150, 140),
                                             gray(42), bgr(150, 95, 60), bgr(190, 194, 198), bgr(95, 160, 195)};
  static const cv::Vec3f wall_colors[] = {bgr(170, 190, 205), gray(212), gray(150), bgr(70, 90, 150), bgr(150, 175, 190), gray(185)};
  if (h.roof == RoofType::Flat) {
    h.roof_style = w_->type == SceneType::Industrial && r.chance(0.5) ? 4 : r.integer(0, 4);
    cv::Vec3f c = flat_colors[r.integer(0, varied ? 8 : 5)];
    if (h.roof_style == 3) c = gray(r.uniform(195, 220));
    if (h.roof_style == 4) c = r.chance(0.5) ? gray(r.uniform(150, 190)) : bgr(r.uniform(120, 160), r.uniform(110, 130), r.uniform(80, 100));
    h.roof_color = vary(c, r, 0.1);
    if (r.chance(w_->type == SceneType::Urban ? 0.75 : 0.45)) {
      h.parapet = r.uniform(0.25, 1.0);
      h.parapet_w = r.uniform(0.2, 0.35);
    }
  } else {
    h.roof_style = r.integer(0, 2);
    h.roof_color = vary(pitched_colors[r.integer(0, varied ? 10 : 6)], r, 0.12);
    const double pitch = deg2rad(w_->type == SceneType::Industrial ? r.uniform(8, 16) : r.uniform(18, varied ? 45 : 38));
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
  NestModel n = sample_nest(r, w.look, grid_yaw_, landing);
  n.has_qr = qr_printed[0];
  w.nests.push_back(n);
  if (n_nests >= 2) {
    NestModel m = n;
    const double gap = r.uniform(0.8, 2.5);
    m.center = n.center + (n.width + gap) * axis_y(n.yaw);
    m.qr_center = m.center + (n.qr_center - n.center);
    m.has_qr = qr_printed[1];
    regenerate_marker(m, r);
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
  for (const NestModel& m : w.nests) add_occ(rect_corners(m.center, m.length, m.width, m.yaw), m.top_z() + m.lid_raise, kONest);
}

bool WorldBuilder::populate(const PopulateOptions& opt) {
  World& w = *w_;
  Rng& r = rng_;
  Area area;
  if (!view_area(opt, area)) return false;
  add_roads(area);
  if (!add_houses(opt, area)) return false;
  // Ground family: the dominant ground material (fields belong to the scene's own mix).
  if (w.look.on(Family::Ground)) {
    w.ground_kind = static_cast<GroundKind>(w.look.pick(LookKey::Ground, kGroundWeights, r));
    w.ground_grain = r.uniform() < 0.3 ? 1.f : static_cast<float>(r.log_uniform(0.03, 1.0));
  }
  if (w.look.on(Family::House)) w.roof_grime = r.uniform() < 0.5 ? 0.f : static_cast<float>(r.uniform(0.05, 0.22));
  if (w.ground_kind == GroundKind::Mixed) add_fields(area);
  // Roof items on flat roofs, flush items on pitched ones.
  for (size_t i = 0; i < w.houses.size(); ++i) {
    add_roof_items(i, opt);
    if (w.look.on(Family::House)) add_slope_items(i);
  }
  if (w.look.on(Family::Ground)) {
    if (w.ground_kind == GroundKind::Water) add_water(area.c, area.box);
    add_decoy_pads(area.c, area.box);
  }
  add_ground_items(opt, area);
  add_lights(opt, area.poly);
  return true;
}

// Still mode: the ground footprint of the view; landing mode: the region to fill.
bool WorldBuilder::view_area(const PopulateOptions& opt, Area& a) const {
  if (!opt.view) {
    a.poly = rect_corners(opt.region_center, 2 * opt.region_half, 2 * opt.region_half, 0);
  } else {
    std::vector<Vec3> fp;
    if (!opt.view->footprint(0, fp)) return false;
    for (const Vec3& p : fp) a.poly.push_back(Pt(p[0], p[1]));
    a.poly = convex_hull(a.poly);
  }
  a.box = polygon_bounds(a.poly);
  a.m2 = polygon_area(a.poly);
  a.c = Pt(a.box.x + a.box.width / 2, a.box.y + a.box.height / 2);
  a.half = 0.5 * std::max(a.box.width, a.box.height);
  return true;
}

Pt WorldBuilder::random_in(const Area& a, double grow) {
  return Pt(a.c.x + rng_.uniform(-0.5, 0.5) * a.box.width * grow, a.c.y + rng_.uniform(-0.5, 0.5) * a.box.height * grow);
}

void WorldBuilder::add_roads(const Area& area) {
  World& w = *w_;
  Rng& r = rng_;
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
      const double off = r.uniform(-0.8, 0.8) * area.half;
      const Pt c0 = area.c + off * nrm;
      switch (w.type) {
        case SceneType::Urban: rd.width = r.uniform(7, 12); rd.sidewalk = r.uniform(1.5, 3.0); break;
        case SceneType::Suburban: rd.width = r.uniform(5, 7); rd.sidewalk = r.chance(0.5) ? r.uniform(1.2, 2) : 0; break;
        case SceneType::Industrial: rd.width = r.uniform(7, 10); break;
        case SceneType::Rural: rd.width = r.uniform(3, 6); rd.dirt = r.chance(0.65); break;
      }
      rd.center_line = !rd.dirt && rd.width > 5.5;
      rd.a = c0 - 1.6 * area.half * d;
      rd.b = c0 + 1.6 * area.half * d;
      const Poly strip = rect_corners(c0, 3.2 * area.half, rd.width + 2 * rd.sidewalk, dir);
      const Poly grown = rect_corners(c0, 3.2 * area.half, rd.width + 2 * rd.sidewalk + 2.0, dir);
      if (!free_xy(grown, kOHouse | kOPad | kONest)) continue;
      w.roads.push_back(rd);
      add_occ(strip, 0, kORoad);
      break;
    }
  }
}

// Still mode: exactly the planned number of visible houses (false when they cannot be placed);
// landing mode: a neighbourhood.
bool WorldBuilder::add_houses(const PopulateOptions& opt, const Area& area) {
  World& w = *w_;
  Rng& r = rng_;
  const bool landing = opt.view == nullptr;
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
      for (int attempt = 0; attempt < 80 && !ok; ++attempt) ok = try_house(random_in(area, 1.15), house_yaw());
      if (!ok) return false;
    }
  } else {
    int n = opt.landing_houses;
    if (n < 0) {
      const double per = w.type == SceneType::Urban ? 700 : w.type == SceneType::Suburban ? 800
                        : w.type == SceneType::Industrial ? 1800 : 3500;
      n = static_cast<int>(area.m2 / per * r.uniform(0.6, 1.3));
    }
    for (int k = 0; k < n; ++k)
      for (int attempt = 0; attempt < 40; ++attempt)
        if (try_house(random_in(area, 1.0), house_yaw())) break;
  }
  return true;
}

// Crop fields (rural / some suburban), drawn into the ground texture.
void WorldBuilder::add_fields(const Area& area) {
  World& w = *w_;
  Rng& r = rng_;
  if (w.type == SceneType::Rural || (w.type == SceneType::Suburban && r.chance(0.2))) {
    const int nf = r.integer(2, 5);
    static const cv::Vec3f crops[] = {bgr(60, 125, 85), bgr(75, 140, 118), bgr(90, 158, 182), bgr(68, 88, 110), bgr(58, 76, 96)};
    for (int i = 0; i < nf; ++i) {
      Field f;
      const double yaw = grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2);
      f.rect = rect_corners(random_in(area, 1.2), r.uniform(20, 60), r.uniform(15, 40), yaw);
      f.row_dir = yaw + (r.chance(0.5) ? 0 : kPi / 2);
      f.row_spacing = r.uniform(0.6, 1.2);
      f.c1 = vary(crops[r.integer(0, 4)], r, 0.1);
      f.c2 = f.c1 * static_cast<float>(r.uniform(0.75, 0.9));
      w.fields.push_back(f);
    }
  }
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
      } else {
        white_box(b, r, {0.7, 1.8, 0.4, 1.2, 215});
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


void WorldBuilder::add_slope_items(size_t hi) {
  const HouseModel& h = w_->houses[hi];
  if (h.roof == RoofType::Flat) return;
  Rng& r = rng_;
  const int house = static_cast<int>(hi);
  const bool cap = r.chance(kPRidgeCap);
  for (int plane = 0; plane < 2; ++plane) {  // the two long planes (gable and hip)
    if (cap) w_->slope_items.push_back({house, plane, 0.01, 0.99, 0.93, 1.0, SlopeKind::RidgeCap});
    if (r.chance(kPSlopePanel)) {
      const double u0 = r.uniform(0.2, 0.45), v0 = r.uniform(0.12, 0.3);
      w_->slope_items.push_back({house, plane, u0, u0 + r.uniform(0.15, 0.35), v0, v0 + r.uniform(0.25, 0.5), SlopeKind::Panel});
    } else if (r.chance(kPSlopeWindow)) {
      const double u0 = r.uniform(0.25, 0.7), v0 = r.uniform(0.2, 0.55);
      w_->slope_items.push_back({house, plane, u0, u0 + r.uniform(0.05, 0.1), v0, v0 + r.uniform(0.12, 0.22), SlopeKind::Window});
    }
  }
}

// Ponds (ground "water"): irregular convex blobs away from houses, roads, lots, the pad and the nests.
void WorldBuilder::add_water(const Pt& c, const cv::Rect2d& ab) {
  Rng& r = rng_;
  const int n = r.integer(1, 2);
  for (int k = 0; k < n; ++k)
    for (int attempt = 0; attempt < 10; ++attempt) {
      const Pt at(c.x + r.uniform(-0.5, 0.5) * ab.width, c.y + r.uniform(-0.5, 0.5) * ab.height);
      // smaller on every retry, so that a pond fits between roads and lots
      const double rad = r.uniform(0.15, 0.4) * std::pow(0.75, attempt) * std::max(ab.width, ab.height);
      Poly p;
      for (int i = 0; i < 14; ++i)
        p.push_back(at + rad * r.uniform(0.75, 1.0) * Pt(std::cos(2 * kPi * i / 14), std::sin(2 * kPi * i / 14)));
      p = convex_hull(p);
      if (!free_xy(p, kOHouse | kORoad | kOPad | kONest | kOLot | kOWater)) continue;
      w_->water.push_back(p);
      add_occ(p, 0, kOWater);
      break;
    }
}

// Hard negatives: landing pads with markings but no nest and no marker (never labelled).
void WorldBuilder::add_decoy_pads(const Pt& c, const cv::Rect2d& ab) {
  Rng& r = rng_;
  const int n = r.chance(0.4) ? r.integer(1, 2) : 0;
  for (int k = 0; k < n; ++k)
    for (int attempt = 0; attempt < 10; ++attempt) {
      Pad pad;
      pad.size = r.uniform(1.5, 5);
      pad.yaw = grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2) + deg2rad(r.normal(0, 3));
      pad.center = Pt(c.x + r.uniform(-0.5, 0.5) * ab.width, c.y + r.uniform(-0.5, 0.5) * ab.height);
      pad.rect = rect_corners(pad.center, pad.size, pad.size, pad.yaw);
      pad.marking = r.integer(0, 2);
      if (!free_xy(rect_corners(pad.center, pad.size + 2, pad.size + 2, pad.yaw), kOHouse | kORoad | kOPad | kONest | kOLot | kOWater))
        continue;
      w_->pads.push_back(pad);
      add_occ(pad.rect, 0, kOPad);
      break;
    }
}

// Cars, parking lots, white boxes / containers and trees on the ground.
void WorldBuilder::add_ground_items(const PopulateOptions& opt, const Area& area) {
  add_parking_lot(opt, area);
  add_road_cars(opt, area);
  add_ground_boxes(opt, area);
  add_trees(opt, area);
}

void WorldBuilder::add_car(const PopulateOptions& opt, Pt c, double yaw) {
  World& w = *w_;
  Rng& r = rng_;
  static const cv::Vec3f car_colors[] = {gray(228), gray(215), gray(180), gray(120), gray(38), bgr(95, 55, 30),
                                         bgr(40, 40, 170), bgr(150, 165, 175), bgr(60, 90, 60), gray(150)};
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
  if (!free_xy(rect_corners(c, car.length + 0.4, car.width + 0.3, yaw), kOHouse | kOPad | kONest | kOCar | kOBox | kOWater)) return;
  if (!free_xy(rect_corners(c, car.length + 3, car.width + 3, yaw), kONest | kOPad)) return;
  std::vector<Vec3> pts;
  for (const Pt& p : fp) pts.push_back(V(p, top));
  if (!view_clear(pts, opt, false)) return;
  w.cars.push_back(car);
  add_occ(fp, top, kOCar);
}

// A parking lot with cars (industrial / urban mostly).
void WorldBuilder::add_parking_lot(const PopulateOptions& opt, const Area& area) {
  World& w = *w_;
  Rng& r = rng_;
  const double p_lot = w.type == SceneType::Industrial ? 0.6 : w.type == SceneType::Urban ? 0.35 : 0.08;
  if (r.chance(p_lot)) {
    for (int attempt = 0; attempt < 10; ++attempt) {
      ParkingLot lot;
      lot.yaw = grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2);
      lot.length = r.uniform(15, 40);
      lot.width = r.uniform(13, 17);
      lot.center = Pt(area.c.x + r.uniform(-0.5, 0.5) * area.box.width, area.c.y + r.uniform(-0.5, 0.5) * area.box.height);
      const Poly fp = rect_corners(lot.center, lot.length, lot.width, lot.yaw);
      if (!free_xy(rect_corners(lot.center, lot.length + 2, lot.width + 2, lot.yaw), kOHouse | kORoad | kOPad | kONest | kOWater)) continue;
      w.lots.push_back(lot);
      add_occ(fp, 0, kOLot);
      const Pt ax = axis_x(lot.yaw), ay = axis_y(lot.yaw);
      const double occ = r.uniform(0.3, 0.9) * opt.distractor_density;
      for (int side = -1; side <= 1; side += 2)
        for (double s = -lot.length / 2 + 1.6; s <= lot.length / 2 - 1.3; s += 2.6)
          if (r.chance(occ))
            add_car(opt, lot.center + s * ax + side * (lot.width / 2 - 2.6 + r.uniform(-0.2, 0.2)) * ay,
                    lot.yaw + kPi / 2 + (r.chance(0.5) ? kPi : 0) + deg2rad(r.normal(0, 2)));
      break;
    }
  }
}

// Cars driving or parked on the roads.
void WorldBuilder::add_road_cars(const PopulateOptions& opt, const Area& area) {
  World& w = *w_;
  Rng& r = rng_;
  for (const Road& rd : w.roads) {
    if (rd.dirt && r.chance(0.7)) continue;
    const double len = std::hypot(rd.b.x - rd.a.x, rd.b.y - rd.a.y);
    const Pt d = (rd.b - rd.a) * (1.0 / len), n(-d.y, d.x);
    const double spacing = (w.type == SceneType::Urban ? 14 : 30) / std::max(0.2, opt.distractor_density);
    for (double t = r.uniform(0, spacing); t < len; t += r.uniform(0.5, 1.5) * spacing) {
      const Pt c = rd.a + t * d;
      if (!point_in_polygon(rect_corners(area.c, area.box.width * 1.3, area.box.height * 1.3, 0), c)) continue;
      const bool parked = w.type == SceneType::Urban && r.chance(0.5) && rd.width > 8;
      const int lane = r.chance(0.5) ? 1 : -1;
      const double off = parked ? lane * (rd.width / 2 - 1.2) : lane * rd.width / 4;
      add_car(opt, c + off * n, std::atan2(d.y, d.x) + (lane > 0 ? kPi : 0) + deg2rad(r.normal(0, 1.5)));
    }
  }
}

// White boxes (hard negatives) and shipping containers on the ground.
void WorldBuilder::add_ground_boxes(const PopulateOptions& opt, const Area& area) {
  World& w = *w_;
  Rng& r = rng_;
  int nb = 0;
  switch (w.type) {
    case SceneType::Industrial: nb = r.integer(1, 6); break;
    case SceneType::Urban: nb = r.integer(0, 2); break;
    default: nb = r.integer(0, 2); break;
  }
  nb = static_cast<int>(std::lround(nb * opt.distractor_density * std::min(2.0, area.m2 / 1500.0 + 0.3)));
  for (int k = 0; k < nb; ++k) {
    for (int attempt = 0; attempt < 12; ++attempt) {
      BoxModel b;
      b.center = Pt(area.c.x + r.uniform(-0.55, 0.55) * area.box.width, area.c.y + r.uniform(-0.55, 0.55) * area.box.height);
      b.yaw = r.chance(0.7) ? grid_yaw_ + (r.chance(0.5) ? 0 : kPi / 2) : r.uniform(0, kPi);
      if (w.type == SceneType::Industrial && r.chance(0.45)) {  // shipping container
        b.length = r.chance(0.5) ? 6.06 : 12.2; b.width = 2.44; b.height = 2.6;
        static const cv::Vec3f cc[] = {gray(225), bgr(40, 60, 160), bgr(140, 90, 40), bgr(60, 120, 60), gray(140)};
        b.top_color = vary(cc[r.integer(0, 4)], r, 0.06);
        b.decoration = 2;
      } else {
        white_box(b, r, {0.8, 2.6, 0.5, 1.6, 210});
      }
      b.side_color = b.top_color * 0.93f;
      const Poly fp = rect_corners(b.center, b.length, b.width, b.yaw);
      if (!height_ok(fp, b.height, opt)) continue;
      if (!free_xy(rect_corners(b.center, b.length + 1, b.width + 1, b.yaw), kOHouse | kORoad | kOCar | kOBox | kOLot | kOWater)) continue;
      if (!free_xy(rect_corners(b.center, b.length + 4, b.width + 4, b.yaw), kONest | kOPad)) continue;
      const auto bc = b.corners();
      if (!view_clear(std::vector<Vec3>(bc.begin(), bc.end()), opt, false)) continue;
      w.boxes.push_back(b);
      add_occ(fp, b.height, kOBox);
      break;
    }
  }
}

// Trees, partly in clusters.
void WorldBuilder::add_trees(const PopulateOptions& opt, const Area& area) {
  World& w = *w_;
  Rng& r = rng_;
  const bool landing = opt.view == nullptr;
  double density = 0;
  switch (w.type) {
    case SceneType::Urban: density = 0.0015; break;
    case SceneType::Suburban: density = 0.005; break;
    case SceneType::Industrial: density = 0.0007; break;
    case SceneType::Rural: density = 0.003; break;
  }
  const int nt = std::min(landing ? 250 : 60, static_cast<int>(area.m2 * density * r.uniform(0.3, 1.6) * opt.distractor_density));
  std::vector<Pt> clusters;
  for (int i = 0; i < 4; ++i) clusters.push_back(Pt(area.c.x + r.uniform(-0.6, 0.6) * area.box.width, area.c.y + r.uniform(-0.6, 0.6) * area.box.height));
  static const cv::Vec3f tree_colors[] = {bgr(48, 88, 52), bgr(55, 105, 70), bgr(40, 75, 50), bgr(62, 112, 88), bgr(45, 100, 140)};
  for (int k = 0; k < nt; ++k) {
    for (int attempt = 0; attempt < 6; ++attempt) {
      TreeModel t;
      t.center = r.chance(0.5) ? clusters[r.integer(0, 3)] + Pt(r.normal(0, 8), r.normal(0, 8))
                               : Pt(area.c.x + r.uniform(-0.6, 0.6) * area.box.width, area.c.y + r.uniform(-0.6, 0.6) * area.box.height);
      t.radius = r.uniform(1.2, 4.0);
      t.height = std::max(t.radius * 1.3, r.uniform(3, 12));
      t.color = vary(tree_colors[r.weighted({0.3, 0.25, 0.25, 0.15, 0.05})], r, 0.1);
      t.shape_seed = r.next();
      const Poly fp = circle_poly(t.center, t.radius, 8);
      if (!height_ok(fp, t.height, opt)) continue;
      if (!free_xy(circle_poly(t.center, t.radius + 0.8, 8), kOHouse | kOPad | kONest | kOCar | kOBox | kOLot | kOWater)) continue;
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

}  // namespace aerolite::synth
