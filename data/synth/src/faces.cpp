// Conversion of the scene models to textured, shaded 3D faces (WorldBuilder::build).
#include "scene_util.h"
#include "aerolite/synth/textures.h"

#include <opencv2/imgproc.hpp>

namespace aerolite::synth {

using namespace scene;

namespace {

// Snow lying on a roof (ground family "snow"): the roof's texture shows through faintly.
void cover_with_snow(cv::Mat& roof) {
  cv::Mat snow(roof.size(), roof.type(), cv::Scalar(236, 232, 228));
  cv::addWeighted(roof, 0.3, snow, 0.7, 0, roof);
}

// Point (u, v) of a roof plane: bilinear between the eave edge p0 -> p1 and the ridge edge
// p3 -> p2 (a hip end triangle has p3 == p2), so 0 <= u, v <= 1 stays inside the plane.
Vec3 plane_point(const std::vector<Vec3>& p, double u, double v) {
  const Vec3 top0 = p.size() > 3 ? p[3] : p[2];
  const Vec3 a = p[0] + u * (p[1] - p[0]), b = top0 + u * (p[2] - top0);
  return a + v * (b - a);
}

// Flush items on a pitched roof plane, lifted a little along the plane normal and culled with it.
void add_slope_item(Object& o, const SlopeItem& it, const HouseModel& h, const FaceFactory& F) {
  const auto p = h.roof_faces()[static_cast<size_t>(it.plane)];
  Vec3 nrm = FaceFactory::normal_of(p);
  if (nrm[2] < 0) nrm = -nrm;
  auto quad = [&](double u0, double u1, double v0, double v1, double lift) {
    std::vector<Vec3> q = {plane_point(p, u0, v0), plane_point(p, u1, v0), plane_point(p, u1, v1), plane_point(p, u0, v1)};
    for (Vec3& x : q) x += lift * nrm;
    if (FaceFactory::normal_of(q)[2] < 0) std::reverse(q.begin(), q.end());
    return q;
  };
  switch (it.kind) {
    case SlopeKind::RidgeCap:
      F.flat(o, quad(it.u0, it.u1, it.v0, it.v1, 0.01), h.roof_color * 0.6f, kMatRoof, true);
      break;
    case SlopeKind::Panel:
      F.flat(o, quad(it.u0, it.u1, it.v0, it.v1, 0.03), bgr(175, 175, 178), kMatPanel, true);
      F.flat(o, quad(it.u0 + 0.004, it.u1 - 0.004, it.v0 + 0.01, it.v1 - 0.01, 0.035), bgr(88, 50, 34), kMatPanel, true);
      break;
    case SlopeKind::Window: {
      const double du = 0.15 * (it.u1 - it.u0), dv = 0.15 * (it.v1 - it.v0);
      F.flat(o, quad(it.u0, it.u1, it.v0, it.v1, 0.03), gray(205), kMatPanel, true);
      F.flat(o, quad(it.u0 + du, it.u1 - du, it.v0 + dv, it.v1 - dv, 0.035), bgr(72, 64, 58), kMatPanel, true);
      break;
    }
  }
}

// Turns the models of a world into objects of faces, in painter's order, with their shadows.
class FaceBuilder {
 public:
  FaceBuilder(World& w, Rng& r, double detail_mpp) : w(w), r(r), detail_mpp(detail_mpp), roof_shadow_obj(w.houses.size(), -1) {
    setup_factory(w.cond);
    ground_shadows.sort_z = 0.0005;
  }
  void ground(double x0, double y0, double x1, double y1, double ground_mpp);
  void houses();
  void nests();
  void boxes();
  void tanks();
  void panels();
  void cars();
  void trees();
  void finish();

 private:
  void setup_factory(const Conditions& c);
  void flat_house(Object& o, const HouseModel& h, int tex, double rmpp);
  void pitched_house(Object& o, size_t hi, int tex, double rmpp);
  // Where the shadow of something standing at height base_z at `at` falls: the ground, or the
  // shadow object of the flat roof it stands on (with that house, to clip to the roof).
  std::pair<Object*, const HouseModel*> shadow_target(double base_z, Pt at);
  void cast(double base_z, Pt at, const Poly& base, const std::vector<Vec3>& top);

