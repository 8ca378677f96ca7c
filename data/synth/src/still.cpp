#include "aerolite/synth/still.h"

#include "aerolite/synth/landing.h"
#include "aerolite/synth/util.h"

#include <opencv2/imgcodecs.hpp>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <stdexcept>
#include <thread>

namespace aerolite::synth {

ClassTargets spec_targets(const std::string& split, int n) {
  // UAVLandData (paper Table "dataset", SPEC section 5).
  const bool val = split == "val";
  const double N = val ? 1636 : 7506;
  const double nest = val ? 1087 : 4872, qr = val ? 435 : 2143, house = val ? 1132 : 4943;
  ClassTargets t;
  t.nest = static_cast<int>(std::lround(nest * n / N));
  t.qr = static_cast<int>(std::lround(qr * n / N));
  t.house = static_cast<int>(std::lround(house * n / N));
  return t;
}

std::vector<StillPlanItem> make_plan(int n, const ClassTargets& t, uint64_t seed, bool roof_nests) {
  Rng rng(mix_seed(seed, 0x91A4));
  std::vector<StillPlanItem> plan(static_cast<size_t>(n));
  if (n == 0) return plan;
  int nest_total = std::min(t.nest, 2 * n);
  int k2 = std::min(static_cast<int>(std::lround(0.03 * nest_total)), nest_total / 2);
  int k1 = nest_total - 2 * k2;
  while (k1 + k2 > n && k1 >= 2) {  // more nests than images: use more 2-nest images
    k1 -= 2;
    k2 += 1;
  }
  for (int i = 0; i < n; ++i) plan[i].nests = i < k2 ? 2 : (i < k2 + k1 ? 1 : 0);
  rng.shuffle(plan);
  // Roof or ground; roof nests bring their house.
  int roof = 0;
  for (auto& p : plan)
    if (p.nests > 0) {
      p.on_roof = rng.chance(0.55) && roof_nests;
      roof += p.on_roof;
    }
  for (size_t i = 0; i < plan.size() && roof > t.house; ++i)
    if (plan[i].on_roof) {
      plan[i].on_roof = false;
      --roof;
    }
  for (auto& p : plan) p.houses = p.on_roof ? 1 : 0;
  // Extra houses, at most 5 beyond the support house per image; nest-less images get more.
  long remaining = std::max(0, t.house - roof);
  const long capacity = 5L * n;
  remaining = std::min(remaining, capacity);
  while (remaining > 0) {
    const int i = rng.integer(0, n - 1);
    StillPlanItem& p = plan[i];
    const double w = p.nests == 0 ? 1.0 : (p.on_roof ? 0.55 : 0.75);
    const int extra = p.houses - (p.on_roof ? 1 : 0);
    if (extra >= 5 || !rng.chance(w * std::pow(0.6, extra))) continue;
    ++p.houses;
    --remaining;
  }
  // QR codes on a random subset of the nests.
  std::vector<std::pair<int, int>> slots;
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < plan[i].nests; ++k) slots.push_back({i, k});
  rng.shuffle(slots);
  const int nq = std::min<int>(t.qr, static_cast<int>(slots.size()));
  for (int j = 0; j < nq; ++j) plan[slots[j].first].qr[slots[j].second] = true;
  return plan;
}

