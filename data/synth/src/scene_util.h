// Internal helpers of the scene code (layout.cpp, models.cpp, nest.cpp, faces.cpp): small vector
// and colour helpers, and FaceFactory, which turns model surfaces into shaded faces.
#pragma once

#include "aerolite/synth/world.h"

#include <algorithm>
#include <cmath>

namespace aerolite::synth::scene {

inline Vec3 V(Pt p, double z) { return {p.x, p.y, z}; }
inline Pt axis_x(double yaw) { return {std::cos(yaw), std::sin(yaw)}; }
inline Pt axis_y(double yaw) { return {-std::sin(yaw), std::cos(yaw)}; }
inline cv::Vec3f gray(double v) { return cv::Vec3f(static_cast<float>(v), static_cast<float>(v), static_cast<float>(v)); }
inline cv::Vec3f bgr(double b, double g, double r) { return cv::Vec3f(static_cast<float>(b), static_cast<float>(g), static_cast<float>(r)); }
inline cv::Vec3f vary(const cv::Vec3f& c, Rng& rng, double a) {
  const double g = rng.uniform(1 - a, 1 + a);
  return cv::Vec3f(static_cast<float>(c[0] * g * rng.uniform(1 - a / 3, 1 + a / 3)), static_cast<float>(c[1] * g),
                   static_cast<float>(c[2] * g * rng.uniform(1 - a / 3, 1 + a / 3)));
}
inline int round16(double v) { return std::max(16, static_cast<int>(std::ceil(v / 16.0)) * 16); }
inline double dist_to_poly(const Poly& p, Pt q) {
  if (point_in_polygon(p, q)) return 0;
  double d = 1e300;
  for (size_t i = 0; i < p.size(); ++i) d = std::min(d, point_segment_distance(q, p[i], p[(i + 1) % p.size()]));
  return d;
}
inline Poly circle_poly(Pt c, double r, int n = 12) {
  Poly p;
  for (int i = 0; i < n; ++i) p.push_back(c + r * Pt(std::cos(2 * kPi * i / n), std::sin(2 * kPi * i / n)));
  return p;
}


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


// nest.cpp: draws a nest's body, design, colour and marker (on the lid, centre at the origin);
// a second nest of a pair gets its own marker pattern; the nest's faces and glare.
NestModel sample_nest(Rng& r, const LookOptions& look, double grid_yaw, bool landing);
void regenerate_marker(NestModel& n, Rng& r);
void add_nest_faces(const NestModel& n, const FaceFactory& F, World& w, Rng& r, std::vector<Object>& objs);

}  // namespace aerolite::synth::scene
