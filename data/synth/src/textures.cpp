#include "aerolite/synth/textures.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

namespace aerolite::synth {

namespace {
inline float smoothstep(float a, float b, float x) {
  float t = (x - a) / (b - a);
  t = t < 0 ? 0 : (t > 1 ? 1 : t);
  return t * t * (3 - 2 * t);
}
cv::Point2d P(double x, double y) { return {x, y}; }
// Draws a filled convex polygon given in double coordinates with 4 bits of sub-pixel precision.
void fill_poly(cv::Mat& img, const std::vector<cv::Point2d>& pts, const cv::Scalar& color, bool aa = true) {
  std::vector<cv::Point> q;
  q.reserve(pts.size());
  for (const auto& p : pts) q.emplace_back(cvRound(p.x * 16.0), cvRound(p.y * 16.0));
  cv::fillConvexPoly(img, q, color, aa ? cv::LINE_AA : cv::LINE_8, 4);
}
void draw_line(cv::Mat& img, cv::Point2d a, cv::Point2d b, const cv::Scalar& c, double width_px) {
  const cv::Point2d d = b - a;
  const double L = std::sqrt(d.dot(d));
  if (L < 1e-9) return;
  const cv::Point2d n(-d.y / L * 0.5 * std::max(width_px, 0.7), d.x / L * 0.5 * std::max(width_px, 0.7));
  fill_poly(img, {a - n, b - n, b + n, a + n}, c);
}
cv::Vec3f jitter(const cv::Vec3f& c, Rng& rng, double amount) {
  const double g = rng.uniform(1 - amount, 1 + amount);
  cv::Vec3f o;
  for (int i = 0; i < 3; ++i) o[i] = static_cast<float>(c[i] * g * rng.uniform(1 - amount * 0.4, 1 + amount * 0.4));
  return o;
}
// Multiplies an 8-bit BGR image by (1 + amp * (noise - 0.5) * 2) (noise CV_32F in ~[0, 1]).
void modulate(cv::Mat& img, const cv::Mat& noise, double amp) {
  for (int y = 0; y < img.rows; ++y) {
    cv::Vec3b* p = img.ptr<cv::Vec3b>(y);
    const float* n = noise.ptr<float>(y);
    for (int x = 0; x < img.cols; ++x) {
      const float g = 1.f + static_cast<float>(amp) * (n[x] - 0.5f) * 2.f;
      for (int c = 0; c < 3; ++c) p[x][c] = cv::saturate_cast<uchar>(p[x][c] * g);
    }
  }
}
}  // namespace

cv::Mat fbm(cv::Size size, double cell_px, int octaves, double persistence, Rng& rng) {
  cv::Mat acc = cv::Mat::zeros(size, CV_32F), big, layer;
  double amp = 1, cell = cell_px;
  int used = 0;
  for (int o = 0; o < octaves && cell >= 1.0; ++o, cell *= 0.5, amp *= persistence) {
    // One random value per cell, cubic-interpolated. Coarse octaves are computed at a reduced
    // resolution (8 px per cell) and upsampled, which keeps every octave at about one full-size pass.
    const double q = std::max(1.0, cell / 8.0);
    const double cs = cell / q;
    const int sw = static_cast<int>(std::ceil(size.width / q)), sh = static_cast<int>(std::ceil(size.height / q));
    const int gw = static_cast<int>(std::ceil(sw / cs)) + 3, gh = static_cast<int>(std::ceil(sh / cs)) + 3;
    cv::Mat g(gh, gw, CV_32F);
    for (int y = 0; y < gh; ++y) {
      float* r = g.ptr<float>(y);
      for (int x = 0; x < gw; ++x) r[x] = static_cast<float>(rng.uniform());
    }
    const int bw = static_cast<int>(std::lround(gw * cs)), bh = static_cast<int>(std::lround(gh * cs));
    cv::resize(g, big, cv::Size(bw, bh), 0, 0, cs > 3 ? cv::INTER_CUBIC : cv::INTER_LINEAR);
    const int ox = std::min(bw - sw, static_cast<int>(cs * rng.uniform(0.5, 1.5)));
    const int oy = std::min(bh - sh, static_cast<int>(cs * rng.uniform(0.5, 1.5)));
    const cv::Mat crop = big(cv::Rect(ox, oy, sw, sh));
    if (q > 1.0) {
      cv::resize(crop, layer, size, 0, 0, cv::INTER_LINEAR);
      cv::scaleAdd(layer, amp, acc, acc);
    } else {
      cv::scaleAdd(crop, amp, acc, acc);
    }
    ++used;
  }
  if (used == 0) {
    acc.setTo(0.5);
    return acc;
  }
  cv::Scalar mean, sd;
  cv::meanStdDev(acc, mean, sd);
  const double s = sd[0] > 1e-9 ? 0.2 / sd[0] : 0;
  acc.convertTo(acc, CV_32F, s, 0.5 - mean[0] * s);
  return acc;
}

cv::Mat periodic_noise(int n, double beta, uint64_t seed) {
  Rng rng(seed);
  cv::Mat white(n, n, CV_32F);
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) white.at<float>(y, x) = static_cast<float>(rng.normal());
  cv::Mat spec;
  cv::dft(white, spec, cv::DFT_COMPLEX_OUTPUT);
  for (int y = 0; y < n; ++y) {
    const int ky = y <= n / 2 ? y : y - n;
    for (int x = 0; x < n; ++x) {
      const int kx = x <= n / 2 ? x : x - n;
      const double f = std::sqrt(double(kx * kx + ky * ky));
      const float g = f < 0.5 ? 0.f : static_cast<float>(std::pow(f, -0.5 * beta) * std::exp(-f / (0.35 * n)));
      spec.at<cv::Vec2f>(y, x) *= g;
    }
  }
  cv::Mat out;
  cv::dft(spec, out, cv::DFT_INVERSE | cv::DFT_REAL_OUTPUT | cv::DFT_SCALE);
  cv::Scalar mean, sd;
  cv::meanStdDev(out, mean, sd);
  out.convertTo(out, CV_32F, 1.0 / std::max(sd[0], 1e-12), -mean[0] / std::max(sd[0], 1e-12));
  return out;
}