namespace {

SceneType pick_scene(Rng& rng, const StillPlanItem& p) {
  std::vector<double> w;
  if (p.nests > 0 && p.on_roof) w = {0.45, 0.25, 0.25, 0.05};
  else if (p.nests > 0) w = {0.15, 0.25, 0.2, 0.4};
  else w = {0.3, 0.3, 0.2, 0.2};
  return static_cast<SceneType>(rng.weighted(w));
}

// Camera geometry ranges: the original ones, and the geometry family's wider ones.
struct GeometryRanges {
  double top_m;             // highest camera (above the nest top)
  double tilt_sigma_deg, tilt_max_deg;
  double hfov_min, hfov_max;
};
constexpr GeometryRanges kGeometry[2] = {{35, 3, 10, 65, 85}, {40, 4.5, 15, 35, 95}};

double sample_altitude(Rng& rng, double lo, double hi, double top) {
  // Time-weighted like frames sampled from landing videos: P5, P4, P3, P2.
  const double bins[5] = {0.35, 1.0, 3.0, 10.0, top};
  for (int attempt = 0; attempt < 12; ++attempt) {
    const int b = rng.weighted({0.12, 0.22, 0.3, 0.36});
    const double h = rng.log_uniform(bins[b], bins[b + 1]);
    if (h >= lo && h <= hi) return h;
  }
  return rng.log_uniform(std::max(0.3, lo), std::max(lo * 1.01, hi));
}

}  // namespace

