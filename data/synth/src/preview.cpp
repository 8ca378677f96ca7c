#include "aerolite/synth/preview.h"

#include "aerolite/synth/landing.h"
#include "aerolite/synth/still.h"
#include "aerolite/synth/util.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cstdio>
#include <filesystem>
#include <functional>
#include <stdexcept>

namespace aerolite::synth {

namespace {

// One rendered still: what it must contain, the generator settings, and optional hooks.
struct Shot {
  const char* label = "";
  StillPlanItem plan;
  StillConfig cfg;
  uint64_t seed = 0;
  bool overlay = false;                              // draw the label polygons
  std::function<bool(const StillSample&)> want;      // retry other seeds until true (up to 64)
  std::function<void(Conditions&)> tweak;            // camera effects forced for the picture
};

// A picture: one shot, or a mosaic of shots two to a row (family previews).
struct Picture {
  const char* name;
  const char* caption;
  std::vector<Shot> shots;
};

Shot shot(const char* label, int nests, bool qr, bool roof, int houses, const char* light, double amin, double amax, uint64_t seed) {
  Shot s;
  s.label = label;
  s.plan.nests = nests;
  s.plan.qr = {qr, false};
  s.plan.on_roof = roof;
  s.plan.houses = houses;
  s.cfg.lighting = light;
  s.cfg.rain = s.cfg.fog = s.cfg.blur = 0;
  s.cfg.altitude_min = amin;
  s.cfg.altitude_max = amax;
  s.cfg.center_sigma = 0.15;
  s.cfg.offset_share = 0;
  s.seed = seed;
  return s;
}

// A variant of a shot: its tile label and seed.
Shot named(Shot s, const char* label, uint64_t seed) {
  s.label = label;
  s.seed = seed;
  return s;
}

// Restricts a key of the shot's look to one value.
Shot only(Shot s, LookKey key, int value) {
  s.cfg.look.allowed[static_cast<int>(key)] = 1u << value;
  return s;
}

// The condition gallery: the original look (families off), so the pictures show the conditions.
std::vector<Picture> condition_pictures() {
  auto one = [](const char* name, const char* caption, Shot s) {
    s.cfg.look.families = 0;
    return Picture{name, caption, {s}};
  };
  std::vector<Picture> g;
  g.push_back(one("day", "Day, nest with QR code on a roof, 12 m", shot("", 1, true, true, 2, "day", 11, 13, 101)));
  g.push_back(one("overcast", "Overcast, nest on a ground pad, 6 m", shot("", 1, true, false, 0, "overcast", 5.5, 6.5, 102)));
  g.push_back(one("lowlight", "Low light (dusk), 9 m", shot("", 1, true, true, 1, "low", 8.5, 9.5, 103)));
  g.push_back(one("night", "Night with the spotlight on the landing area, 10 m", shot("", 1, true, false, 1, "night", 9.5, 10.5, 104)));
  Shot rain = shot("", 1, true, true, 2, "overcast", 14, 16, 105);
  rain.cfg.rain = 1;
  g.push_back(one("rain", "Rain (streaks towards the nadir, wet surfaces, lens drops), 15 m", rain));
  Shot fog = shot("", 1, false, false, 2, "overcast", 23, 25, 106);
  fog.cfg.fog = 1;
  g.push_back(one("fog", "Fog, 24 m", fog));
  Shot blur = shot("", 1, true, true, 1, "day", 4.5, 5.5, 107);
  blur.cfg.blur = 1;
  g.push_back(one("motion_blur", "Motion blur, 5 m", blur));
  g.push_back(one("high_altitude", "High altitude, tiny target (34 m)", shot("", 1, true, false, 3, "day", 33, 35, 108)));
  g.push_back(one("touchdown", "Near touchdown (0.6 m): the QR code fills the frame", shot("", 1, true, false, 0, "day", 0.55, 0.65, 109)));
  Shot d = shot("", 1, false, false, 1, "day", 17, 19, 113);
  d.cfg.scene = static_cast<int>(SceneType::Industrial);
  d.cfg.distractors = 2.5;
  g.push_back(one("distractors", "Distractors: white boxes, containers, cars, trees, roads (industrial)", d));
  Shot lab = shot("", 1, true, true, 2, "day", 7, 8, 111);
  lab.overlay = true;
  g.push_back(one("labels", "Labels: Nest (red), QRcode (green), House (blue) polygons", lab));
  return g;
}

Picture nest_picture() {
  const Shot b = shot("", 1, true, false, 0, "day", 2.6, 3.2, 0);
  auto nest = [&](NestDesign d, NestColor c) { return only(only(b, LookKey::Nest, static_cast<int>(d)), LookKey::Color, static_cast<int>(c)); };
  Shot hangar = named(nest(NestDesign::Hangar, NestColor::Grey), "hangar, grey", 204);
  hangar.cfg.altitude_min = 3.0;
  hangar.cfg.altitude_max = 3.4;
  return {"family_nest", "Nest family: designs, colours, sizes, weathering",
          {named(nest(NestDesign::Box, NestColor::Yellow), "closed box, yellow", 201),
           named(only(b, LookKey::Nest, static_cast<int>(NestDesign::Open)), "open lid", 202),
           named(nest(NestDesign::Pad, NestColor::Black), "pad on a base, black", 203), hangar}};
}

Picture marker_picture() {
  const Shot b = only(only(shot("", 1, true, false, 0, "day", 1.3, 1.8, 0), LookKey::Nest, 0), LookKey::Color, 0);
  auto marker = [&](MarkerKind k) { return only(b, LookKey::Marker, static_cast<int>(k)); };
  Shot shade = named(b, "shadow band / debris", 214);
  shade.want = [](const StillSample& s) { return s.world->nests[0].marker_shadow || s.world->nests[0].debris > 0; };
  return {"family_marker",
          "Marker family: QR / ArUco / AprilTag / Data Matrix / Aztec-like, H pad, rings, 15-70 % of the deck, shadow, debris, glare",
          {named(marker(MarkerKind::Qr), "QR code", 211), named(marker(MarkerKind::Aruco), "ArUco-like", 212),
           named(marker(MarkerKind::AprilTag), "AprilTag-like", 213),
           named(marker(MarkerKind::DataMatrix), "Data Matrix-like", 215),
           named(marker(MarkerKind::Aztec), "Aztec-like", 216), named(marker(MarkerKind::HPad), "H pad", 217),
           named(marker(MarkerKind::Rings), "ring target", 218), shade}};
}

// Share of the frame covered by House labels (previews that should show the roofs).
double house_share(const StillSample& s) {
  double a = 0;
  for (const Instance& l : s.labels) a += l.cls == kHouse ? l.area : 0;
  return a / (static_cast<double>(s.cam.K.width) * s.cam.K.height);
}

// True when a labelled house carries a slope item of this kind on a plane facing the camera, in
// the middle of the frame.
bool house_has(const StillSample& s, SlopeKind kind) {
  for (const Instance& l : s.labels)
    for (const SlopeItem& it : s.world->slope_items) {
      if (l.cls != kHouse || it.house != l.ref || it.kind != kind) continue;
      const auto p = s.world->houses[static_cast<size_t>(l.ref)].roof_faces()[static_cast<size_t>(it.plane)];
      Vec3 n = (p[1] - p[0]).cross(p[2] - p[0]);
      if (n[2] < 0) n = -n;
      // the item's centre well inside the frame (bilinear in the plane's corners)
      const Vec3 top0 = p.size() > 3 ? p[3] : p[2];
      const double u = 0.5 * (it.u0 + it.u1), v = 0.5 * (it.v0 + it.v1);
      const Vec3 a = p[0] + u * (p[1] - p[0]), b = top0 + u * (p[2] - top0);
      Pt uv;
      const bool in_view = s.cam.project(a + v * (b - a), uv) && uv.x > 0.15 * s.cam.K.width && uv.x < 0.85 * s.cam.K.width &&
                           uv.y > 0.25 * s.cam.K.height && uv.y < 0.85 * s.cam.K.height;
      if ((s.cam.pose.C - p[0]).dot(n) > 0 && in_view) return true;
    }
  return false;
}

Picture house_picture() {
  Shot b = shot("", 0, false, false, 1, "day", 12, 16, 0);
  b.cfg.scene = static_cast<int>(SceneType::Suburban);
  b.want = [](const StillSample& s) { return house_share(s) > 0.3; };
  auto roof = [&](RoofType t) { return only(b, LookKey::Roof, static_cast<int>(t)); };
  Shot gable = named(roof(RoofType::Gable), "gable roofs, ridge tiles", 222);
  gable.want = [](const StillSample& s) { return house_share(s) > 0.3 && house_has(s, SlopeKind::RidgeCap); };
  Shot items = named(b, "solar panels on a slope", 224);
  items.cfg.look.allowed[static_cast<int>(LookKey::Roof)] = 0b110u;
  items.want = [](const StillSample& s) { return house_share(s) > 0.2 && house_has(s, SlopeKind::Panel); };
  return {"family_house", "House family: flat, gable and hip roofs, materials, colours, roof furniture",
          {named(roof(RoofType::Flat), "flat roofs, parapets", 221), gable, named(roof(RoofType::Hip), "hip roofs", 223), items}};
}

Picture ground_picture() {
  const Shot b = shot("", 1, false, false, 1, "day", 14, 18, 0);
  auto ground = [&](const Shot& s, GroundKind g) { return only(s, LookKey::Ground, static_cast<int>(g)); };
  Shot water = named(ground(b, GroundKind::Water), "water", 233);
  water.want = [](const StillSample& s) { return !s.world->water.empty(); };
  Shot neg = named(ground(shot("", 0, false, false, 0, "day", 8, 11, 0), GroundKind::Gravel), "gravel, decoy pad", 234);
  neg.want = [](const StillSample& s) {  // a decoy pad (no label) in the middle of the frame
    for (const Pad& p : s.world->pads) {
      Pt uv;
      if (s.cam.project(Vec3(p.center.x, p.center.y, 0), uv) && std::abs(uv.x / s.cam.K.width - 0.5) < 0.3 &&
          std::abs(uv.y / s.cam.K.height - 0.55) < 0.25)
        return true;
    }
    return false;
  };
  return {"family_ground", "Ground family: materials, water, hard negatives",
          {named(ground(b, GroundKind::Grass), "grass", 231), named(ground(b, GroundKind::Snow), "snow", 232), water, neg}};
}

Picture camera_picture() {
  const Shot b = shot("", 1, true, true, 1, "day", 8, 10, 241);
  auto with = [&](const char* label, std::function<void(Conditions&)> f) {
    Shot s = b;
    s.label = label;
    s.tweak = std::move(f);
    return s;
  };
  return {"family_camera", "Camera family: white balance, gamma, defocus, rolling exposure, noise, vignetting",
          {with("white balance, gamma", [](Conditions& c) { c.white_balance = cv::Vec3f(0.84f, 1.f, 1.16f); c.gamma = 1.25; }),
           with("defocus", [](Conditions& c) { c.defocus_px = 3.5; }),
           with("rolling exposure", [](Conditions& c) { c.rolling_amp = 0.08; c.rolling_period = 0.12; c.rolling_ramp = 0.15; }),
           with("noise, vignetting", [](Conditions& c) { c.noise_read = 9; c.noise_shot = 0.25; c.vignette = 0.45; })}};
}

Picture geometry_picture() {
  Shot low = shot("2 m", 1, true, false, 0, "day", 2, 2.2, 251);
  Shot high = shot("40 m", 1, false, false, 2, "day", 38, 40, 252);
  Shot narrow = shot("hfov 40, 10 m", 1, true, true, 1, "day", 10, 10.5, 253);
  narrow.cfg.hfov_min = narrow.cfg.hfov_max = 40;
  Shot wide = narrow;
  wide.label = "hfov 95, 10 m";
  wide.cfg.hfov_min = wide.cfg.hfov_max = 95;
  return {"family_geometry", "Geometry family: altitude 0.35-40 m, yaw, tilt up to 15 deg, field of view 35-95 deg", {low, high, narrow, wide}};
}

std::vector<Picture> all_pictures() {
  std::vector<Picture> p = condition_pictures();
  for (Picture f : {nest_picture(), marker_picture(), house_picture(), ground_picture(), camera_picture(), geometry_picture()})
    p.push_back(f);
  return p;
}

cv::Mat render_shot(const Shot& s, uint64_t seed_offset) {
  uint64_t seed = s.seed + seed_offset;
  StillSample smp = make_still(seed, s.plan, s.cfg);
  for (int k = 1; s.want && !s.want(smp) && k < 64; ++k) smp = make_still(seed = s.seed + seed_offset + 1000 * k, s.plan, s.cfg);
  if (s.tweak) s.tweak(smp.world->cond);
  Renderer ren;
  FrameEffects fx;
  fx.seed = fx.persistent_seed = seed;
  cv::Mat img;
  ren.render(*smp.world, smp.cam, fx, img);
  if (s.overlay)
    for (const Instance& l : smp.labels) {
      std::vector<cv::Point> p;
      for (const Pt& q : l.polygon) p.emplace_back(cvRound(q.x * 8), cvRound(q.y * 8));
      const cv::Scalar c = l.cls == kNest ? cv::Scalar(0, 0, 255) : l.cls == kQr ? cv::Scalar(0, 230, 0) : cv::Scalar(255, 80, 0);
      cv::polylines(img, p, true, c, std::max(2, img.cols / 320), cv::LINE_AA, 3);
    }
  return img;
}

void put_label(cv::Mat& img, const char* text) {
  if (!*text) return;
  int base = 0;
  const double scale = img.cols / 420.0;
  const cv::Size ts = cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, scale, 1, &base);
  cv::rectangle(img, cv::Rect(0, 0, ts.width + 8, ts.height + base + 6), cv::Scalar(30, 30, 30), -1);
  cv::putText(img, text, cv::Point(4, ts.height + 3), cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
}

// A picture at `width` px: one shot downscaled, or tiles of width / 2, two to a row, with their labels.
cv::Mat compose(const Picture& p, int width, uint64_t seed_offset) {
  const int per_row = p.shots.size() > 1 ? 2 : 1;
  const int tw = width / per_row;
  std::vector<cv::Mat> tiles;
  for (const Shot& s : p.shots) {
    cv::Mat img = render_shot(s, seed_offset), small;
    const double f = static_cast<double>(tw) / img.cols;
    cv::resize(img, small, cv::Size(), f, f, cv::INTER_AREA);
    put_label(small, s.label);
    tiles.push_back(small);
  }
  if (tiles.size() == 1) return tiles[0];
  if (tiles.size() % 2) tiles.push_back(cv::Mat::zeros(tiles[0].size(), tiles[0].type()));  // a dark last tile
  std::vector<cv::Mat> rows;
  for (size_t i = 0; i < tiles.size(); i += 2) {
    cv::Mat row;
    cv::hconcat(tiles[i], tiles[i + 1], row);
    rows.push_back(row);
  }
  cv::Mat all;
  cv::vconcat(rows, all);
  return all;
}

// Small files for the repository: a light blur and fewer colour levels until the PNG is under max_bytes.
std::vector<uchar> small_png(cv::Mat img, size_t max_bytes) {
  cv::GaussianBlur(img, img, cv::Size(0, 0), 0.5);
  std::vector<uchar> png;
  for (int bits = 8; bits >= 3; --bits) {
    cv::Mat q = img.clone();
    if (bits < 8) {
      const int mask = (0xFF << (8 - bits)) & 0xFF, half = 1 << (7 - bits);
      for (auto p = q.begin<cv::Vec3b>(); p != q.end<cv::Vec3b>(); ++p)
        for (int c = 0; c < 3; ++c) (*p)[c] = static_cast<uchar>(std::min(255, ((*p)[c] & mask) + half));
    }
    cv::imencode(".png", q, png, {cv::IMWRITE_PNG_COMPRESSION, 9});
    if (png.size() <= max_bytes) break;
  }
  return png;
}

}  // namespace

std::vector<std::string> preview_names() {
  std::vector<std::string> n;
  for (const Picture& p : all_pictures()) n.push_back(p.name);
  return n;
}

int run_preview(const std::string& out, int size_px, uint64_t seed_offset, const std::string& only_name) {
  namespace fs = std::filesystem;
  const auto pictures = all_pictures();
  bool found = only_name.empty();
  for (const Picture& p : pictures) found = found || only_name == p.name;
  if (!found) {
    std::string valid;
    for (const Picture& p : pictures) valid += std::string(valid.empty() ? "" : ", ") + p.name;
    throw std::invalid_argument("--only: unknown preview '" + only_name + "'; valid: " + valid);
  }
  tune_process();
  fs::create_directories(out);
  for (const Picture& p : pictures) {
    if (!only_name.empty() && only_name != p.name) continue;
    // mosaics: 1.25 x the width so that each tile stays legible
    // 60 KB a picture of up to four tiles, 15 KB a tile beyond
    const size_t max_bytes = 15000 * std::max<size_t>(4, p.shots.size() + p.shots.size() % 2);
    const auto png = small_png(compose(p, p.shots.size() > 1 ? size_px * 5 / 4 : size_px, seed_offset), max_bytes);
    const std::string path = (fs::path(out) / (std::string(p.name) + ".png")).string();
    write_file_atomic(path, std::string(png.begin(), png.end()));
    std::printf("%s  %zu bytes  %s\n", path.c_str(), png.size(), p.caption);
  }
  return 0;
}

}  // namespace aerolite::synth