Texture make_texture(const cv::Mat& img, double mpp, int max_levels) {
  Texture t;
  t.mpp = mpp;
  t.levels.push_back(img);
  while (static_cast<int>(t.levels.size()) < max_levels) {
    const cv::Mat& last = t.levels.back();
    if (last.cols % 2 || last.rows % 2 || last.cols < 16 || last.rows < 16) break;
    cv::Mat half;
    cv::resize(last, half, cv::Size(last.cols / 2, last.rows / 2), 0, 0, cv::INTER_AREA);
    t.levels.push_back(half);
  }
  return t;
}

// ---------------------------------------------------------------------------------------------
// Ground

namespace {
struct Palette {
  cv::Vec3f a, b, c;     // main, secondary, patches
  float tb, tc;          // thresholds of the secondary / patch noise fields
  float yellow = 0.25f;  // how much dry-vegetation tint the small-scale noise adds
};

const cv::Vec3f kGrass(60, 112, 92), kGrassDry(92, 138, 150), kSoil(82, 112, 140), kConcrete(158, 164, 168),
    kPaving(132, 142, 152), kAsphalt(84, 82, 82), kGravel(130, 140, 148), kGrassDark(52, 92, 70);

Palette scene_palette(SceneType t, Rng& rng) {
  Palette p;
  switch (t) {
    case SceneType::Urban:
      p = {rng.chance(0.5) ? kPaving : kConcrete, kGrass, kConcrete * 0.86f, 0.62f, 0.72f};
      break;
    case SceneType::Suburban:
      p = {kGrass, rng.chance(0.5) ? kGrassDry : kGrassDark, kPaving, 0.5f, 0.8f};
      break;
    case SceneType::Industrial:
      p = {kConcrete, kAsphalt * 1.2f, rng.chance(0.5) ? kGravel : kConcrete * 0.85f, 0.55f, 0.75f};
      break;
    case SceneType::Rural:
    default:
      p = {rng.chance(0.6) ? kGrass : kGrassDry, kSoil, kGrassDark, 0.58f, 0.7f};
      break;
  }
  p.yellow = t == SceneType::Industrial ? 0.04f : t == SceneType::Urban ? 0.1f : 0.25f;
  p.a = jitter(p.a, rng, 0.12);
  p.b = jitter(p.b, rng, 0.12);
  p.c = jitter(p.c, rng, 0.12);
  p.tb += static_cast<float>(rng.uniform(-0.08, 0.08));
  return p;
}

// Ground family: a dominant ground material instead of the scene type's mix. Indexed by
// GroundKind (Mixed unused); main, secondary, patches, thresholds, dry-grass tint.
const cv::Vec3f kSnow(236, 232, 228), kSnowShade(214, 200, 190), kDirt(70, 98, 128), kMud(55, 72, 92);
const Palette kGroundPalettes[] = {
    {},
    {kGrass, kGrassDark, kGrassDry, 0.55f, 0.75f, 0.25f},             // grass
    {kDirt, kSoil, kMud, 0.5f, 0.72f, 0.08f},                          // dirt
    {kGravel, kGravel * 0.82f, kConcrete, 0.5f, 0.74f, 0.02f},          // gravel
    {kAsphalt, kAsphalt * 1.25f, kAsphalt * 0.8f, 0.55f, 0.76f, 0.0f},  // asphalt
    {kPaving, kPaving * 0.88f, kConcrete, 0.55f, 0.78f, 0.02f},         // paving
    {kSnow, kSnowShade, kSnow * 0.93f, 0.55f, 0.75f, 0.0f},             // snow
    {kGrass, kSoil, kGrassDark, 0.58f, 0.7f, 0.2f},                     // water: banks of grass and soil
};

Palette ground_palette(const World& w, Rng& rng) {
  if (w.ground_kind == GroundKind::Mixed) return scene_palette(w.type, rng);
  Palette p = kGroundPalettes[static_cast<int>(w.ground_kind)];
  p.a = jitter(p.a, rng, 0.1);
  p.b = jitter(p.b, rng, 0.1);
  p.c = jitter(p.c, rng, 0.1);
  p.tb += static_cast<float>(rng.uniform(-0.08, 0.08));
  return p;
}

// Ponds: dark green-blue water, lighter towards the bank, with faint ripples.
void draw_water(cv::Mat& img, const std::vector<std::vector<cv::Point2d>>& ponds, double px_per_m, Rng& rng) {
  if (ponds.empty()) return;
  cv::Mat mask = cv::Mat::zeros(img.size(), CV_8U);
  for (const auto& p : ponds) fill_poly(mask, p, cv::Scalar(255));
  cv::Mat depth;
  cv::distanceTransform(mask, depth, cv::DIST_L2, 3);
  const cv::Vec3f deep = jitter(cv::Vec3f(70, 68, 38), rng, 0.15), shore(105, 118, 92);
  const float shore_px = static_cast<float>(std::max(2.0, 2.5 * px_per_m));
  cv::Mat ripples = fbm(img.size(), std::max(2.0, 1.5 * px_per_m), 3, 0.5, rng);
  for (int y = 0; y < img.rows; ++y) {
    cv::Vec3b* o = img.ptr<cv::Vec3b>(y);
    const float* d = depth.ptr<float>(y);
    const float* q = ripples.ptr<float>(y);
    for (int x = 0; x < img.cols; ++x) {
      if (d[x] <= 0) continue;
      const float t = std::min(1.f, d[x] / shore_px), g = 0.94f + 0.12f * q[x];
      for (int k = 0; k < 3; ++k) o[x][k] = cv::saturate_cast<uchar>((shore[k] + (deep[k] - shore[k]) * t) * g);
    }
  }
}
}  // namespace