StillSample make_still(uint64_t seed, const StillPlanItem& plan, const StillConfig& cfg) {
  Rng top(seed);
  StillSample best;
  int best_err = 1 << 30;
  const int want_qr = (plan.qr[0] && plan.nests > 0) + (plan.qr[1] && plan.nests > 1);
  // 8 worlds normally; when none of them could place the plan at all (small frames make the
  // minimum house size hard to meet), keep drawing worlds rather than return an empty sample.
  for (int world_try = 0; world_try < 8 || (!best.world && world_try < 64); ++world_try) {
    const uint64_t wseed = top.next();
    Rng r(wseed);
    const SceneType type = cfg.scene >= 0 ? static_cast<SceneType>(cfg.scene) : pick_scene(r, plan);
    const Conditions cond = sample_conditions(r, cfg.lighting, cfg.rain, cfg.fog, cfg.blur, cfg.look);
    for (int cam_try = 0; cam_try < 12; ++cam_try) {
      WorldBuilder wb(r.next(), type, cond, cfg.look);
      wb.place_nests(plan.nests, plan.on_roof, plan.qr, false);
      World& w = wb.world();
      // Camera.
      const GeometryRanges& g = kGeometry[cfg.look.on(Family::Geometry) ? 1 : 0];
      const double hfov = cfg.hfov_min < 0 ? r.uniform(g.hfov_min, g.hfov_max) : r.uniform(cfg.hfov_min, cfg.hfov_max);
      Camera cam;
      cam.K = Intrinsics::from_hfov(cfg.width, cfg.height, hfov);
      const double tilt_sigma = deg2rad(g.tilt_sigma_deg), tilt_max = deg2rad(g.tilt_max_deg);
      const double yaw = r.uniform(0, 2 * kPi);
      const double pitch = std::max(-tilt_max, std::min(tilt_max, r.normal(0, tilt_sigma)));
      const double roll = std::max(-tilt_max, std::min(tilt_max, r.normal(0, tilt_sigma)));
      cam.pose = Pose::from_ypr(Vec3(0, 0, 0), yaw, pitch, roll);
      const int extra = plan.houses - (plan.nests > 0 && plan.on_roof ? 1 : 0);
      double lo = extra > 0 ? 5.0 + 3.0 * extra : 0.35;
      double hi = g.top_m;
      if (cfg.altitude_min >= 0) lo = std::max(lo, cfg.altitude_min);
      if (cfg.altitude_max >= 0) hi = std::min(hi, cfg.altitude_max);
      if (plan.nests == 0) lo = std::max(lo, extra > 0 ? 12.0 + 3.0 * extra : 4.0), hi = std::max(hi, lo + 1) + 10;
      if (want_qr > 0) {
        const NestModel& n = w.nests[plan.qr[0] ? 0 : 1];
        hi = std::min(hi, cam.K.fx * n.qr_side / (cfg.labels.qr_min_px * 1.25));
      }
      if (hi < lo) hi = lo;
      const double h = sample_altitude(r, lo, hi, g.top_m);
      // Aim: put the landing target at a pixel near the centre (most) or anywhere (offset images).
      Vec3 T(0, 0, 0);
      if (!w.nests.empty()) {
        T = w.nests[0].target();
        if (w.nests.size() > 1) T = 0.5 * (w.nests[0].target() + w.nests[1].target());
      }
      const double crop = std::min(cfg.width, cfg.height);
      Pt p;
      if (!r.chance(cfg.offset_share)) {
        p = Pt(cam.K.cx + std::max(-0.45, std::min(0.45, r.normal(0, cfg.center_sigma * 0.5))) * crop,
               cam.K.cy + std::max(-0.45, std::min(0.45, r.normal(0, cfg.center_sigma * 0.5))) * crop);
      } else {
        p = Pt(r.uniform(0.06, 0.94) * cfg.width, r.uniform(0.06, 0.94) * cfg.height);
      }
      const Vec3 d = cam.ray(p.x, p.y);
      const double t = -h / d[2];
      cam.pose.C = T - t * d;
      if (plan.nests == 0) cam.pose.C[2] = h;  // above the ground
      PopulateOptions po;
      po.view = &cam;
      po.houses_in_view = plan.houses;
      po.max_top_z = cam.pose.C[2] - 1.0;
      po.min_house_px = std::max(64.0, 3e-4 * cfg.width * cfg.height);
      po.distractor_density = cfg.distractors;
      if (!wb.populate(po)) continue;
      const auto labels = compute_labels(w, cam, cfg.labels);
      int nn = 0, nq = 0, nh = 0;
      for (const auto& l : labels) (l.cls == kNest ? nn : l.cls == kQr ? nq : nh)++;
      const int err = std::abs(nn - plan.nests) + std::abs(nq - want_qr) + std::abs(nh - plan.houses);
      ++best.attempts;
      if (err < best_err) {
        // Ground texture over the footprint (plus a margin for blur); resolution from the GSD.
        std::vector<Vec3> fp;
        cam.footprint(0, fp);
        double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
        for (const Vec3& q : fp) {
          x0 = std::min(x0, q[0]); x1 = std::max(x1, q[0]);
          y0 = std::min(y0, q[1]); y1 = std::max(y1, q[1]);
        }
        const double m = 0.05 * std::max(x1 - x0, y1 - y0) + 0.5;
        const double depth = cam.pose.C[2] / std::max(0.3, -cam.axis()[2]);
        const double gsd = depth / cam.K.fx;
        double roof_depth = depth;
        for (const HouseModel& hm : w.houses) roof_depth = std::min(roof_depth, cam.pose.C[2] - hm.eave_z);
        const double gmpp = std::max(0.004, std::min(0.15, gsd * 1.3));
        const double rmpp = std::max(0.004, std::min(0.06, std::max(0.05, roof_depth) / cam.K.fx * 0.85));
        best.world = wb.build(x0 - m, y0 - m, x1 + m, y1 + m, gmpp, rmpp);
        best.cam = cam;
        best.labels = labels;
        best.altitude = h;
        best.exact = err == 0;
        best_err = err;
      }
      if (err == 0) return best;
    }
  }
  if (!best.world)
    throw std::runtime_error("aerolite-synth: no scene could be built for the plan (" + std::to_string(plan.nests) +
                             " nests, " + std::to_string(plan.houses) + " houses) at " + std::to_string(cfg.width) + "x" +
                             std::to_string(cfg.height) + " in 64 tries; try a larger --imgsz, other --hfov or other --altitude");
  return best;
}

