#include "aerolite/synth/render.h"

#include "aerolite/synth/textures.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

namespace aerolite::synth {

namespace {

constexpr double kNearZ = 0.01;
constexpr int kTile = 256, kNoise = 1024;  // 256 KB detail tiles stay in L2

struct Shared {
  cv::Mat tileA, tileB, noise;
};

const Shared& shared() {
  static const Shared s = [] {
    Shared r;
    r.tileA = periodic_noise(kTile, 1.0, 0xA11CE);
    r.tileB = periodic_noise(kTile, 2.2, 0xB0B);
    Rng rng(0x5EED);
    r.noise.create(kNoise, kNoise, CV_32F);
    for (int y = 0; y < kNoise; ++y) {
      float* p = r.noise.ptr<float>(y);
      for (int x = 0; x < kNoise; ++x) p[x] = static_cast<float>(rng.normal());
    }
    return r;
  }();
  return s;
}

inline float tile_sample(const float* t, float x, float y) {
  const float fx = std::floor(x), fy = std::floor(y);
  const float ax = x - fx, ay = y - fy;
  const int ix = static_cast<int>(fx), iy = static_cast<int>(fy);
  const int x0 = ix & (kTile - 1), x1 = (ix + 1) & (kTile - 1);
  const int y0 = iy & (kTile - 1), y1 = (iy + 1) & (kTile - 1);
  const float a = t[y0 * kTile + x0], b = t[y0 * kTile + x1], c = t[y1 * kTile + x0], d = t[y1 * kTile + x1];
  return (a + (b - a) * ax) * (1 - ay) + (c + (d - c) * ax) * ay;
}

inline float smooth(float a, float b, float x) {
  float t = (x - a) / (b - a);
  t = t < 0 ? 0 : (t > 1 ? 1 : t);
  return t * t * (3 - 2 * t);
}

// Converts a continuous-pixel polygon to OpenCV drawing points (pixel centres at integers,
// 4 fractional bits).
void to_draw(const Poly& p, std::vector<cv::Point>& out) {
  out.clear();
  for (const Pt& q : p) out.emplace_back(cvRound((q.x - 0.5) * 16.0), cvRound((q.y - 0.5) * 16.0));
}

cv::Matx33d level_map(int level) {
  const double s = 1.0 / (1 << level);
  return {s, 0, -0.5, 0, s, -0.5, 0, 0, 1};
}

const float kDetailAmp[kMatCount] = {0.3f, 0.2f, 0.14f, 0.07f, 0.02f, 0.0f, 0.04f, 0.35f, 0.05f, 0.03f};

}  // namespace

void Renderer::render(const World& w, const Camera& cam, const FrameEffects& fx, cv::Mat& out) {
  const cv::Size size(cam.K.width, cam.K.height);
  color_.create(size, CV_8UC3);
  hmap_.create(size, CV_32F);
  mat_.create(size, CV_8U);
  shadow_.create(size, CV_8U);
  shadow_.setTo(0);
  draw_faces(w, cam);
  const double psf = w.cond.psf_sigma;
  if (psf > 0.2) cv::GaussianBlur(color_, color_, cv::Size(0, 0), psf);
  shade_pixels(w, cam);
  cv::Point2d blur = fx.blur;
  if (w.cond.blur_px > 0)
    blur += cv::Point2d(std::cos(w.cond.blur_angle), std::sin(w.cond.blur_angle)) * (w.cond.blur_px * cam.K.width / 1280.0);
  if (!w.glares.empty()) apply_glare(w, cam);
  if (std::hypot(blur.x, blur.y) >= 1.0) apply_motion_blur(blur);
  if (w.cond.defocus_px > 0) apply_defocus(w.cond.defocus_px * cam.K.width / 1280.0);
  if (w.cond.rain || w.cond.lens_drops > 0) apply_rain(w, cam, fx);
  finish(w, cam, fx, out);
}

void Renderer::draw_faces(const World& w, const Camera& cam) {
  const int W = cam.K.width, H = cam.K.height;
  const cv::Matx33d Rt = cam.pose.R.t();
  const Vec3 C = cam.pose.C;
  // Ground.
  {
    const Texture& g = w.ground;
    double depth = C[2] / std::max(0.05, -cam.axis()[2]);
    const double gsd = depth / cam.K.fx;
    int level = 0;
    while (level + 1 < static_cast<int>(g.levels.size()) && g.mpp * (1 << (level + 1)) <= gsd * 1.2) ++level;
    const cv::Matx33d Hc = cam.plane_homography(Vec3(w.gx0, w.gy1, 0), Vec3(g.mpp, 0, 0), Vec3(0, -g.mpp, 0));
    const cv::Matx33d M = level_map(level) * Hc.inv() * cv::Matx33d(1, 0, 0.5, 0, 1, 0.5, 0, 0, 1);
    cv::warpPerspective(g.levels[level], color_, cv::Mat(M), color_.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                        cv::BORDER_REFLECT);
    hmap_.setTo(0);
    mat_.setTo(kMatGround);
  }
  const double shadow_sigma_m = w.cond.shadow_blur;
  const double center_depth = C[2] / std::max(0.05, -cam.axis()[2]);
  const double guard_x0 = -2.0 * W, guard_x1 = 3.0 * W, guard_y0 = -2.0 * H, guard_y1 = 3.0 * H;
  std::vector<Vec3> cpts;
  std::vector<cv::Point> dpts;
  std::vector<std::vector<cv::Point>> batch;
  Poly poly;
  auto project_face = [&](const Face& f, double& mean_depth) -> bool {
    cpts.clear();
    for (const Vec3& p : f.pts) cpts.push_back(Rt * (p - C));
    const auto clipped = clip_near(cpts, kNearZ);
    if (clipped.size() < 3) return false;
    poly.clear();
    mean_depth = 0;
    for (const Vec3& q : clipped) {
      poly.push_back(cam.image_of_camera_point(q));
      mean_depth += q[2];
    }
    mean_depth /= clipped.size();
    const cv::Rect2d b = polygon_bounds(poly);
    if (b.x > W || b.y > H || b.x + b.width < 0 || b.y + b.height < 0) return false;
    if (b.x < guard_x0 || b.y < guard_y0 || b.x + b.width > guard_x1 || b.y + b.height > guard_y1)
      poly = clip_rect(poly, guard_x0, guard_y0, guard_x1, guard_y1);
    return poly.size() >= 3;
  };
  for (const Object& o : w.objects) {
    // Cull objects entirely outside the view.
    {
      bool any_front = false;
      double u0 = 1e300, u1 = -1e300, v0 = 1e300, v1 = -1e300;
      bool all_front = true;
      for (int i = 0; i < 8; ++i) {
        const Vec3 p(i & 1 ? o.bmax[0] : o.bmin[0], i & 2 ? o.bmax[1] : o.bmin[1], i & 4 ? o.bmax[2] : o.bmin[2]);
        const Vec3 c = Rt * (p - C);
        if (c[2] > kNearZ) {
          any_front = true;
          const Pt uv = cam.image_of_camera_point(c);
          u0 = std::min(u0, uv.x); u1 = std::max(u1, uv.x);
          v0 = std::min(v0, uv.y); v1 = std::max(v1, uv.y);
        } else {
          all_front = false;
        }
      }
      if (!any_front) continue;
      if (all_front && (u1 < 0 || u0 > W || v1 < 0 || v0 > H)) continue;
    }
    const bool shadow_obj = !o.faces.empty() && o.faces[0].shadow;
    if (shadow_obj) {
      cv::Rect roi;
      for (const Face& f : o.faces) {
        double d;
        if (!project_face(f, d)) continue;
        to_draw(poly, dpts);
        cv::fillConvexPoly(shadow_, dpts, cv::Scalar(255), cv::LINE_AA, 4);
        const cv::Rect2d b = polygon_bounds(poly);
        const cv::Rect r(static_cast<int>(std::floor(b.x)) - 1, static_cast<int>(std::floor(b.y)) - 1,
                         static_cast<int>(std::ceil(b.width)) + 3, static_cast<int>(std::ceil(b.height)) + 3);
        roi = roi.area() ? (roi | r) : r;
      }
      roi &= cv::Rect(0, 0, W, H);
      if (roi.area() <= 0) continue;
      const double sig_px = shadow_sigma_m * cam.K.fx / std::max(0.1, center_depth - o.sort_z);
      cv::Rect broi = roi;
      if (sig_px > 0.6) {
        const int pad = static_cast<int>(std::ceil(std::min(sig_px, 25.0) * 3));
        broi = cv::Rect(roi.x - pad, roi.y - pad, roi.width + 2 * pad, roi.height + 2 * pad) & cv::Rect(0, 0, W, H);
        cv::Mat s = shadow_(broi);
        cv::GaussianBlur(s, s, cv::Size(0, 0), std::min(sig_px, 25.0));
      }
      const float k = static_cast<float>(w.cond.shadow_strength / 255.0);
      for (int y = broi.y; y < broi.y + broi.height; ++y) {
        uchar* m = shadow_.ptr<uchar>(y);
        cv::Vec3b* c = color_.ptr<cv::Vec3b>(y);
        for (int x = broi.x; x < broi.x + broi.width; ++x) {
          if (!m[x]) continue;
          // skylight keeps shadows bluish: blue is darkened least
          const float g = k * m[x];
          c[x] = cv::Vec3b(cv::saturate_cast<uchar>(c[x][0] * (1.f - 0.82f * g)), cv::saturate_cast<uchar>(c[x][1] * (1.f - 0.93f * g)),
                           cv::saturate_cast<uchar>(c[x][2] * (1.f - g)));
          m[x] = 0;
        }
      }
      continue;
    }
    for (size_t fi = 0; fi < o.faces.size(); ++fi) {
      const Face& f = o.faces[fi];
      if (f.cull && (C - f.pts[0]).dot(f.normal) <= 0) continue;
      // Runs of QR modules are filled together so that shared edges leave no seams.
      if (f.material == kMatQr && f.texture < 0) {
        batch.clear();
        size_t fj = fi;
        for (; fj < o.faces.size() && o.faces[fj].material == kMatQr && o.faces[fj].texture < 0; ++fj) {
          double d;
          if (!project_face(o.faces[fj], d)) continue;
          to_draw(poly, dpts);
          batch.push_back(dpts);
        }
        if (!batch.empty())
          cv::fillPoly(color_, batch, cv::Scalar(f.color[0], f.color[1], f.color[2]), cv::LINE_AA, 4);
        fi = fj - 1;
        continue;
      }
      double depth;
      if (!project_face(f, depth)) continue;
      to_draw(poly, dpts);
      double zmean = 0;
      for (const Vec3& p : f.pts) zmean += p[2];
      zmean /= f.pts.size();
      if (f.texture < 0) {
        cv::fillConvexPoly(color_, dpts, cv::Scalar(f.color[0], f.color[1], f.color[2]), cv::LINE_AA, 4);
      } else {
        const Texture& t = w.textures[f.texture];
        const double gsd = depth / cam.K.fx;
        int level = 0;
        while (level + 1 < static_cast<int>(t.levels.size()) && t.mpp * (1 << (level + 1)) <= gsd * 1.2) ++level;
        const cv::Rect2d b = polygon_bounds(poly);
        cv::Rect roi(static_cast<int>(std::floor(b.x - 0.5)) - 1, static_cast<int>(std::floor(b.y - 0.5)) - 1,
                     static_cast<int>(std::ceil(b.width)) + 4, static_cast<int>(std::ceil(b.height)) + 4);
        roi &= cv::Rect(0, 0, W, H);
        if (roi.area() <= 0) continue;
        // texel (s, t) -> continuous pixel
        const cv::Matx33d Hc = cam.plane_homography(f.O, f.du, f.dv);
        const cv::Matx33d M = level_map(level) * Hc.inv() * cv::Matx33d(1, 0, 0.5 + roi.x, 0, 1, 0.5 + roi.y, 0, 0, 1);
        tmp_.create(roi.size(), CV_8UC3);
        cv::warpPerspective(t.levels[level], tmp_, cv::Mat(M), roi.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                            cv::BORDER_REFLECT);
        mask_.create(roi.size(), CV_8U);
        mask_.setTo(0);
        for (cv::Point& p : dpts) p -= cv::Point(roi.x * 16, roi.y * 16);
        cv::fillConvexPoly(mask_, dpts, cv::Scalar(255), cv::LINE_AA, 4);
        const float s = f.shade;
        for (int y = 0; y < roi.height; ++y) {
          const uchar* m = mask_.ptr<uchar>(y);
          const cv::Vec3b* src = tmp_.ptr<cv::Vec3b>(y);
          cv::Vec3b* dst = color_.ptr<cv::Vec3b>(roi.y + y) + roi.x;
          for (int x = 0; x < roi.width; ++x) {
            if (!m[x]) continue;
            const float a = m[x] * (1.f / 255.f), sa = s * a, ia = 1.f - a;
            for (int c = 0; c < 3; ++c) dst[x][c] = cv::saturate_cast<uchar>(src[x][c] * sa + dst[x][c] * ia);
          }
        }
        for (cv::Point& p : dpts) p += cv::Point(roi.x * 16, roi.y * 16);
      }
      cv::fillConvexPoly(hmap_, dpts, cv::Scalar(zmean), cv::LINE_8, 4);
      cv::fillConvexPoly(mat_, dpts, cv::Scalar(f.material), cv::LINE_8, 4);
    }
  }
}

void Renderer::shade_pixels(const World& w, const Camera& cam) {
  const Conditions& c = w.cond;
  const int W = cam.K.width, H = cam.K.height;
  f32_.create(H, W, CV_32FC3);
  const Shared& sh = shared();
  const float* tA = sh.tileA.ptr<float>();
  const float* tB = sh.tileB.ptr<float>();
  const Vec3 C = cam.pose.C;
  const cv::Matx33d& R = cam.pose.R;
  // ray(u, v) = r0 + u * ru + v * rv
  const Vec3 ru = R * Vec3(1.0 / cam.K.fx, 0, 0), rv = R * Vec3(0, 1.0 / cam.K.fy, 0);
  const Vec3 r0 = R * Vec3(-cam.K.cx / cam.K.fx, -cam.K.cy / cam.K.fy, 1.0);
  // Detail octaves: world scale s_k; weight by how many pixels a texel covers (fade in from 0.7 px,
  // full from 2.5 px). Only the three finest visible octaves are used: coarser variation is in the
  // textures already.
  const double center_depth = std::max(0.05, (C[2] - hmap_.at<float>(H / 2, W / 2)) / std::max(0.05, -cam.axis()[2]));
  struct Oct { float inv_s, ox, oy, w; const float* t; };
  std::vector<Oct> octs;
  double wsum2 = 0;
  for (int k = 0; k < 9 && octs.size() < 3; ++k) {
    const double s = 0.0005 * std::pow(3.0, k);
    const float wk = smooth(0.7f, 2.5f, static_cast<float>(s * cam.K.fx / center_depth));
    if (wk < 0.02f) continue;
    octs.push_back({static_cast<float>(1.0 / s), 37.f * k, 91.f * k, wk, k % 2 ? tB : tA});
    wsum2 += wk * wk;
  }
  const float wnorm = static_cast<float>(0.5 / std::sqrt(wsum2 + 1e-9));
  // Lighting.
  const bool night = c.lighting == Lighting::Night;
  cv::Vec3f base_light = night ? c.ambient_tint * static_cast<float>(c.ambient) : c.tint * static_cast<float>(c.gain);
  // Lights that can reach the visible ground (lit disc around the axis' ground point vs the
  // footprint of the view).
  std::vector<Light> lights;
  {
    std::vector<Vec3> fp;
    cv::Rect2d view(-1e9, -1e9, 2e9, 2e9);
    if (cam.footprint(0, fp)) {
      double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
      for (const Vec3& p : fp) {
        x0 = std::min(x0, p[0]); x1 = std::max(x1, p[0]);
        y0 = std::min(y0, p[1]); y1 = std::max(y1, p[1]);
      }
      view = cv::Rect2d(x0 - 5, y0 - 5, x1 - x0 + 10, y1 - y0 + 10);
    }
    for (const Light& L : w.lights) {
      if (L.dir[2] < -0.05) {
        const double t = -L.pos[2] / L.dir[2];
        const Vec3 a = L.pos + t * L.dir;
        const double th = std::acos(std::max(-1.0, std::min(1.0, L.cos_outer)));
        const double R = (th < 1.45 ? t * std::tan(th) * 1.5 : 1e9) + 2;
        const double nx = std::max(view.x, std::min(a[0], view.x + view.width));
        const double ny = std::max(view.y, std::min(a[1], view.y + view.height));
        if (std::hypot(a[0] - nx, a[1] - ny) > R) continue;
      }
      lights.push_back(L);
    }
  }
  if (c.downlight) {
    Light d;
    d.pos = C;
    d.dir = cam.axis() / cv::norm(cam.axis());
    d.cos_outer = std::cos(deg2rad(50));
    d.cos_inner = std::cos(deg2rad(22));
    d.intensity = 1.6;
    d.color = cv::Vec3f(1.0f, 0.98f, 0.95f);
    lights.push_back(d);
  }
  const float light_scale = night ? 1.f : 0.6f;
  auto light_at = [&](double X, double Y, double Z) {
    cv::Vec3f L = base_light;
    for (const Light& l : lights) {
      const double dx = X - l.pos[0], dy = Y - l.pos[1], dz = Z - l.pos[2];
      const double d2 = dx * dx + dy * dy + dz * dz;
      if (d2 < 1e-6) continue;
      const double inv = 1.0 / std::sqrt(d2);
      const double ca = (dx * l.dir[0] + dy * l.dir[1] + dz * l.dir[2]) * inv;
      if (ca <= l.cos_outer) continue;
      const double inc = std::max(0.0, -dz * inv);
      const float e = static_cast<float>(l.intensity * inc / d2) * smooth(static_cast<float>(l.cos_outer), static_cast<float>(l.cos_inner), static_cast<float>(ca));
      L += l.color * (e * light_scale);
    }
    return L;
  };
  // Auto exposure at night: keep the lit landing area at a sensible level.
  float exposure = 1.f;
  if (night || (!lights.empty() && c.lighting == Lighting::LowLight)) {
    Vec3 P;
    double best = 0;
    if (!w.nests.empty()) {
      const Vec3 t = w.nests[0].target();
      const cv::Vec3f L = light_at(t[0], t[1], t[2]);
      best = (L[0] + L[1] + L[2]) / 3.0;
    }
    if (cam.axis_hit(0, P)) {
      const cv::Vec3f L = light_at(P[0], P[1], hmap_.at<float>(H / 2, W / 2));
      best = std::max(best, (L[0] + L[1] + L[2]) / 3.0);
    }
    if (night) exposure = static_cast<float>(std::min(2.0, std::max(0.02, c.gain * 0.62 / std::max(best, 1e-3))));
  }
  const bool need_lights = !lights.empty();
  const bool fog = c.fog_visibility < 1e8;
  const float ext = static_cast<float>(3.0 / c.fog_visibility);
  const float sat = static_cast<float>(c.saturation), con = static_cast<float>(c.contrast);
  const float wet = c.wet ? 0.72f : 1.f;
  const cv::Vec3f fogc = c.fog_color * (night ? 1.f : static_cast<float>(std::min(1.1, c.gain + 0.1)));
  const float pivot = 110.f;
  const float Cx = static_cast<float>(C[0]), Cy = static_cast<float>(C[1]), Cz = static_cast<float>(C[2]);
  // out = con * (lum + sat * (c*L - lum)) + pivot * (1 - con), lum = w . (c*L): linear in c.
  float Mc[9];
  {
    const float wl[3] = {0.114f, 0.587f, 0.299f};
    const cv::Vec3f Le = base_light * exposure;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) Mc[i * 3 + j] = con * ((1 - sat) * wl[j] + (i == j ? sat : 0.f)) * Le[j];
  }
  const float off = pivot * (1 - con);
  const int n_oct = static_cast<int>(octs.size());
  // The detail's strength per material, the ground's and the roads' scaled by the ground's grain and
  // the roofs' raised by their grime (World::ground_grain, roof_grime; 1 and 0: kDetailAmp as is).
  float detail_amp[kMatCount];
  std::copy(std::begin(kDetailAmp), std::end(kDetailAmp), detail_amp);
  detail_amp[kMatGround] *= w.ground_grain;
  detail_amp[kMatRoad] *= w.ground_grain;
  detail_amp[kMatRoof] += w.roof_grime;
  for (int y = 0; y < H; ++y) {
    const cv::Vec3b* col = color_.ptr<cv::Vec3b>(y);
    const float* hm = hmap_.ptr<float>(y);
    const uchar* mt = mat_.ptr<uchar>(y);
    cv::Vec3f* out = f32_.ptr<cv::Vec3f>(y);
    const double v = y + 0.5;
    const float rx0 = static_cast<float>(r0[0] + 0.5 * ru[0] + v * rv[0]);
    const float ry0 = static_cast<float>(r0[1] + 0.5 * ru[1] + v * rv[1]);
    const float rz0 = static_cast<float>(r0[2] + 0.5 * ru[2] + v * rv[2]);
    const float dx = static_cast<float>(ru[0]), dy = static_cast<float>(ru[1]), dz = static_cast<float>(ru[2]);
    for (int x = 0; x < W; ++x) {
      const float rx = rx0 + x * dx, ry = ry0 + x * dy, rz0x = rz0 + x * dz;
      const float rz = rz0x < -1e-6f ? rz0x : -1e-6f;
      const float t = (hm[x] - Cz) / rz;
      const float X = Cx + t * rx, Y = Cy + t * ry;
      const uint8_t m = mt[x];
      float d = 1.f;
      const float amp = detail_amp[m < kMatCount ? m : 0];
      if (amp > 0) {
        float s = 0;
        for (int k = 0; k < n_oct; ++k) {
          const Oct& o = octs[k];
          s += o.w * tile_sample(o.t, X * o.inv_s + o.ox, Y * o.inv_s + o.oy);
        }
        d = 1.f + amp * s * wnorm;
        d = d < 0.55f ? 0.55f : (d > 1.45f ? 1.45f : d);
      }
      if (wet < 1.f && (m == kMatGround || m == kMatRoof || m == kMatRoad)) d *= wet;
      float b, g, r;
      cv::Vec3f L = base_light * exposure;
      if (!need_lights) {  // constant light: one 3x3 colour matrix (light, saturation, contrast)
        const float cb = col[x][0] * d, cg = col[x][1] * d, cr = col[x][2] * d;
        b = Mc[0] * cb + Mc[1] * cg + Mc[2] * cr + off;
        g = Mc[3] * cb + Mc[4] * cg + Mc[5] * cr + off;
        r = Mc[6] * cb + Mc[7] * cg + Mc[8] * cr + off;
      } else {
        L = light_at(X, Y, hm[x]) * exposure;
        b = col[x][0] * d * L[0];
        g = col[x][1] * d * L[1];
        r = col[x][2] * d * L[2];
        const float lum = 0.114f * b + 0.587f * g + 0.299f * r;
        b = (lum + sat * (b - lum) - pivot) * con + pivot;
        g = (lum + sat * (g - lum) - pivot) * con + pivot;
        r = (lum + sat * (r - lum) - pivot) * con + pivot;
      }
      if (fog) {
        const float dist = t * std::sqrt(rx * rx + ry * ry + rz * rz);
        const float patch = 0.75f + 0.25f * tile_sample(tB, X * 0.03f + 11.f, Y * 0.03f + 5.f);
        const float f = 1.f - std::exp(-ext * dist * std::max(0.2f, patch));
        cv::Vec3f fc = fogc;
        if (night && need_lights) fc += L * 12.f;  // light scattered in the fog
        b += (fc[0] - b) * f;
        g += (fc[1] - g) * f;
        r += (fc[2] - r) * f;
      }
      out[x] = cv::Vec3f(b, g, r);
    }
  }
}