namespace {
// Paints the ground texture of a world in layers (texel (s, t) <-> world (x0 + s*mpp, y1 - t*mpp)).
class GroundPainter {
 public:
  GroundPainter(const World& w, double x0, double y1, double mpp, cv::Size size, Rng& rng)
      : w(w), x0(x0), y1(y1), mpp(mpp), px_per_m(1.0 / mpp), size(size), rng(rng) {}
  cv::Mat paint() {
    base(ground_palette(w, rng));
    structure();
    water();
    fields();
    lots();
    roads();
    pads();
    stains();
    occlusion();
    grain();
    return img;
  }

 private:
  cv::Point2d T(Pt p) const { return cv::Point2d((p.x - x0) / mpp, (y1 - p.y) / mpp); }
  std::vector<cv::Point2d> TP(const Poly& poly) const {
    std::vector<cv::Point2d> o;
    for (const Pt& p : poly) o.push_back(T(p));
    return o;
  }
  void base(const Palette& pal);
  void structure();
  void water();
  void fields();
  void lots();
  void roads();
  void pads();
  void stains();
  void occlusion();
  void grain();

  const World& w;
  const double x0, y1, mpp, px_per_m;
  const cv::Size size;
  Rng& rng;
  cv::Mat img;
};

void GroundPainter::base(const Palette& pal) {
  // Large-scale material fields at quarter resolution, fine grain at full resolution.
  const cv::Size qs((size.width + 3) / 4, (size.height + 3) / 4);
  cv::Mat m1 = fbm(qs, 22.0 * px_per_m / 4, 5, 0.55, rng);
  cv::Mat m2 = fbm(qs, 7.0 * px_per_m / 4, 4, 0.5, rng);
  cv::Mat m3 = fbm(qs, 3.0 * px_per_m / 4, 3, 0.6, rng);
  cv::Mat M1, M2, M3;
  cv::resize(m1, M1, size, 0, 0, cv::INTER_LINEAR);
  cv::resize(m2, M2, size, 0, 0, cv::INTER_LINEAR);
  cv::resize(m3, M3, size, 0, 0, cv::INTER_LINEAR);
  img.create(size, CV_8UC3);
  const cv::Vec3f yellowish(70, 150, 165);
  const float A[3] = {pal.a[0], pal.a[1], pal.a[2]}, B[3] = {pal.b[0], pal.b[1], pal.b[2]}, Cc[3] = {pal.c[0], pal.c[1], pal.c[2]};
  const float Y[3] = {yellowish[0], yellowish[1], yellowish[2]};
  const float s = w.ground_grain;
  for (int y = 0; y < size.height; ++y) {
    const float* a1 = M1.ptr<float>(y);
    const float* a2 = M2.ptr<float>(y);
    const float* a3 = M3.ptr<float>(y);
    uchar* o = img.ptr<uchar>(y);
    for (int x = 0; x < size.width; ++x) {
      // the second material's blotches, the patches, the dry tint and the mottling scale with the
      // ground's grain (s = 1: the original; small s: the dominant material nearly uniform)
      const float wb = s * smoothstep(pal.tb - 0.05f, pal.tb + 0.05f, a1[x]);
      const float wc = s * 0.8f * smoothstep(pal.tc - 0.07f, pal.tc + 0.07f, a2[x]);
      const float yellow = s * pal.yellow;
      const float ky = yellow * a3[x] * (1 - wc);
      float g = 0.89f + 0.11f * a2[x] + 0.11f * a3[x];
      if (s != 1.f) g = 1.f + s * (g - 1.f);
      for (int k = 0; k < 3; ++k) {
        float c = A[k] + (B[k] - A[k]) * wb;
        c += (Cc[k] - c) * wc;
        c = c * (1 - yellow * a3[x]) + Y[k] * ky;
        const float v = c * g;
        o[3 * x + k] = static_cast<uchar>(v < 0 ? 0 : (v > 255 ? 255 : v + 0.5f));
      }
    }
  }
}

void GroundPainter::structure() {
  // Man-made structure of the open ground: paving / slab joints (urban, industrial), mowing
  // stripes (suburban lawns), grass verges and garden beds.
  const double gy = w.grid_yaw;
  const double ca = std::cos(gy), sa = std::sin(gy);
  double joint = 0, joint_w = 0, joint_k = 0, stripe = 0;
  switch (w.type) {
    case SceneType::Urban: joint = rng.uniform(0.5, 1.2); joint_w = 0.015; joint_k = 0.22; break;
    case SceneType::Industrial: joint = rng.uniform(4.0, 6.0); joint_w = 0.03; joint_k = 0.35; break;
    case SceneType::Suburban: stripe = rng.uniform(0.9, 1.6); break;
    default: break;
  }
  // A chosen ground material replaces the scene's man-made structure (no slab joints in snow);
  // paving gets its own small joints.
  if (w.ground_kind != GroundKind::Mixed) joint = stripe = 0;
  if (w.ground_kind == GroundKind::Paving) {
    joint = rng.uniform(0.3, 0.8);
    joint_w = 0.012;
    joint_k = 0.25;
  }
  if (joint > 0 && joint * px_per_m >= 3.0) {
    const double half_px = 0.5 * joint_w * px_per_m + 0.5;
    for (int y = 0; y < size.height; ++y) {
      cv::Vec3b* p = img.ptr<cv::Vec3b>(y);
      const double wy = y1 - (y + 0.5) * mpp;
      for (int x = 0; x < size.width; ++x) {
        const double wx = x0 + (x + 0.5) * mpp;
        const double u = (wx * ca + wy * sa) / joint, v = (-wx * sa + wy * ca) / joint;
        const double du = std::abs(u - std::round(u)) * joint * px_per_m, dv = std::abs(v - std::round(v)) * joint * px_per_m;
        const double d = std::min(du, dv);
        if (d >= half_px) continue;
        const float g = 1.f - static_cast<float>(joint_k * (1.0 - d / half_px));
        for (int c = 0; c < 3; ++c) p[x][c] = cv::saturate_cast<uchar>(p[x][c] * g);
      }
    }
  }
  if (stripe > 0) {
    for (int y = 0; y < size.height; ++y) {
      cv::Vec3b* p = img.ptr<cv::Vec3b>(y);
      const double wy = y1 - (y + 0.5) * mpp;
      for (int x = 0; x < size.width; ++x) {
        const double wx = x0 + (x + 0.5) * mpp;
        const double u = (wx * ca + wy * sa) / stripe;
        const float g = (static_cast<long>(std::floor(u)) & 1) ? 0.945f : 1.055f;
        for (int c = 0; c < 3; ++c) p[x][c] = cv::saturate_cast<uchar>(p[x][c] * g);
      }
    }
  }
  const cv::Rect2d ext(x0, y1 - size.height * mpp, size.width * mpp, size.height * mpp);
  const Pt ec(ext.x + ext.width / 2, ext.y + ext.height / 2);
  const int n_beds = w.type == SceneType::Urban ? rng.integer(0, 4) : (w.type == SceneType::Suburban ? rng.integer(1, 5) : 0);
  for (int i = 0; i < n_beds; ++i) {
    const Pt c(ec.x + rng.uniform(-0.5, 0.5) * ext.width, ec.y + rng.uniform(-0.5, 0.5) * ext.height);
    const double L = rng.uniform(3, 14), Wd = rng.uniform(1.5, 6);
    if (w.type == SceneType::Urban) {  // grass verge with a curb
      fill_poly(img, TP(rect_corners(c, L + 0.3, Wd + 0.3, gy)), cv::Scalar(kConcrete[0], kConcrete[1], kConcrete[2]) * 1.05);
      fill_poly(img, TP(rect_corners(c, L, Wd, gy)), cv::Scalar(kGrass[0], kGrass[1], kGrass[2]) * rng.uniform(0.85, 1.15));
    } else {  // garden bed
      fill_poly(img, TP(rect_corners(c, L * 0.5, Wd * 0.6, gy)), cv::Scalar(kSoil[0], kSoil[1], kSoil[2]) * rng.uniform(0.7, 0.9));
    }
  }
}

void GroundPainter::water() {
  std::vector<std::vector<cv::Point2d>> ponds;
  for (const Poly& p : w.water) ponds.push_back(TP(p));
  draw_water(img, ponds, px_per_m, rng);
}

void GroundPainter::fields() {
  // Fields: rows of crops.
  for (const Field& f : w.fields) {
    const auto poly = TP(f.rect);
    fill_poly(img, poly, cv::Scalar(f.c1[0], f.c1[1], f.c1[2]));
    const double spacing = f.row_spacing * px_per_m;
    if (spacing < 1.5) continue;
    const cv::Rect2d bb = polygon_bounds(Poly(poly.begin(), poly.end()));
    const cv::Point2d d(std::cos(f.row_dir), -std::sin(f.row_dir)), n(-d.y, d.x);
    const cv::Point2d c(bb.x + bb.width / 2, bb.y + bb.height / 2);
    const double R = 0.5 * std::hypot(bb.width, bb.height);
    cv::Mat layer = img.clone();
    for (double s = -R; s <= R; s += spacing) {
      const cv::Point2d a = c + s * n - R * d, b = c + s * n + R * d;
      draw_line(layer, a, b, cv::Scalar(f.c2[0], f.c2[1], f.c2[2]), spacing * rng.uniform(0.18, 0.3));
    }
    cv::Mat mask = cv::Mat::zeros(size, CV_8U);
    fill_poly(mask, poly, cv::Scalar(255), false);
    layer.copyTo(img, mask);
  }
}

void GroundPainter::lots() {
  // Parking lots.
  for (const ParkingLot& lot : w.lots) {
    fill_poly(img, TP(rect_corners(lot.center, lot.length, lot.width, lot.yaw)), cv::Scalar(kAsphalt[0], kAsphalt[1], kAsphalt[2]) * rng.uniform(0.9, 1.2));
    const Pt ax(std::cos(lot.yaw), std::sin(lot.yaw)), ay(-ax.y, ax.x);
    const cv::Scalar white(215, 215, 215);
    const double lw = std::max(0.12 * px_per_m, 0.8);
    for (int side = -1; side <= 1; side += 2) {
      for (double s = -lot.length / 2 + 0.3; s <= lot.length / 2 - 0.3; s += 2.6) {
        const Pt a = lot.center + s * ax + side * (lot.width / 2 - 0.2) * ay;
        const Pt b = lot.center + s * ax + side * (lot.width / 2 - 5.0) * ay;
        draw_line(img, T(a), T(b), white, lw);
      }
    }
  }
}

void GroundPainter::roads() {
  // Roads (sidewalk, asphalt, markings).
  for (const Road& r : w.roads) {
    const Pt d = (r.b - r.a) * (1.0 / std::max(1e-9, std::hypot(r.b.x - r.a.x, r.b.y - r.a.y)));
    const Pt n(-d.y, d.x);
    auto strip = [&](double off0, double off1) {
      return Poly{r.a + off0 * n, r.b + off0 * n, r.b + off1 * n, r.a + off1 * n};
    };
    const double hw = r.width / 2;
    if (r.dirt) {
      fill_poly(img, TP(strip(-hw, hw)), cv::Scalar(kSoil[0], kSoil[1], kSoil[2]) * rng.uniform(0.95, 1.25));
      for (int s = -1; s <= 1; s += 2)
        fill_poly(img, TP(strip(s * 0.8 - 0.25, s * 0.8 + 0.25)), cv::Scalar(kSoil[0], kSoil[1], kSoil[2]) * 0.82);
      continue;
    }
    if (r.sidewalk > 0)
      fill_poly(img, TP(strip(-hw - r.sidewalk, hw + r.sidewalk)), cv::Scalar(kConcrete[0], kConcrete[1], kConcrete[2]) * 1.05);
    const double g = rng.uniform(0.85, 1.25);
    fill_poly(img, TP(strip(-hw, hw)), cv::Scalar(kAsphalt[0], kAsphalt[1], kAsphalt[2]) * g);
    const double lw = std::max(0.12 * px_per_m, 0.8);
    const cv::Scalar white(205, 208, 210), yellow(40, 175, 210);
    const bool yellow_center = rng.chance(0.3);
    const double len = std::hypot(r.b.x - r.a.x, r.b.y - r.a.y);
    for (int s = -1; s <= 1; s += 2) {  // edge lines
      const double o = s * (hw - 0.35);
      draw_line(img, T(r.a + o * n), T(r.b + o * n), white, lw);
    }
    if (r.center_line) {
      const double dash = 3.0, gap = rng.chance(0.5) ? 3.0 : 6.0;
      for (double t = 0; t < len; t += dash + gap)
        draw_line(img, T(r.a + t * d), T(r.a + std::min(len, t + dash) * d), yellow_center ? yellow : white, lw);
    }
    // manholes
    for (double t = rng.uniform(5, 30); t < len; t += rng.uniform(25, 60)) {
      const Pt c = r.a + t * d + rng.uniform(-hw / 2, hw / 2) * n;
      cv::circle(img, cv::Point(cvRound(T(c).x * 16), cvRound(T(c).y * 16)), cvRound(0.32 * px_per_m * 16),
                 cv::Scalar(55, 55, 58), -1, cv::LINE_AA, 4);
    }
  }
}

void GroundPainter::pads() {
  // Landing pads.
  for (const Pad& pad : w.pads) {
    fill_poly(img, TP(pad.rect), cv::Scalar(182, 186, 188) * rng.uniform(0.92, 1.08));
    const double lw = std::max(0.12 * px_per_m, 0.8);
    if (pad.marking == 1) {
      const Poly in = rect_corners(pad.center, pad.size - 0.4, pad.size - 0.4, pad.yaw);
      for (int i = 0; i < 4; ++i) draw_line(img, T(in[i]), T(in[(i + 1) % 4]), cv::Scalar(30, 170, 215), lw * 1.5);
    } else if (pad.marking == 2) {
      const cv::Point2d c = T(pad.center);
      cv::circle(img, cv::Point(cvRound(c.x * 16), cvRound(c.y * 16)), cvRound(0.42 * pad.size * px_per_m * 16),
                 cv::Scalar(215, 215, 215), std::max(1, cvRound(lw * 1.5)), cv::LINE_AA, 4);
    }
  }
}

void GroundPainter::stains() {
  // Stains and dark blotches.
  const double area_m2 = size.area() * mpp * mpp;
  const int n_stains = std::min(80, static_cast<int>(area_m2 / 60.0));
  for (int i = 0; i < n_stains; ++i) {
    const cv::Point2d c(rng.uniform(0, size.width), rng.uniform(0, size.height));
    const double r = rng.uniform(0.3, 2.0) * px_per_m;
    const int R = static_cast<int>(r * 1.6) + 2;
    cv::Rect roi(static_cast<int>(c.x) - R, static_cast<int>(c.y) - R, 2 * R, 2 * R);
    roi &= cv::Rect(0, 0, size.width, size.height);
    if (roi.area() <= 0) continue;
    const float k = w.ground_grain * static_cast<float>(rng.uniform(0.06, 0.22));
    cv::Mat sub = img(roi);
    for (int y = 0; y < sub.rows; ++y) {
      cv::Vec3b* p = sub.ptr<cv::Vec3b>(y);
      for (int x = 0; x < sub.cols; ++x) {
        const double dx = roi.x + x - c.x, dy = (roi.y + y - c.y) * 1.4;
        const double q = std::sqrt(dx * dx + dy * dy) / r;
        if (q >= 1) continue;
        const float g = 1 - k * static_cast<float>(1 - q * q);
        for (int ch = 0; ch < 3; ++ch) p[x][ch] = cv::saturate_cast<uchar>(p[x][ch] * g);
      }
    }
  }
}

void GroundPainter::occlusion() {
  // Ambient occlusion around buildings and under trees (blurred at reduced resolution).
  const double sigma = std::max(1.0, 0.7 * px_per_m);
  const double f = std::max(1.0, sigma / 3.0);
  const cv::Size as(std::max(1, static_cast<int>(size.width / f)), std::max(1, static_cast<int>(size.height / f)));
  auto TA = [&](const Poly& poly) {
    std::vector<cv::Point2d> o;
    for (const Pt& p : poly) o.push_back(T(p) * (1.0 / f));
    return o;
  };
  cv::Mat ao = cv::Mat::zeros(as, CV_8U);
  bool any = false;
  for (const HouseModel& h : w.houses) {
    fill_poly(ao, TA(rect_corners(h.center, h.length + 1.2, h.width + 1.2, h.yaw)), cv::Scalar(255), false);
    any = true;
  }
  for (const BoxModel& b : w.boxes)
    if (b.base_z < 0.01) {
      fill_poly(ao, TA(rect_corners(b.center, b.length + 0.3, b.width + 0.3, b.yaw)), cv::Scalar(200), false);
      any = true;
    }
  for (const TreeModel& t : w.trees) {
    const cv::Point2d c = T(t.center) * (1.0 / f);
    cv::circle(ao, cv::Point(cvRound(c.x), cvRound(c.y)), std::max(1, cvRound(t.radius * 0.8 * px_per_m / f)), cv::Scalar(150), -1);
    any = true;
  }
  if (any) {
    cv::GaussianBlur(ao, ao, cv::Size(0, 0), sigma / f);
    cv::Mat big;
    cv::resize(ao, big, size, 0, 0, cv::INTER_LINEAR);
    for (int y = 0; y < size.height; ++y) {
      cv::Vec3b* p = img.ptr<cv::Vec3b>(y);
      const uchar* a = big.ptr<uchar>(y);
      for (int x = 0; x < size.width; ++x) {
        if (!a[x]) continue;
        const float g = 1 - 0.28f * a[x] / 255.f;
        for (int ch = 0; ch < 3; ++ch) p[x][ch] = cv::saturate_cast<uchar>(p[x][ch] * g);
      }
    }
  }
}

void GroundPainter::grain() {
  // Fine grain over everything.
  cv::Mat mid = fbm(size, std::max(2.0, 1.5 * px_per_m), 3, 0.6, rng);
  cv::Mat fine = fbm(size, std::max(1.5, 0.25 * px_per_m), 2, 0.6, rng);
  cv::addWeighted(mid, 0.07 / 0.16, fine, 0.09 / 0.16, 0.5 - 0.5 * (0.07 + 0.09) / 0.16, mid);  // same as both modulations
  modulate(img, mid, 0.16 * w.ground_grain);
}
}  // namespace

