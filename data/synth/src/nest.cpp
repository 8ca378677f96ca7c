// The landing nest: its geometry, how its design / colour / marker are drawn (nest and marker
// families), and its faces. Every design is one box, so the Nest label (the box silhouette) is
// exact for all of them; the designs differ in proportions, wall bands and the top's look, and
// the marker always lies on the top plane, inside the deck.
#include "scene_util.h"
#include "aerolite/synth/textures.h"

namespace aerolite::synth {

using namespace scene;

namespace {

constexpr double kRim = 0.012;  // box design: gap between lid and body (metres)

struct DesignSpec {
  double len_lo, len_hi;      // long side (metres)
  double ratio_lo, ratio_hi;  // width / length
  double h_lo, h_hi;          // height (metres)
  double frame_lo, frame_hi;  // frame around the deck, share of the width
  double lower_band;          // walls: share of the height in the body colour (the rest: lid colour)
};
// The draw weights of an enum's values, one per value: a value added without a weight (which would
// never be drawn) fails the build here.
template <class E, size_t N>
std::vector<double> weights_of(const double (&w)[N]) {
  static_assert(N == static_cast<size_t>(E::kCount), "one weight per value of the enum");
  return std::vector<double>(w, w + N);
}

// Indexed by NestDesign. Sizes span the 0.6-2.5 m.
const DesignSpec kDesigns[] = {
    {0.6, 1.9, 0.46, 0.75, 0.30, 0.60, 0.00, 0.00, 1.00},  // box: closed box with lids
    {0.8, 2.0, 0.55, 0.90, 0.35, 0.75, 0.08, 0.15, 1.00},  // open: lid halves standing up along the long edges
    {0.6, 2.2, 0.85, 1.00, 0.08, 0.25, 0.04, 0.10, 0.60},  // pad: flat pad on a dark base
    {1.4, 2.5, 0.55, 0.85, 0.70, 1.30, 0.12, 0.22, 0.85},  // hangar: tall shelter, roof halves retracted
};
const std::vector<double> kDesignWeights = weights_of<NestDesign>({0.4, 0.2, 0.2, 0.2});
// Indexed by NestColor (BGR).
const cv::Vec3f kNestColors[] = {{224, 226, 228}, {150, 152, 156}, {40, 185, 232}, {42, 42, 45}};
const std::vector<double> kColorWeights = weights_of<NestColor>({0.5, 0.2, 0.15, 0.15});
// Indexed by MarkerKind: QR, the bordered grids (ArUco-, AprilTag-like), Data Matrix- and Aztec-like,
// the H pad and the ring target.
const std::vector<double> kMarkerWeights = weights_of<MarkerKind>({0.3, 0.12, 0.12, 0.12, 0.12, 0.11, 0.11});
const std::vector<double> kQrVersionWeights = {0.15, 0.45, 0.3, 0.1};

// Marker family: side as a share of the deck's short side, and the chances of what falls on it.
constexpr double kMarkerShareLo = 0.15, kMarkerShareHi = 0.70;
constexpr double kPShadow = 0.25, kPDebris = 0.15, kPGlare = 0.2, kPTilted = 0.2;
// Open design: the raised lid halves are half the width tall, at most this high; in landing videos
// lower than the touchdown height (0.22 m above the top), so the camera never enters them.
constexpr double kLidRaiseMax = 0.4, kLidRaiseMaxLanding = 0.18;

void sample_body(NestModel& n, Rng& r, const LookOptions& look, bool landing) {
  if (!look.on(Family::Nest)) {  // the original white closed box
    n.length = r.uniform(1.0, 1.7);
    n.width = n.length * r.uniform(0.46, 0.58);
    n.height = r.uniform(0.32, 0.6) * std::sqrt(n.length / 1.3);
    n.lid_color = gray(222);
    n.side_color = gray(r.uniform(205, 228));
    return;
  }
  n.design = static_cast<NestDesign>(look.pick(LookKey::Nest, kDesignWeights, r));
  const DesignSpec& d = kDesigns[static_cast<int>(n.design)];
  n.length = r.uniform(d.len_lo, d.len_hi);
  n.width = n.length * r.uniform(d.ratio_lo, d.ratio_hi);
  n.height = r.uniform(d.h_lo, d.h_hi);
  n.frame = n.width * r.uniform(d.frame_lo, d.frame_hi);
  if (n.design == NestDesign::Open) n.lid_raise = std::min(0.5 * n.width, landing ? kLidRaiseMaxLanding : kLidRaiseMax);
  n.color = static_cast<NestColor>(look.pick(LookKey::Color, kColorWeights, r));
  n.lid_color = vary(kNestColors[static_cast<int>(n.color)], r, 0.06);
  n.side_color = n.lid_color * static_cast<float>(r.uniform(0.88, 1.0));
  const double u = r.uniform();
  n.weathering = u * u;  // mostly clean, some heavily weathered
}

QrGrid make_marker(MarkerKind k, int qr_version, Rng& r) {
  switch (k) {
    case MarkerKind::Aruco: return make_aruco(r.integer(4, 6), r);
    case MarkerKind::AprilTag: return make_apriltag(r);
    case MarkerKind::DataMatrix: return make_datamatrix(2 * r.integer(5, 9), r);
    case MarkerKind::Aztec: return make_aztec(r.integer(1, 3), r);
    case MarkerKind::HPad: {
      const int n = 2 * r.integer(3, 6) + 1;
      return make_hpad(n, n >= 11 ? r.integer(1, 2) : 1);
    }
    case MarkerKind::Rings: return make_rings(2 * r.integer(3, 7) + 1);
    case MarkerKind::Qr: default: return make_qr(qr_version, r);
  }
}

// The original placement: a large QR code centred across the lid (on one half with a seam).
void place_marker_legacy(NestModel& n, Rng& r) {
  n.qr_side = std::min(n.width * r.uniform(0.68, 0.86), n.lid_seam ? 0.4 * n.length : 0.5 * n.length);
  const double along = n.lid_seam ? (r.chance(0.5) ? 0.25 : -0.25) * n.length
                                  : r.uniform(-1, 1) * std::max(0.0, 0.5 * n.length - 0.5 * n.qr_side - 0.06) * 0.4;
  n.qr_center = n.center + along * axis_x(n.yaw);
  n.qr_yaw = n.yaw + r.integer(0, 3) * kPi / 2;
  n.qr = make_qr(n.qr_version, r);
}

// Marker family: kind, 15-70 % of the deck, anywhere on it (the printed plate with its quiet
// zone inside the deck), sometimes rotated, shadowed, partly covered or under glare.
void place_marker(NestModel& n, Rng& r) {
  n.qr = make_marker(n.marker, n.qr_version, r);
  n.quiet = n.marker == MarkerKind::Qr ? r.integer(1, 4) : r.integer(1, 2);
  // Region: the deck, or one lid half when the box has a seam.
  const double rl = n.lid_seam ? 0.5 * n.length - kRim - 0.02 : n.deck_length();
  const double rw = n.deck_width();
  const double along0 = n.lid_seam ? (r.chance(0.5) ? 0.25 : -0.25) * n.length : 0;
  const double rot = r.chance(kPTilted) ? r.uniform(0, kPi / 2) : 0;
  const double ext = std::abs(std::cos(rot)) + std::abs(std::sin(rot));  // rotated square's extent / side
  const double plate = static_cast<double>(n.qr.n + 2 * n.quiet) / n.qr.n;
  // share of the deck's short side, smaller when the plate would not fit into the region
  const double deck = std::min(n.deck_length(), n.deck_width());
  n.qr_side = std::min(0.96 * std::min(rl, rw) / (plate * ext), deck * r.uniform(kMarkerShareLo, kMarkerShareHi));
  const double hp = 0.5 * n.qr_side * plate * ext;
  const Pt ax = axis_x(n.yaw), ay = axis_y(n.yaw);
  n.qr_center = n.center + (along0 + r.uniform(-1, 1) * std::max(0.0, 0.5 * rl - hp)) * ax +
                r.uniform(-1, 1) * std::max(0.0, 0.5 * rw - hp) * ay;
  n.qr_yaw = n.yaw + r.integer(0, 3) * kPi / 2 + rot;
  n.marker_shadow = r.chance(kPShadow);
  n.shadow_offset = r.uniform(-0.4, 0.4);
  n.shadow_width = r.uniform(0.1, 0.5);
  n.shadow_angle = r.uniform(0, kPi);
  n.debris = r.chance(kPDebris) ? r.integer(1, 3) : 0;
  n.glare = r.chance(kPGlare);
}

}  // namespace

// ------------------------------------------------------------------------------------------------
// Geometry

std::array<Vec3, 8> NestModel::corners() const {
  const Poly r = rect_corners(center, length, width, yaw);
  std::array<Vec3, 8> c;
  for (int i = 0; i < 4; ++i) {
    c[i] = V(r[i], base_z);
    c[i + 4] = V(r[i], top_z() + lid_raise);
  }
  return c;
}

std::array<Vec3, 4> NestModel::qr_corners() const {
  const Poly r = rect_corners(qr_center, qr_side, qr_side, qr_yaw);
  return {V(r[0], top_z()), V(r[1], top_z()), V(r[2], top_z()), V(r[3], top_z())};
}

Vec3 NestModel::target() const { return has_qr ? V(qr_center, top_z()) : V(center, top_z()); }

double NestModel::deck_length() const { return length - 2 * (design == NestDesign::Box ? kRim : frame); }
double NestModel::deck_width() const { return width - 2 * (design == NestDesign::Box ? kRim : frame); }

// ------------------------------------------------------------------------------------------------
// Layout

NestModel scene::sample_nest(Rng& r, const LookOptions& look, double grid_yaw, bool landing) {
  NestModel n;
  sample_body(n, r, look, landing);
  n.yaw = r.chance(0.65) ? grid_yaw + r.integer(0, 3) * kPi / 2 + deg2rad(r.normal(0, 2)) : r.uniform(0, 2 * kPi);
  n.lid_seam = n.design == NestDesign::Box && r.chance(0.5);
  n.qr_version = r.weighted(kQrVersionWeights) + 1;
  n.center = Pt(0, 0);
  if (!look.on(Family::Marker)) {
    place_marker_legacy(n, r);
    return n;
  }
  n.marker = static_cast<MarkerKind>(look.pick(LookKey::Marker, kMarkerWeights, r));
  place_marker(n, r);
  return n;
}

void scene::regenerate_marker(NestModel& n, Rng& r) { n.qr = make_marker(n.marker, n.qr_version, r); }

// ------------------------------------------------------------------------------------------------
// Faces

namespace {

void add_top_prints(Object& o, const NestModel& n, const FaceFactory& F) {
  const float s = F.shade(Vec3(0, 0, 1));
  const double z = n.top_z() + 0.0005;
  const Pt ax = axis_x(n.yaw), ay = axis_y(n.yaw);
  const Poly fp = rect_corners(n.center, n.length, n.width, n.yaw);
  if (n.design == NestDesign::Box) {  // lid rim (gap between lid and body)
    const Poly in = rect_corners(n.center, n.length - 2 * kRim, n.width - 2 * kRim, n.yaw);
    for (int i = 0; i < 4; ++i) {
      const Pt a = fp[i], b = fp[(i + 1) % 4], ia = in[i], ib = in[(i + 1) % 4];
      const Pt ma = a + (ia - a) * 0.5, mb = b + (ib - b) * 0.5;
      F.print(o, {V(ma, z), V(mb, z), V(ib, z), V(ia, z)}, n.lid_color * 0.77f, kMatNest, s);
    }
  }
  if (n.lid_seam) {  // seam between the two lid halves
    const double sw = 0.006, hw = n.width / 2 - kRim;
    F.print(o, {V(n.center - sw * ax - hw * ay, z), V(n.center + sw * ax - hw * ay, z), V(n.center + sw * ax + hw * ay, z),
                V(n.center - sw * ax + hw * ay, z)},
            n.lid_color * 0.55f, kMatNest, s);
  }
}

void add_marker(Object& o, const NestModel& n, const FaceFactory& F, Rng& r) {
  const float s = F.shade(Vec3(0, 0, 1));
  const double m = n.qr_side / n.qr.n;
  const Pt qx = axis_x(n.qr_yaw), qy = axis_y(n.qr_yaw);
  if (n.quiet > 0) {  // light printed plate around the symbol (quiet zone)
    const Poly plate = rect_corners(n.qr_center, n.qr_side + 2 * n.quiet * m, n.qr_side + 2 * n.quiet * m, n.qr_yaw);
    const double zp = n.top_z() + 0.0008;
    F.print(o, {V(plate[0], zp), V(plate[1], zp), V(plate[2], zp), V(plate[3], zp)}, gray(r.uniform(226, 246)), kMatNest, s);
  }
  const Pt q0 = n.qr_center - 0.5 * n.qr_side * qx + 0.5 * n.qr_side * qy;  // top-left module corner
  const cv::Vec3f ink = gray(r.uniform(18, 40));
  const double zq = n.top_z() + 0.001;
  for (const auto& run : n.qr.runs()) {
    const Pt a = q0 + run.c0 * m * qx - run.row * m * qy;
    const Pt b = q0 + run.c1 * m * qx - run.row * m * qy;
    F.print(o, {V(a, zq), V(b, zq), V(b - m * qy, zq), V(a - m * qy, zq)}, ink, kMatQr, s);
  }
  // Leaves / dirt lying on the marker (occlusion; the label stays the whole symbol square).
  static const cv::Vec3f kDebris[] = {{40, 90, 60}, {45, 80, 120}, {90, 100, 105}};
  for (int k = 0; k < n.debris; ++k) {
    const Pt c = n.qr_center + r.uniform(-0.45, 0.45) * n.qr_side * qx + r.uniform(-0.45, 0.45) * n.qr_side * qy;
    std::vector<Vec3> blob;
    for (const Pt& p : circle_poly(c, n.qr_side * r.uniform(0.04, 0.1), 7)) blob.push_back(V(p, n.top_z() + 0.0012));
    F.print(o, blob, kDebris[r.integer(0, 2)], kMatNest, s);
  }
}

// A shadow band across the marker (a mast or a railing next to the nest), clipped to the top.
void add_marker_shadow(std::vector<Object>& objs, const NestModel& n) {
  const Pt nrm = axis_y(n.shadow_angle);
  const Pt c = n.qr_center + n.shadow_offset * n.qr_side * nrm;
  const Poly band = clip_convex(rect_corners(c, 4 * n.qr_side, n.shadow_width * n.qr_side, n.shadow_angle),
                                rect_corners(n.center, n.length, n.width, n.yaw));
  if (band.size() < 3) return;
  Object o;
  o.sort_z = n.top_z() + 0.002;
  Face f;
  for (const Pt& p : band) f.pts.push_back(V(p, n.top_z() + 0.0015));
  f.shadow = true;
  o.faces.push_back(f);
  o.update_bounds();
  objs.push_back(std::move(o));
}

// Open design: the two lid halves standing up along the long edges (seen from both sides; their
// top edges are the silhouette box's top, so the Nest label stays the hull of corners()). Drawn
// after the deck, its marker and the marker's shadow band.
void add_raised_lids(std::vector<Object>& objs, const NestModel& n, const FaceFactory& F) {
  Object o;
  o.sort_z = n.top_z() + n.lid_raise;
  const Poly fp = rect_corners(n.center, n.length, n.width, n.yaw);
  const double z0 = n.top_z(), z1 = z0 + n.lid_raise;
  for (int e : {0, 2}) {  // fp edges 0-1 and 2-3 are the long sides
    const Pt a = fp[e], b = fp[e + 1];
    F.flat(o, {V(a, z0), V(b, z0), V(b, z1), V(a, z1)}, n.lid_color * 0.97f, kMatNest);
  }
  o.update_bounds();
  objs.push_back(std::move(o));
}

}  // namespace

void scene::add_nest_faces(const NestModel& n, const FaceFactory& F, World& w, Rng& r, std::vector<Object>& objs) {
  Object o;
  o.sort_z = n.top_z();
  const Poly fp = rect_corners(n.center, n.length, n.width, n.yaw);
  const DesignSpec& d = kDesigns[static_cast<int>(n.design)];
  const double zb = n.base_z + d.lower_band * n.height;
  const cv::Vec3f lower = n.design == NestDesign::Pad ? gray(70) : n.side_color;
  F.walls(o, fp, n.base_z, zb, lower, kMatNest);
  if (zb < n.top_z()) F.walls(o, fp, zb, n.top_z(), n.lid_color * 0.95f, kMatNest);
  const double lmpp = 0.003;
  const cv::Size ls(round16(n.length / lmpp), round16(n.width / lmpp));
  w.textures.push_back(make_texture(render_nest_top(n, ls, lmpp, r), lmpp));
  const Pt ax = axis_x(n.yaw), ay = axis_y(n.yaw);
  const double zt = n.top_z();
  const std::vector<Vec3> top = {V(fp[0], zt), V(fp[1], zt), V(fp[2], zt), V(fp[3], zt)};
  F.textured(o, top, static_cast<int>(w.textures.size()) - 1, top[0], V(ax * lmpp, 0), V(ay * lmpp, 0), kMatNest);
  add_top_prints(o, n, F);
  if (n.has_qr) add_marker(o, n, F, r);
  o.update_bounds();
  objs.push_back(std::move(o));
  if (n.has_qr && n.marker_shadow && F.shadows) add_marker_shadow(objs, n);
  if (n.lid_raise > 0) add_raised_lids(objs, n, F);
  if (!n.has_qr) return;
  if (n.glare && w.cond.lighting != Lighting::Night) {
    const Pt at = n.qr_center + r.uniform(-0.5, 0.5) * n.qr_side * ax + r.uniform(-0.5, 0.5) * n.qr_side * ay;
    w.glares.push_back({V(at, n.top_z()), n.qr_side * r.uniform(0.25, 0.6), static_cast<float>(r.uniform(0.3, 0.7))});
  }
}

}  // namespace aerolite::synth