void Renderer::apply_motion_blur(cv::Point2d b) {
  const double len = std::hypot(b.x, b.y);
  const int n = std::min(64, static_cast<int>(std::ceil(len)) + 1);
  const int W = f32_.cols, H = f32_.rows;
  acc_.create(f32_.size(), CV_32FC3);
  acc_.setTo(0);
  const float wt = 1.f / n;
  for (int k = 0; k < n; ++k) {
    const double a = (n == 1 ? 0.0 : static_cast<double>(k) / (n - 1)) - 0.5;
    const int dx = static_cast<int>(std::lround(a * b.x)), dy = static_cast<int>(std::lround(a * b.y));
    for (int y = 0; y < H; ++y) {
      const int sy = std::min(H - 1, std::max(0, y + dy));
      const cv::Vec3f* src = f32_.ptr<cv::Vec3f>(sy);
      cv::Vec3f* dst = acc_.ptr<cv::Vec3f>(y);
      const int x0 = std::max(0, -dx), x1 = std::min(W, W - dx);
      for (int x = 0; x < x0; ++x) dst[x] += src[0] * wt;
      for (int x = x0; x < x1; ++x) dst[x] += src[x + dx] * wt;
      for (int x = std::max(x1, x0); x < W; ++x) dst[x] += src[W - 1] * wt;
    }
  }
  std::swap(f32_, acc_);
}