cv::Mat render_ground_texture(const World& w, double x0, double y1, double mpp, cv::Size size, Rng& rng) {
  return GroundPainter(w, x0, y1, mpp, size, rng).paint();
}

void add_roof_grime(cv::Mat& img, double mpp, float amount, Rng& rng) {
  if (amount <= 0) return;
  const double ppm = 1.0 / mpp;
  // stains of 2-6 m and a fine grain, like the ground's mottling (GroundPainter::base / grain)
  modulate(img, fbm(img.size(), std::max(2.0, rng.uniform(2.0, 6.0) * ppm), 4, 0.55, rng), amount);
  modulate(img, fbm(img.size(), std::max(1.5, 0.3 * ppm), 2, 0.6, rng), 0.5 * amount);
}

// ---------------------------------------------------------------------------------------------
// Roofs, lids, panels

cv::Mat render_roof_texture(const HouseModel& h, cv::Size size, double mpp, Rng& rng) {
  const double ppm = 1.0 / mpp;
  cv::Mat img(size, CV_8UC3, cv::Scalar(h.roof_color[0], h.roof_color[1], h.roof_color[2]));
  const cv::Scalar base(h.roof_color[0], h.roof_color[1], h.roof_color[2]);
  auto lines = [&](bool vertical, double period_m, double width_m, double shade, double phase_jitter) {
    const double period = period_m * ppm;
    if (period < 2) return;
    const double wpx = std::max(0.7, width_m * ppm);
    const int n = static_cast<int>((vertical ? size.width : size.height) / period) + 2;
    for (int i = 0; i < n; ++i) {
      const double o = (i + rng.uniform(-phase_jitter, phase_jitter)) * period;
      if (vertical)
        draw_line(img, P(o, 0), P(o, size.height), base * shade, wpx);
      else
        draw_line(img, P(0, o), P(size.width, o), base * shade, wpx);
    }
  };
  if (h.roof == RoofType::Flat) {
    switch (h.roof_style) {
      case 0:  // concrete slabs
        lines(true, rng.uniform(1.5, 3.0), 0.03, 0.8, 0.0);
        lines(false, rng.uniform(1.5, 3.0), 0.03, 0.8, 0.0);
        break;
      case 1:  // bitumen membrane strips
        lines(rng.chance(0.5), 1.0, 0.03, 1.08, 0.05);
        break;
      case 2:  // gravel: speckle via strong fine noise below
        break;
      case 3:  // light PVC membrane with welded seams
        lines(rng.chance(0.5), rng.uniform(1.8, 2.2), 0.04, 0.9, 0.0);
        break;
      case 4:  // corrugated metal
      default: {
        const bool vertical = rng.chance(0.5);
        const double period = rng.uniform(0.18, 0.3);
        lines(vertical, period, period * 0.35, 0.78, 0.0);
        lines(vertical, period * rng.uniform(20, 30), 0.03, 0.7, 0.0);
        break;
      }
    }
  } else {
    switch (h.roof_style) {
      case 0: {  // tiles: rows along the ridge (texture x) with staggered joints
        const double row = rng.uniform(0.28, 0.36) * ppm, tile = rng.uniform(0.22, 0.3) * ppm;
        if (row >= 2) {
          for (int r = 0; r * row < size.height + row; ++r) {
            const double y = r * row;
            draw_line(img, P(0, y), P(size.width, y), base * 0.62, std::max(0.8, row * 0.18));
            if (tile >= 3) {
              const double off = (r % 2) * tile * 0.5;
              for (double x = off; x < size.width; x += tile)
                draw_line(img, P(x, y), P(x, y + row), base * 0.8, std::max(0.6, tile * 0.06));
            }
          }
        }
        break;
      }
      case 1:  // metal sheets down the slope
        lines(true, rng.uniform(0.18, 0.26), 0.05, 0.75, 0.0);
        break;
      case 2:  // shingles
      default: {
        const double row = 0.2 * ppm, tab = 0.33 * ppm;
        if (row >= 2)
          for (int r = 0; r * row < size.height + row; ++r) {
            draw_line(img, P(0, r * row), P(size.width, r * row), base * 0.7, std::max(0.7, row * 0.12));
            const double off = (r % 2) * tab * 0.5;
            if (tab >= 3)
              for (double x = off; x < size.width; x += tab) draw_line(img, P(x, r * row), P(x, r * row + row), base * 0.8, 0.7);
          }
        break;
      }
    }
  }
  // Weathering: blotches and grain.
  cv::Mat big = fbm(size, std::max(2.0, rng.uniform(3.0, 8.0) * ppm), 4, 0.5, rng);
  modulate(img, big, h.roof == RoofType::Flat ? 0.06 : 0.05);
  const bool gravel = h.roof == RoofType::Flat && h.roof_style == 2;
  cv::Mat fine = fbm(size, std::max(1.0, (gravel ? 0.05 : 0.3) * ppm), 2, 0.5, rng);
  modulate(img, fine, gravel ? 0.18 : 0.06);
  return img;
}