// What an image shows of the discrete families (holdout checks, analysis per family value).
nlohmann::ordered_json look_json(const World& w) {
  nlohmann::ordered_json j;
  if (!w.nests.empty()) {
    const NestModel& n = w.nests[0];
    j["nest"] = nest_design_name(n.design);
    j["color"] = nest_color_name(n.color);
    if (n.has_qr || (w.nests.size() > 1 && w.nests[1].has_qr)) j["marker"] = marker_kind_name(n.marker);
  }
  nlohmann::ordered_json roofs = nlohmann::ordered_json::array();
  for (int t = 0; t < 3; ++t)
    for (const HouseModel& h : w.houses)
      if (static_cast<int>(h.roof) == t) {
        roofs.push_back(look_value_name(LookKey::Roof, t));
        break;
      }
  j["roofs"] = roofs;
  j["ground"] = ground_kind_name(w.ground_kind);
  // the surface grain (World::ground_grain, roof_grime), rounded to what a reader needs
  j["ground_grain"] = std::round(static_cast<double>(w.ground_grain) * 100) / 100;
  j["roof_grime"] = std::round(static_cast<double>(w.roof_grime) * 100) / 100;
  return j;
}

nlohmann::ordered_json coco_header() {
  nlohmann::ordered_json j;
  j["info"] = {{"description", "AeroLite synthetic UAV landing data (aerolite-synth)"}, {"version", "1.0"}};
  j["licenses"] = nlohmann::ordered_json::array();
  j["images"] = nlohmann::ordered_json::array();
  j["annotations"] = nlohmann::ordered_json::array();
  j["categories"] = nlohmann::ordered_json::array();
  for (int c = 0; c < 3; ++c) j["categories"].push_back({{"id", c + 1}, {"name", coco_category_name(c)}});
  return j;
}

namespace {

struct ImageRecord {
  std::vector<Instance> labels;
  nlohmann::ordered_json meta;
  bool exact = true;
  bool done = false;
};

nlohmann::ordered_json polygon_json(const Poly& p) {
  nlohmann::ordered_json a = nlohmann::ordered_json::array();
  for (const Pt& q : p) {
    a.push_back(rnd(q.x, 2));
    a.push_back(rnd(q.y, 2));
  }
  return a;
}

}  // namespace