// Sun glare on glossy lids: a soft white highlight around the projected point (before the
// blurs, so it is smeared with the scene).
void Renderer::apply_glare(const World& w, const Camera& cam) {
  constexpr float kGlareWhite = 275.f;  // a little above white: the centre of a strong glare clips
  const int W = f32_.cols, H = f32_.rows;
  for (const Glare& g : w.glares) {
    Pt uv;
    if (!cam.project(g.at, uv)) continue;
    const double depth = cam.to_camera(g.at)[2];
    const double sigma = std::max(0.7, 0.5 * g.radius * cam.K.fx / depth);
    const int r = static_cast<int>(std::ceil(3 * sigma));
    const int x0 = std::max(0, static_cast<int>(uv.x) - r), x1 = std::min(W, static_cast<int>(uv.x) + r + 1);
    const int y0 = std::max(0, static_cast<int>(uv.y) - r), y1 = std::min(H, static_cast<int>(uv.y) + r + 1);
    const float inv = static_cast<float>(-0.5 / (sigma * sigma));
    for (int y = y0; y < y1; ++y) {
      cv::Vec3f* p = f32_.ptr<cv::Vec3f>(y);
      const float dy = static_cast<float>(y + 0.5 - uv.y);
      for (int x = x0; x < x1; ++x) {
        const float dx = static_cast<float>(x + 0.5 - uv.x);
        const float k = g.strength * std::exp((dx * dx + dy * dy) * inv);
        for (int c = 0; c < 3; ++c) p[x][c] += (kGlareWhite - p[x][c]) * k;
      }
    }
  }
}