namespace {
// Darkens a lid towards its edges and in blotches (dirt 0.02-0.08 on a clean lid).
void apply_dirt(cv::Mat& img, float dirt, Rng& rng) {
  const cv::Size size = img.size();
  cv::Mat n = fbm(size, std::max(2.0, size.width / 4.0), 4, 0.55, rng);
  for (int y = 0; y < size.height; ++y) {
    cv::Vec3b* p = img.ptr<cv::Vec3b>(y);
    const float* q = n.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) {
      const float ex = std::min(x, size.width - 1 - x) / (0.08f * size.width);
      const float ey = std::min(y, size.height - 1 - y) / (0.08f * size.height);
      const float edge = std::max(0.f, 1.f - std::min(ex, ey));
      const float g = 1.f - dirt * (0.6f * edge + q[x]) - 0.015f * (q[x] - 0.5f);
      p[x] = cv::Vec3b(cv::saturate_cast<uchar>(p[x][0] * g), cv::saturate_cast<uchar>(p[x][1] * g),
                       cv::saturate_cast<uchar>(p[x][2] * g * 0.995f));
    }
  }
}

// Rain streaks running across the lid (texture y), for weathered nests.
void add_streaks(cv::Mat& img, const cv::Scalar& base, double weathering, Rng& rng) {
  const int n = static_cast<int>(weathering * 14);
  for (int k = 0; k < n; ++k) {
    const double x = rng.uniform(0, img.cols), len = rng.uniform(0.2, 0.6) * img.rows;
    const double y0 = rng.chance(0.5) ? 0 : img.rows - len;
    draw_line(img, P(x, y0), P(x + rng.uniform(-3, 3), y0 + len), base * rng.uniform(0.72, 0.9), rng.uniform(1.5, 6));
  }
}