  World& w;
  Rng& r;
  double detail_mpp;
  FaceFactory F;
  Object ground_shadows;
  std::vector<Object> objs;
  std::vector<int> roof_shadow_obj;  // per house: index of its roof shadow object in objs, or -1
};

void FaceBuilder::setup_factory(const Conditions& c) {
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
}

void FaceBuilder::ground(double x0, double y0, double x1, double y1, double ground_mpp) {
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
}

void FaceBuilder::houses() {
  for (size_t hi = 0; hi < w.houses.size(); ++hi) {
    const HouseModel& h = w.houses[hi];
    Object o;
    o.sort_z = h.eave_z;
    // one roof texture for all planes, at the detail resolution (capped at ~1024 texels)
    const double rmpp = std::max(detail_mpp, std::max(h.length, h.width) * 1.2 / 1024.0);
    const double tex_l = h.length + 2 * h.overhang + 0.5, tex_w = std::max(h.width + 2 * h.overhang + 0.5, tex_l);
    const cv::Size ts(round16(tex_l / rmpp), round16((h.roof == RoofType::Flat ? h.width + 0.5 : tex_w) / rmpp));
    cv::Mat roof = render_roof_texture(h, ts, rmpp, r);
    add_roof_grime(roof, rmpp, w.roof_grime, r);
    if (w.ground_kind == GroundKind::Snow) cover_with_snow(roof);
    w.textures.push_back(make_texture(roof, rmpp));
    const int tex = static_cast<int>(w.textures.size()) - 1;
    if (h.roof == RoofType::Flat) flat_house(o, h, tex, rmpp);
    else pitched_house(o, hi, tex, rmpp);
    o.update_bounds();
    objs.push_back(std::move(o));
    if (h.roof == RoofType::Flat) {
      Object rs;
      rs.sort_z = h.eave_z + 1e-4;
      roof_shadow_obj[hi] = static_cast<int>(objs.size());
      objs.push_back(std::move(rs));
    }
  }
}

// Walls to the parapet top, the roof surface, inner parapet walls and their rim.
void FaceBuilder::flat_house(Object& o, const HouseModel& h, int tex, double rmpp) {
  const Poly fp = h.footprint();
  const Pt ax = axis_x(h.yaw), ay = axis_y(h.yaw);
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
}

// Walls (gable ends up to the ridge), textured roof planes, flush slope items.
void FaceBuilder::pitched_house(Object& o, size_t hi, int tex, double rmpp) {
  const HouseModel& h = w.houses[hi];
  const Poly fp = h.footprint();
  const Pt ax = axis_x(h.yaw);
  const double hl = h.length / 2;
  if (h.roof == RoofType::Gable) {
    // long walls to the eaves, gable ends up to the ridge
    const Vec3 g0 = V(h.center - hl * ax, h.ridge_z), g1 = V(h.center + hl * ax, h.ridge_z);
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
  for (const SlopeItem& it : w.slope_items)
    if (it.house == static_cast<int>(hi)) add_slope_item(o, it, h, F);
  std::vector<Vec3> top;
  for (const auto& p : planes)
    for (const Vec3& q : p) top.push_back(q);
  F.shadow(ground_shadows, fp, top, 0);
}

std::pair<Object*, const HouseModel*> FaceBuilder::shadow_target(double base_z, Pt at) {
  if (base_z < 0.01) return {&ground_shadows, nullptr};
  for (size_t hi = 0; hi < w.houses.size(); ++hi) {
    const HouseModel& h = w.houses[hi];
    if (roof_shadow_obj[hi] >= 0 && std::abs(h.eave_z - base_z) < 1e-6 && point_in_polygon(h.footprint(), at))
      return {&objs[roof_shadow_obj[hi]], &h};
  }
  return {nullptr, nullptr};
}

void FaceBuilder::cast(double base_z, Pt at, const Poly& base, const std::vector<Vec3>& top) {
  auto [obj, house] = shadow_target(base_z, at);
  if (!obj) return;
  if (house) {
    const Poly in = rect_corners(house->center, house->length - 2 * house->parapet_w, house->width - 2 * house->parapet_w, house->yaw);
    F.shadow(*obj, base, top, base_z, &in);
  } else {
    F.shadow(*obj, base, top, base_z);
  }
}

void FaceBuilder::nests() {
  // Nests.
  for (const NestModel& n : w.nests) {
    add_nest_faces(n, F, w, r, objs);
    const auto cr = n.corners();
    cast(n.base_z, n.center, rect_corners(n.center, n.length, n.width, n.yaw), {cr[4], cr[5], cr[6], cr[7]});
  }
}

void FaceBuilder::boxes() {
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
}

void FaceBuilder::tanks() {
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
}

void FaceBuilder::panels() {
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
}

void FaceBuilder::cars() {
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
}

void FaceBuilder::trees() {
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
}

void FaceBuilder::finish() {
  ground_shadows.update_bounds();
  for (Object& o : objs) o.update_bounds();
  w.objects.clear();
  if (!ground_shadows.faces.empty()) w.objects.push_back(std::move(ground_shadows));
  for (Object& o : objs)
    if (!o.faces.empty()) w.objects.push_back(std::move(o));
  std::stable_sort(w.objects.begin(), w.objects.end(), [](const Object& a, const Object& b) { return a.sort_z < b.sort_z; });
}

}  // namespace

std::unique_ptr<World> WorldBuilder::build(double x0, double y0, double x1, double y1, double ground_mpp, double detail_mpp) {
  FaceBuilder b(*w_, rng_, detail_mpp);
  b.ground(x0, y0, x1, y1, ground_mpp);
  b.houses();
  b.nests();
  b.boxes();
  b.tanks();
  b.panels();
  b.cars();
  b.trees();
  b.finish();
  return std::move(w_);
}

}  // namespace aerolite::synth