// Out-of-focus lens: a uniform disc of the given radius (pixels).
void Renderer::apply_defocus(double radius_px) {
  if (radius_px < 0.5) return;
  const int r = static_cast<int>(std::ceil(radius_px));
  cv::Mat k = cv::Mat::zeros(2 * r + 1, 2 * r + 1, CV_32F);
  cv::circle(k, cv::Point(r, r), r, cv::Scalar(1), -1, cv::LINE_AA);
  k /= cv::sum(k)[0];
  cv::filter2D(f32_, acc_, -1, k, cv::Point(-1, -1), 0, cv::BORDER_REPLICATE);
  std::swap(f32_, acc_);
}

void Renderer::apply_rain(const World& w, const Camera& cam, const FrameEffects& fx) {
  const Conditions& c = w.cond;
  const int W = cam.K.width, H = cam.K.height;
  const double scale = W / 1280.0;
  const float lv = c.lighting == Lighting::Night ? 0.25f : static_cast<float>(std::min(1.0, c.gain));
  if (c.rain) {
    Rng rng(mix_seed(fx.seed, 0x7A1));
    cv::Mat streak = cv::Mat::zeros(H, W, CV_8U);
    // Vertical lines vanish at the nadir: streaks point to the projection of "down".
    const Vec3 down_c = cam.pose.R.t() * Vec3(0, 0, -1);
    const Pt vp = down_c[2] > 1e-6 ? cam.image_of_camera_point(down_c) : Pt(W / 2.0, H / 2.0);
    const int n = static_cast<int>(c.rain_density * W * H / 1e6);
    for (int i = 0; i < n; ++i) {
      const Pt p(rng.uniform(0, W), rng.uniform(0, H));
      Pt d = p - vp;
      const double dl = std::hypot(d.x, d.y);
      d = dl > 1 ? d * (1.0 / dl) : Pt(0, 1);
      const double L = rng.uniform(8, 32) * scale * (1.0 + 1.5 * dl / W);
      const Pt q = p - d * L;
      cv::line(streak, cv::Point(cvRound(p.x * 16), cvRound(p.y * 16)), cv::Point(cvRound(q.x * 16), cvRound(q.y * 16)),
               cv::Scalar(rng.uniform(90, 255)), 1, cv::LINE_AA, 4);
    }
    cv::GaussianBlur(streak, streak, cv::Size(0, 0), 0.7 * std::max(1.0, scale));
    const float a = static_cast<float>(c.rain_alpha) / 255.f;
    const float S = 235.f * lv;
    for (int y = 0; y < H; ++y) {
      const uchar* m = streak.ptr<uchar>(y);
      cv::Vec3f* o = f32_.ptr<cv::Vec3f>(y);
      for (int x = 0; x < W; ++x) {
        if (!m[x]) continue;
        const float k = a * m[x];
        o[x] = o[x] * (1 - k) + cv::Vec3f(S, S, S) * k;
      }
    }
  }
  if (c.lens_drops > 0) {
    // Drops on the lens: a blurred, slightly magnified and brightened disc with a bright rim.
    Rng rng(mix_seed(fx.persistent_seed, 0xD209));
    for (int i = 0; i < c.lens_drops; ++i) {
      const double R = rng.uniform(0.012, 0.04) * W;
      const Pt p(rng.uniform(0, W), rng.uniform(0, H));
      const int r = static_cast<int>(R) + 2;
      cv::Rect roi(static_cast<int>(p.x) - r, static_cast<int>(p.y) - r, 2 * r, 2 * r);
      roi &= cv::Rect(0, 0, W, H);
      if (roi.width < 4 || roi.height < 4) continue;
      cv::Mat blurred;
      cv::GaussianBlur(f32_(roi), blurred, cv::Size(0, 0), std::max(1.0, R / 5));
      for (int y = 0; y < roi.height; ++y) {
        cv::Vec3f* o = f32_.ptr<cv::Vec3f>(roi.y + y) + roi.x;
        const cv::Vec3f* b = blurred.ptr<cv::Vec3f>(y);
        for (int x = 0; x < roi.width; ++x) {
          const double q = std::hypot(roi.x + x + 0.5 - p.x, roi.y + y + 0.5 - p.y) / R;
          if (q >= 1) continue;
          const float k = static_cast<float>(std::min(1.0, (1 - q) * 5));
          const float gain = static_cast<float>(1.06 + (q > 0.75 ? 0.25 * (q - 0.75) / 0.25 : 0.0));
          o[x] = o[x] * (1 - k) + b[x] * (k * gain);
        }
      }
    }
  }
}