// The deck of the framed designs, drawn over the lid-coloured frame.
void draw_deck(cv::Mat& img, const NestModel& n, double mpp, const cv::Scalar& lid, Rng& rng) {
  const double f = n.frame / mpp, W = img.cols, H = img.rows;
  const std::vector<cv::Point2d> deck = {P(f, f), P(W - f, f), P(W - f, H - f), P(f, H - f)};
  switch (n.design) {
    case NestDesign::Open: {  // dark rubber mat with a light edge
      const double g = rng.uniform(35, 75);
      fill_poly(img, deck, cv::Scalar(g, g, g * 1.02));
      for (int i = 0; i < 4; ++i) draw_line(img, deck[i], deck[(i + 1) % 4], cv::Scalar(175, 175, 175), std::max(1.0, 0.01 / mpp));
      break;
    }
    case NestDesign::Pad: {  // contrasting border stripe inside the pad's edge
      const bool yellow = n.color == NestColor::Yellow;
      const cv::Scalar c = yellow ? cv::Scalar(35, 35, 35) : (rng.chance(0.5) ? cv::Scalar(40, 190, 235) : cv::Scalar(235, 235, 235));
      const double i = 0.5 * f;
      const std::vector<cv::Point2d> r = {P(i, i), P(W - i, i), P(W - i, H - i), P(i, H - i)};
      for (int k = 0; k < 4; ++k) draw_line(img, r[k], r[(k + 1) % 4], c, std::max(1.0, 0.35 * f));
      break;
    }
    case NestDesign::Hangar: {  // ribbed roof halves retracted to the frame, grey landing plate
      const double period = std::max(2.0, 0.06 / mpp);
      for (double x = 0; x < W; x += period) draw_line(img, P(x, 0), P(x, H), lid * 0.8, std::max(0.7, 0.3 * period));
      const double g = rng.uniform(95, 140);
      fill_poly(img, deck, cv::Scalar(g, g, g));
      break;
    }
    case NestDesign::Box: default: break;
  }
}
}  // namespace