nlohmann::ordered_json run_still(const StillOptions& opt) {
  namespace fs = std::filesystem;
  tune_process();
  if (opt.out.empty()) throw std::invalid_argument("--out: output directory required");
  fs::create_directories(fs::path(opt.out) / "annotations");
  nlohmann::ordered_json summary;
  summary["mode"] = "still";
  summary["width"] = opt.cfg.width;
  summary["height"] = opt.cfg.height;
  summary["seed"] = opt.seed;
  summary["families"] = families_list(opt.cfg.look.families);
  for (const LookFilter& f : opt.holdout) summary["holdout"].push_back(f.text);
  for (const LookFilter& f : opt.exclude) summary["exclude"].push_back(f.text);
  for (int split = 0; split < 2; ++split) {
    const std::string name = split == 0 ? "train" : "val";
    const int n = split == 0 ? opt.train : opt.val;
    const fs::path img_dir = fs::path(opt.out) / "images" / name;
    fs::create_directories(img_dir);
    const uint64_t split_seed = mix_seed(opt.seed, split == 0 ? 0x7124 : 0x7A1);
    const ClassTargets targets = spec_targets(name, n);
    StillConfig cfg = opt.cfg;
    cfg.look = split_look(opt.cfg.look, opt.holdout, opt.exclude, split == 1);
    const auto plan = make_plan(n, targets, split_seed, cfg.look.allows(LookKey::Roof, static_cast<int>(RoofType::Flat)));
    std::vector<ImageRecord> rec(static_cast<size_t>(n));
    std::atomic<int> next{0};
    Progress prog("still " + name, n, "images", opt.quiet || n == 0);
    std::exception_ptr err;
    std::mutex err_mu;
    auto work = [&]() {
      Renderer ren;
      cv::Mat img;
      std::vector<int> params;
      for (;;) {
        const int i = next.fetch_add(1);
        if (i >= n) break;
        try {
          const uint64_t s = mix_seed(split_seed, static_cast<uint64_t>(i) + 1);
          StillSample smp = make_still(s, plan[i], cfg);
          FrameEffects fx;
          fx.seed = mix_seed(s, 0xF00D);
          fx.persistent_seed = fx.seed;
          ren.render(*smp.world, smp.cam, fx, img);
          char fn[32];
          std::snprintf(fn, sizeof fn, "%06d.jpg", i + 1);
          params = {cv::IMWRITE_JPEG_QUALITY, smp.world->cond.jpeg_quality};
          if (!cv::imwrite((img_dir / fn).string(), img, params)) throw std::runtime_error(std::string("cannot write image ") + fn);
          ImageRecord& r = rec[i];
          r.labels = std::move(smp.labels);
          r.exact = smp.exact;
          const Conditions& c = smp.world->cond;
          r.meta = {{"scene", scene_name(smp.world->type)},
                    {"nest_on", plan[i].nests ? (plan[i].on_roof ? "roof" : "ground") : "none"},
                    {"lighting", lighting_name(c.lighting)},
                    {"rain", c.rain},
                    {"fog", c.fog},
                    {"motion_blur_px", rnd(c.blur_px * opt.cfg.width / 1280.0, 2)},
                    {"altitude_m", rnd(smp.altitude, 3)},
                    {"hfov_deg", rnd(smp.cam.K.hfov_deg(), 3)},
                    {"yaw_deg", rnd(rad2deg(smp.cam.pose.yaw), 3)},
                    {"look", look_json(*smp.world)}};
          r.done = true;
        } catch (...) {
          std::lock_guard<std::mutex> lock(err_mu);
          if (!err) err = std::current_exception();
          next = n;
        }
        prog.add();
      }
    };
    std::vector<std::thread> pool;
    const int nw = std::max(1, std::min(opt.workers, std::max(1, n)));
    for (int k = 0; k < nw; ++k) pool.emplace_back(work);
    for (auto& t : pool) t.join();
    if (err) std::rethrow_exception(err);
    prog.finish();
    // COCO JSON in image order (independent of the number of workers).
    nlohmann::ordered_json j = coco_header();
    long ann_id = 1;
    int counts[3] = {0, 0, 0}, inexact = 0;
    for (int i = 0; i < n; ++i) {
      char fn[32];
      std::snprintf(fn, sizeof fn, "%06d.jpg", i + 1);
      nlohmann::ordered_json im;
      im["id"] = i + 1;
      im["file_name"] = fn;
      im["width"] = opt.cfg.width;
      im["height"] = opt.cfg.height;
      im["synth"] = rec[i].meta;
      j["images"].push_back(im);
      inexact += !rec[i].exact;
      for (const Instance& in : rec[i].labels) {
        nlohmann::ordered_json a;
        a["id"] = ann_id++;
        a["image_id"] = i + 1;
        a["category_id"] = in.cls + 1;
        a["segmentation"] = nlohmann::ordered_json::array({polygon_json(in.polygon)});
        a["bbox"] = {rnd(in.bbox.x, 2), rnd(in.bbox.y, 2), rnd(in.bbox.width, 2), rnd(in.bbox.height, 2)};
        a["area"] = rnd(in.area, 2);
        a["iscrowd"] = 0;
        j["annotations"].push_back(a);
        ++counts[in.cls];
      }
    }
    write_file_atomic((fs::path(opt.out) / "annotations" / ("instances_" + name + ".json")).string(), j.dump());
    nlohmann::ordered_json s;
    s["images"] = n;
    s["instances"] = {{"Nest", counts[0]}, {"QRcode", counts[1]}, {"House", counts[2]}};
    s["targets"] = {{"Nest", targets.nest}, {"QRcode", targets.qr}, {"House", targets.house}};
    s["images_not_matching_plan"] = inexact;
    s["seconds"] = rnd(prog.seconds(), 2);
    summary[name] = s;
  }
  return summary;
}

}  // namespace aerolite::synth