void Renderer::finish(const World& w, const Camera& cam, const FrameEffects& fx, cv::Mat& out) {
  const Conditions& c = w.cond;
  const int W = cam.K.width, H = cam.K.height;
  out.create(H, W, CV_8UC3);
  const float* nz = shared().noise.ptr<float>();
  Rng rng(mix_seed(fx.seed, 0x0153));
  int ox[3], oy[3];
  for (int k = 0; k < 3; ++k) {
    ox[k] = rng.integer(0, kNoise - 1);
    oy[k] = rng.integer(0, kNoise - 1);
  }
  const float read2 = static_cast<float>(c.noise_read * c.noise_read), shot = static_cast<float>(c.noise_shot);
  const float vig = static_cast<float>(c.vignette);
  const float cx = W / 2.f, cy = H / 2.f, inv_r2 = 1.f / (cx * cx + cy * cy);
  const cv::Vec3f wb = c.white_balance;
  for (int y = 0; y < H; ++y) {
    const cv::Vec3f* src = f32_.ptr<cv::Vec3f>(y);
    cv::Vec3b* dst = out.ptr<cv::Vec3b>(y);
    const float dy = y + 0.5f - cy;
    // rolling exposure: the rows are exposed one after another under a flickering / changing light
    const float row = static_cast<float>(1.0 + c.rolling_ramp * ((y + 0.5) / H - 0.5) +
                                         c.rolling_amp * std::sin(2 * kPi * (y + 0.5) / (c.rolling_period * H) + c.rolling_phase));
    for (int x = 0; x < W; ++x) {
      const float dx = x + 0.5f - cx;
      const float g = (1.f - vig * (dx * dx + dy * dy) * inv_r2) * row;
      for (int k = 0; k < 3; ++k) {
        float v = src[x][k] * g * wb[k];
        v = v < 0 ? 0 : v;
        const float n = nz[((y + oy[k]) & (kNoise - 1)) * kNoise + ((x + ox[k]) & (kNoise - 1))];
        v += n * std::sqrt(read2 + shot * v);
        dst[x][k] = cv::saturate_cast<uchar>(v);
      }
    }
  }
  if (std::abs(c.gamma - 1.0) > 1e-6) {  // tone curve of the camera
    cv::Mat lut(1, 256, CV_8U);
    for (int i = 0; i < 256; ++i) lut.at<uchar>(i) = cv::saturate_cast<uchar>(255.0 * std::pow(i / 255.0, 1.0 / c.gamma));
    cv::LUT(out, lut, out);
  }
}

}  // namespace aerolite::synth