cv::Mat render_lid_texture(cv::Size size, Rng& rng) {
  const double b = rng.uniform(208, 236);
  const cv::Vec3f tint(static_cast<float>(rng.uniform(0.97, 1.03)), 1.f, static_cast<float>(rng.uniform(0.97, 1.02)));
  cv::Mat img(size, CV_8UC3, cv::Scalar(b * tint[0], b * tint[1], b * tint[2]));
  apply_dirt(img, static_cast<float>(rng.uniform(0.02, 0.08)), rng);
  return img;
}

cv::Mat render_nest_top(const NestModel& n, cv::Size size, double mpp, Rng& rng) {
  if (n.design == NestDesign::Box && n.color == NestColor::White && n.weathering == 0) return render_lid_texture(size, rng);
  const cv::Scalar lid(n.lid_color[0], n.lid_color[1], n.lid_color[2]);
  cv::Mat img(size, CV_8UC3, lid);
  draw_deck(img, n, mpp, lid, rng);
  if (n.weathering > 0.3) add_streaks(img, lid, n.weathering, rng);
  apply_dirt(img, static_cast<float>(rng.uniform(0.02, 0.08) + 0.25 * n.weathering), rng);
  return img;
}

cv::Mat render_panel_texture(Rng& rng) {
  const int W = 176, H = 112;  // 1.76 m x 1.12 m at 1 cm
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(170, 172, 175));
  const cv::Scalar cell = rng.chance(0.5) ? cv::Scalar(88, 48, 32) : cv::Scalar(60, 40, 35);
  cv::rectangle(img, cv::Rect(3, 3, W - 6, H - 6), cell, -1);
  for (int i = 1; i < 10; ++i) cv::line(img, cv::Point(3 + i * (W - 6) / 10, 3), cv::Point(3 + i * (W - 6) / 10, H - 4), cv::Scalar(140, 120, 110), 1);
  for (int j = 1; j < 6; ++j) cv::line(img, cv::Point(3, 3 + j * (H - 6) / 6), cv::Point(W - 4, 3 + j * (H - 6) / 6), cv::Scalar(140, 120, 110), 1);
  return img;
}

cv::Mat render_ribbed_texture(cv::Size size, const cv::Vec3f& color, double period_px, Rng& rng) {
  cv::Mat img(size, CV_8UC3);
  for (int y = 0; y < size.height; ++y) {
    cv::Vec3b* p = img.ptr<cv::Vec3b>(y);
    for (int x = 0; x < size.width; ++x) {
      const double ph = std::fmod(x / std::max(period_px, 2.0), 1.0);
      const float g = static_cast<float>(0.82 + 0.18 * std::sin(ph * 2 * kPi));
      p[x] = cv::Vec3b(cv::saturate_cast<uchar>(color[0] * g), cv::saturate_cast<uchar>(color[1] * g),
                       cv::saturate_cast<uchar>(color[2] * g));
    }
  }
  cv::Mat n = fbm(size, std::max(2.0, size.width / 3.0), 3, 0.5, rng);
  modulate(img, n, 0.08);
  return img;
}

}  // namespace aerolite::synth
