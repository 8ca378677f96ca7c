// Geometry of the scene models: box corners, roof planes, bounds.
#include "scene_util.h"

namespace aerolite::synth {

using namespace scene;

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

}  // namespace aerolite::synth
