#include "aerolite/synth/landing.h"
#include "aerolite/synth/still.h"

#include "aerolite/synth/util.h"

#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include <malloc.h>
#include <sys/resource.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <mutex>
#include <stdexcept>
#include <thread>

namespace aerolite::synth {

const char* const kStageNames[5] = {"P1", "P2", "P3", "P4", "P5"};
const char* const kStageLabels[5] = {"start descent", "stabilised descent", "approaching the nest", "posture adjustment",
                                     "recovery"};

void tune_process() {
  static std::once_flag once;
  std::call_once(once, [] {
    cv::setNumThreads(1);
    // Large blocks stay in the heap instead of being unmapped: fresh pages are expensive here.
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    mallopt(M_TRIM_THRESHOLD, 1 << 30);
  });
}

namespace {

constexpr double kMaxDeviation = 5.5;  // metres; the scene keeps clear of tall objects accordingly

struct Profile {
  double h0, t1, v2, h23, v3, h34, v4, h_hover, t_hover, h45, v5, h_td, t_dwell;
};

struct Vertical {
  std::vector<double> t, h;
  std::vector<int> stage;
  double touchdown = -1;
};

double smoothstep(double a, double b, double x) {
  double t = (x - a) / (b - a);
  t = t < 0 ? 0 : (t > 1 ? 1 : t);
  return t * t * (3 - 2 * t);
}

Vertical simulate_vertical(const Profile& p, double fps) {
  Vertical out;
  const double dt = 1.0 / fps;
  double h = p.h0, v = 0, hover_left = p.t_hover, dwell_left = p.t_dwell;
  int stage = 0;
  for (long i = 0; i < static_cast<long>(120 * fps); ++i) {
    const double t = i * dt;
    if (stage == 0 && t >= p.t1) stage = 1;
    if (stage == 1 && h <= p.h23) stage = 2;
    if (stage == 2 && h <= p.h34) stage = 3;
    if (stage == 3 && h <= p.h45) stage = 4;
    out.t.push_back(t);
    out.h.push_back(h);
    out.stage.push_back(stage);
    double vt = 0;
    switch (stage) {
      case 0: vt = p.v2 * smoothstep(0.35 * p.t1, p.t1, t); break;
      case 1: vt = p.v2; break;
      case 2: vt = p.v3 + (p.v2 - p.v3) * (h - p.h34) / (p.h23 - p.h34); break;
      case 3:
        if (h <= p.h_hover && hover_left > 0) {
          vt = 0;
          hover_left -= dt;
        } else {
          vt = p.v4;
        }
        break;
      default:
        if (h > p.h_td + 1e-9) {
          vt = std::max(0.04, p.v5 * std::min(1.0, (h - p.h_td) / 0.35));
        } else {
          if (out.touchdown < 0) out.touchdown = t;
          vt = 0;
          v = 0;
          dwell_left -= dt;
          if (dwell_left <= 0) return out;
        }
        break;
    }
    v += (vt - v) * std::min(1.0, dt / 0.5);
    h -= v * dt;
    if (stage >= 3 && h < p.h_td) h = p.h_td;
  }
  return out;
}

Profile sample_profile(Rng& r) {
  Profile p;
  p.h0 = r.uniform(25, 35);
  p.t1 = r.uniform(2.5, 4.0);
  p.v2 = r.uniform(1.1, 1.9);
  p.h23 = r.uniform(9.0, 11.0);
  p.v3 = r.uniform(0.4, 0.7);
  p.h34 = r.uniform(2.7, 3.3);
  p.v4 = r.uniform(0.2, 0.35);
  p.h_hover = r.uniform(1.7, 2.3);
  p.t_hover = r.uniform(1.5, 3.0);
  p.h45 = r.uniform(1.0, 1.3);
  p.v5 = r.uniform(0.15, 0.25);
  p.h_td = r.uniform(0.22, 0.32);
  p.t_dwell = r.uniform(1.5, 3.0);
  return p;
}

// Heading in degrees in [0, 360).
double heading_deg(double rad) {
  double d = std::fmod(rad2deg(rad), 360.0);
  if (d < 0) d += 360.0;
  return rnd(d, 6) >= 360.0 ? 0.0 : rnd(d, 6);
}

double wrap_angle(double a) {
  while (a > kPi) a -= 2 * kPi;
  while (a < -kPi) a += 2 * kPi;
  return a;
}

}  // namespace

LandingSim simulate_landing(const LandingOptions& opt, int index, bool build_world) {
  LandingSim sim;
  sim.seed = mix_seed(opt.seed, 0x1A4D00 + static_cast<uint64_t>(index));
  Rng r(sim.seed);
  sim.fps = opt.fps;
  const double dt = 1.0 / opt.fps;
  const Conditions cond = sample_conditions(r, opt.lighting, opt.rain, opt.fog, 0, opt.look);
  const SceneType type = static_cast<SceneType>(r.weighted({0.3, 0.3, 0.2, 0.2}));
  const double p_roof = type == SceneType::Urban ? 0.75 : type == SceneType::Industrial ? 0.7
                        : type == SceneType::Suburban ? 0.4 : 0.15;
  const bool on_roof = r.chance(p_roof);
  const double hfov = r.uniform(opt.hfov_min, opt.hfov_max);
  sim.K = Intrinsics::from_hfov(opt.width, opt.height, hfov);

  // Vertical profile, adjusted so the video lasts 20-60 s.
  Profile prof = sample_profile(r);
  Vertical vert = simulate_vertical(prof, opt.fps);
  for (int k = 0; k < 8; ++k) {
    const double T = vert.t.back();
    if (T >= 22 && T <= 58) break;
    const double f = T > 58 ? T / 52.0 : T / 28.0;  // speed factor
    prof.v2 *= f; prof.v3 *= f; prof.v4 *= f; prof.v5 *= f;
    if (T < 22) { prof.t_hover *= 1.3; prof.t_dwell *= 1.2; }
    vert = simulate_vertical(prof, opt.fps);
  }
  const size_t n = vert.t.size();
  sim.duration = n * dt;
  sim.touchdown_time = vert.touchdown >= 0 ? vert.touchdown : vert.t.back();
  for (int s = 0; s < 5; ++s) {
    sim.stage_start[s] = -1;
    sim.stage_end[s] = -1;
  }
  for (size_t i = 0; i < n; ++i) {
    const int s = vert.stage[i];
    if (sim.stage_start[s] < 0) sim.stage_start[s] = vert.t[i];
    sim.stage_end[s] = vert.t[i] + dt;
  }

  // Scene.
  WorldBuilder wb(r.next(), type, cond, opt.look);
  wb.place_nests(1, on_roof, {true, false}, true);
  const NestModel nest = wb.world().nests[0];
  const double tan_half_diag = std::hypot(0.5 * opt.width, 0.5 * opt.height) / sim.K.fx;
  const double half = prof.h0 * tan_half_diag * 1.1 + kMaxDeviation + 6;
  PopulateOptions po;
  po.view = nullptr;
  po.landing_houses = -1;
  po.region_half = half;
  po.clear_radius = kMaxDeviation + 1.0;
  wb.populate(po);
  if (build_world) {
    const double gmpp = std::max(0.02, 2 * half / 2048.0);
    sim.world = wb.build(-half, -half, half, half, gmpp, 0.015);
  } else {
    sim.world.reset(new World(std::move(wb.world())));
  }

  // Deviation.
  const double L = nest.length, dL = opt.delta * L;
  sim.deviating = r.chance(opt.deviate_share);
  const double theta = r.uniform(0, 2 * kPi);
  double v_d = 0, v0 = 0, tau_g = 1, E = 0, tau_c = 1;
  if (sim.deviating) {
    const int c = r.integer(0, 2);
    sim.cause = c == 0 ? "drift" : c == 1 ? "gust" : "gps";
    for (int attempt = 0; attempt < 50; ++attempt) {
      const int s = r.integer(0, 4);
      const double lo = std::max(sim.stage_start[s] + 0.3, 1.5);
      const double hi = std::min(sim.stage_end[s] - 0.3, sim.touchdown_time - 3.0);
      if (hi <= lo) continue;
      sim.onset_time = std::ceil(r.uniform(lo, hi) * opt.fps) / opt.fps;
      break;
    }
    if (sim.onset_time < 0) sim.onset_time = std::ceil(0.5 * sim.touchdown_time * opt.fps) / opt.fps;
    if (sim.cause == "drift") {
      v_d = dL * r.uniform(0.7, 1.6);
      sim.cause_params = {{"velocity_m_s", rnd(v_d, 4)}, {"direction_deg", heading_deg(theta)}};
    } else if (sim.cause == "gust") {
      tau_g = r.uniform(0.6, 1.5);
      v0 = std::max(3.0 * dL, r.uniform(1.5, 3.5) * tau_g) / tau_g;
      sim.cause_params = {{"impulse_m_s", rnd(v0, 4)}, {"decay_s", rnd(tau_g, 4)}, {"direction_deg", heading_deg(theta)}};
    } else {
      E = std::min(kMaxDeviation, std::max(3.0 * dL, r.uniform(1.5, 5.0)));
      tau_c = r.uniform(0.4, 1.0);
      sim.cause_params = {{"error_m", rnd(E, 4)}, {"response_s", rnd(tau_c, 4)}, {"direction_deg", heading_deg(theta)}};
    }
  }
  auto deviation = [&](double t) {
    if (!sim.deviating || t < sim.onset_time - 1e-9) return 0.0;
    const double tt = std::min(t, sim.touchdown_time) - sim.onset_time;  // no lateral motion once landed
    double D = 0;
    if (sim.cause == "drift") D = v_d * tt;
    else if (sim.cause == "gust") D = v0 * tau_g * (1 - std::exp(-tt / tau_g));
    else D = E * (1 - std::exp(-tt / tau_c));
    return kMaxDeviation * std::tanh(D / kMaxDeviation);
  };

  // Lateral noise, yaw and gimbal residual tilt.
  const Vec3 T = nest.target();
  const double sigma = 0.22 * dL, tau = 2.5, smax = 0.6 * dL;
  Pt e(r.normal(0, sigma), r.normal(0, sigma));
  double psi = r.uniform(0, 2 * kPi), omega = 0;
  double pitch = r.normal(0, deg2rad(0.7)), roll = r.normal(0, deg2rad(0.7));
  const double tilt_sigma = deg2rad(0.7), tilt_tau = 0.8;
  const double yaw_sigma = deg2rad(4.0), yaw_tau = 3.0;
  // P4 aligns the camera with the nest's axes.
  sim.frames.resize(n);
  const Conditions& cw = sim.world->cond;
  for (size_t i = 0; i < n; ++i) {
    const double t = vert.t[i];
    const int st = vert.stage[i];
    const bool landed = vert.touchdown >= 0 && t >= vert.touchdown;
    if (i > 0 && !landed) {
      const double k = std::sqrt(2.0 * dt / tau);
      e.x += -e.x / tau * dt + sigma * k * r.normal();
      e.y += -e.y / tau * dt + sigma * k * r.normal();
      const double kt = std::sqrt(2.0 * dt / tilt_tau);
      pitch += -pitch / tilt_tau * dt + tilt_sigma * kt * r.normal();
      roll += -roll / tilt_tau * dt + tilt_sigma * kt * r.normal();
      if (st <= 2) {
        omega += -omega / yaw_tau * dt + yaw_sigma * std::sqrt(2.0 * dt / yaw_tau) * r.normal();
        psi += omega * dt;
      } else if (st == 3) {
        double best = 1e9, target = psi;
        for (int q = 0; q < 4; ++q) {
          const double cand = nest.yaw + q * kPi / 2;
          const double d = std::abs(wrap_angle(cand - psi));
          if (d < best) { best = d; target = psi + wrap_angle(cand - psi); }
        }
        psi += (target - psi) * std::min(1.0, dt / 1.2);
      }
    } else if (landed) {
      pitch *= 0.8;
      roll *= 0.8;
    }
    // The tracking error shrinks as the drone gets close (the controller sees the target better).
    const double scale = std::max(0.3, std::min(1.0, vert.h[i] / 8.0));
    const double m = std::hypot(e.x, e.y);
    const Pt en = (m > 1e-12 ? e * (smax * std::tanh(m / smax) / m) : e) * scale;
    const double D = deviation(t);
    const Pt off = en + D * Pt(std::cos(theta), std::sin(theta));
    LandingFrame& f = sim.frames[i];
    f.t = t;
    f.stage = st;
    f.altitude = vert.h[i];
    f.cam.K = sim.K;
    f.cam.pose = Pose::from_ypr(Vec3(0, 0, 0), psi, pitch, roll);
    const Vec3 a = f.cam.axis();
    f.hit = Vec3(T[0] + off.x, T[1] + off.y, T[2]);
    f.cam.pose.C = f.hit - (f.altitude / -a[2]) * a;
    f.offset_m = std::hypot(off.x, off.y);
    f.offset_ratio = f.offset_m / L;
    f.deviating = f.offset_ratio > opt.delta;
  }
  // Motion blur: image motion of the ground point under the centre during the exposure.
  Rng jr(mix_seed(sim.seed, 0xB1));
  for (size_t i = 0; i < n; ++i) {
    const size_t j = i + 1 < n ? i + 1 : i;
    const size_t k = i + 1 < n ? i : (i > 0 ? i - 1 : i);
    Pt p;
    cv::Point2d d(0, 0);
    if (sim.frames[j].cam.project(sim.frames[k].hit, p)) d = p - Pt(sim.K.cx, sim.K.cy);
    const double a = jr.uniform(0, kPi);
    const double jl = jr.uniform(0, cw.jitter_blur_px) * opt.width / 1280.0;
    sim.frames[i].blur = d * (cw.exposure_time * opt.fps) + cv::Point2d(std::cos(a), std::sin(a)) * jl;
  }
  for (const LandingFrame& f : sim.frames)
    if (f.deviating) {
      sim.deviation_time = f.t;
      break;
    }
  return sim;
}

namespace {

nlohmann::ordered_json v3(const Vec3& v, int d = 6) { return {rnd(v[0], d), rnd(v[1], d), rnd(v[2], d)}; }


nlohmann::ordered_json poly_json(const Poly& p) {
  nlohmann::ordered_json a = nlohmann::ordered_json::array();
  for (const Pt& q : p) {
    a.push_back(rnd(q.x, 2));
    a.push_back(rnd(q.y, 2));
  }
  return a;
}

nlohmann::ordered_json conditions_json(const Conditions& c) {
  return {{"lighting", lighting_name(c.lighting)},
          {"rain", c.rain},
          {"fog", c.fog},
          {"fog_visibility_m", c.fog ? nlohmann::ordered_json(rnd(c.fog_visibility, 2)) : nlohmann::ordered_json(nullptr)},
          {"floodlight", c.floodlight},
          {"sun_elevation_deg", rnd(rad2deg(c.sun_elevation), 3)},
          {"exposure_time_s", rnd(c.exposure_time, 6)},
          {"noise_sigma", rnd(c.noise_read, 3)}};
}

}  // namespace

nlohmann::ordered_json landing_json(const LandingSim& sim, const LandingOptions& opt, const std::string& video_name) {
  const World& w = *sim.world;
  const NestModel& nest = w.nests[0];
  nlohmann::ordered_json j;
  j["format"] = "aerolite-synth/landing";
  j["version"] = 1;
  j["video"] = video_name;
  j["seed"] = sim.seed;
  j["fps"] = opt.fps;
  j["num_frames"] = sim.frames.size();
  j["duration"] = rnd(sim.frames.size() / opt.fps, 6);
  j["width"] = sim.K.width;
  j["height"] = sim.K.height;
  j["camera"] = {{"model", "pinhole"},
                 {"fx", rnd(sim.K.fx, 6)},
                 {"fy", rnd(sim.K.fy, 6)},
                 {"cx", rnd(sim.K.cx, 6)},
                 {"cy", rnd(sim.K.cy, 6)},
                 {"hfov_deg", rnd(sim.K.hfov_deg(), 6)},
                 {"pixel_convention", "continuous: pixel (i,j) covers [i,i+1)x[j,j+1); the optical axis meets the image at (cx,cy)"},
                 {"rotation_convention", "rotation maps camera to world, row-major; camera x = image right, y = image down, z = optical axis"}};
  j["world_frame"] = "x east, y north, z up, metres; ground at z = 0";
  j["delta"] = opt.delta;
  j["deviating"] = sim.deviating;
  j["cause"] = sim.deviating ? nlohmann::ordered_json(sim.cause) : nlohmann::ordered_json(nullptr);
  j["onset_time"] = sim.deviating ? nlohmann::ordered_json(rnd(sim.onset_time, 6)) : nlohmann::ordered_json(nullptr);
  j["onset_frame"] = sim.deviating ? nlohmann::ordered_json(std::lround(sim.onset_time * opt.fps)) : nlohmann::ordered_json(nullptr);
  j["deviation_time"] = sim.deviation_time >= 0 ? nlohmann::ordered_json(rnd(sim.deviation_time, 6)) : nlohmann::ordered_json(nullptr);
  j["deviation_frame"] = sim.deviation_time >= 0 ? nlohmann::ordered_json(std::lround(sim.deviation_time * opt.fps)) : nlohmann::ordered_json(nullptr);
  j["cause_params"] = sim.deviating ? sim.cause_params : nlohmann::ordered_json(nullptr);
  j["conditions"] = conditions_json(w.cond);
  j["scene"] = {{"type", scene_name(w.type)}, {"nest_on", w.nest_on_roof ? "roof" : "ground"}, {"look", look_json(w)}};
  nlohmann::ordered_json nj;
  nj["center"] = v3(Vec3(nest.center.x, nest.center.y, nest.base_z));
  nj["yaw_deg"] = heading_deg(nest.yaw);
  nj["length"] = rnd(nest.length, 6);
  nj["width"] = rnd(nest.width, 6);
  nj["height"] = rnd(nest.height, 6);
  nj["top_z"] = rnd(nest.top_z(), 6);
  nj["corners"] = nlohmann::ordered_json::array();
  for (const Vec3& c : nest.corners()) nj["corners"].push_back(v3(c));
  nj["qr"] = {{"center", v3(Vec3(nest.qr_center.x, nest.qr_center.y, nest.top_z()))},
              {"side", rnd(nest.qr_side, 6)},
              {"yaw_deg", heading_deg(nest.qr_yaw)},
              {"modules", nest.qr.n},
              {"corners", nlohmann::ordered_json::array()}};
  for (const Vec3& c : nest.qr_corners()) nj["qr"]["corners"].push_back(v3(c));
  j["nest"] = nj;
  j["target"] = v3(nest.target());
  j["target_kind"] = nest.has_qr ? "qrcode" : "nest";
  j["houses"] = nlohmann::ordered_json::array();
  for (size_t i = 0; i < w.houses.size(); ++i) {
    nlohmann::ordered_json faces = nlohmann::ordered_json::array();
    for (const auto& f : w.houses[i].roof_faces()) {
      nlohmann::ordered_json fj = nlohmann::ordered_json::array();
      for (const Vec3& p : f) fj.push_back(v3(p));
      faces.push_back(fj);
    }
    j["houses"].push_back({{"id", i}, {"roof_faces", faces}, {"supports_nest", w.houses[i].supports_nest}});
  }
  j["stages"] = nlohmann::ordered_json::array();
  for (int s = 0; s < 5; ++s)
    j["stages"].push_back({{"name", kStageNames[s]}, {"label", kStageLabels[s]}, {"t_start", rnd(sim.stage_start[s], 6)},
                           {"t_end", rnd(sim.stage_end[s], 6)}});
  j["touchdown_time"] = rnd(sim.touchdown_time, 6);
  nlohmann::ordered_json frames = nlohmann::ordered_json::array();
  for (size_t i = 0; i < sim.frames.size(); ++i) {
    const LandingFrame& f = sim.frames[i];
    nlohmann::ordered_json fj;
    fj["index"] = i;
    fj["t"] = rnd(f.t, 6);
    fj["stage"] = kStageNames[f.stage];
    fj["altitude"] = rnd(f.altitude, 6);
    fj["height_above_ground"] = rnd(f.cam.pose.C[2], 6);
    nlohmann::ordered_json rot = nlohmann::ordered_json::array();
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) rot.push_back(rnd(f.cam.pose.R(a, b), 9));
    fj["camera"] = {{"position", v3(f.cam.pose.C)},
                    {"rotation", rot},
                    {"yaw_deg", heading_deg(f.cam.pose.yaw)},
                    {"pitch_deg", rnd(rad2deg(f.cam.pose.pitch), 6)},
                    {"roll_deg", rnd(rad2deg(f.cam.pose.roll), 6)}};
    fj["axis_hit"] = v3(f.hit);
    fj["offset_m"] = rnd(f.offset_m, 6);
    fj["offset_nest_lengths"] = rnd(f.offset_ratio, 6);
    fj["deviating"] = f.deviating;
    Pt tp;
    const bool front = f.cam.project(nest.target(), tp);
    fj["target_px"] = front ? nlohmann::ordered_json({rnd(tp.x, 3), rnd(tp.y, 3)}) : nlohmann::ordered_json(nullptr);
    fj["target_in_image"] = front && tp.x >= 0 && tp.y >= 0 && tp.x <= f.cam.K.width && tp.y <= f.cam.K.height;
    fj["motion_blur_px"] = {rnd(f.blur.x, 3), rnd(f.blur.y, 3)};
    nlohmann::ordered_json inst = nlohmann::ordered_json::array();
    for (const Instance& in : compute_labels(w, f.cam, opt.labels)) {
      nlohmann::ordered_json ij;
      ij["class"] = class_name(in.cls);
      ij["ref"] = in.ref;
      ij["bbox"] = {rnd(in.bbox.x, 2), rnd(in.bbox.y, 2), rnd(in.bbox.width, 2), rnd(in.bbox.height, 2)};
      ij["polygon"] = poly_json(in.polygon);
      ij["area"] = rnd(in.area, 2);
      inst.push_back(ij);
    }
    fj["instances"] = inst;
    frames.push_back(fj);
  }
  j["frames"] = frames;
  return j;
}

nlohmann::ordered_json run_landing(const LandingOptions& opt) {
  namespace fs = std::filesystem;
  tune_process();
  if (opt.out.empty()) throw std::invalid_argument("--out: output directory required");
  fs::create_directories(opt.out);
  const int nv = opt.videos;
  std::vector<nlohmann::ordered_json> index(static_cast<size_t>(nv));
  Progress prog("landing", nv, "videos", opt.quiet || nv == 0);
  std::atomic<int> next{0};
  std::atomic<bool> warned{false};
  std::exception_ptr err;
  std::mutex err_mu;
  auto work = [&]() {
    Renderer ren;
    cv::Mat img;
    for (;;) {
      const int i = next.fetch_add(1);
      if (i >= nv) break;
      try {
        LandingSim sim = simulate_landing(opt, i, true);
        if (opt.max_frames > 0 && static_cast<int>(sim.frames.size()) > opt.max_frames) sim.frames.resize(opt.max_frames);
        char base[32];
        std::snprintf(base, sizeof base, "landing_%03d", i);
        std::string video = std::string(base) + ".mp4";
        cv::VideoWriter vw;
        if (opt.write_video) {
          const std::string& cc = opt.codec;
          if (cc.size() == 4) {
            if (cc == "MJPG") video = std::string(base) + ".avi";
            vw.open((fs::path(opt.out) / video).string(), cv::VideoWriter::fourcc(cc[0], cc[1], cc[2], cc[3]), opt.fps,
                    cv::Size(opt.width, opt.height));
          }
          if (!vw.isOpened()) {
            if (!warned.exchange(true))
              std::fprintf(stderr, "aerolite-synth: cannot open a '%s' video writer; falling back to MJPG .avi\n", cc.c_str());
            video = std::string(base) + ".avi";
            vw.open((fs::path(opt.out) / video).string(), cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), opt.fps,
                    cv::Size(opt.width, opt.height));
            if (!vw.isOpened()) throw std::runtime_error("cannot open a video writer for " + video);
          }
        } else {
          video = "";
        }
        fs::path frame_dir = fs::path(opt.out) / (std::string(base) + "_frames");
        if (opt.frames) fs::create_directories(frame_dir);
        for (size_t k = 0; k < sim.frames.size(); ++k) {
          const LandingFrame& f = sim.frames[k];
          FrameEffects fx;
          fx.seed = mix_seed(sim.seed, 0xF0000 + k);
          fx.persistent_seed = sim.seed;
          fx.blur = f.blur;
          ren.render(*sim.world, f.cam, fx, img);
          if (vw.isOpened()) vw.write(img);
          if (opt.frames) {
            char fn[32];
            std::snprintf(fn, sizeof fn, "%06zu.png", k);
            cv::imwrite((frame_dir / fn).string(), img);
          }
        }
        vw.release();
        const nlohmann::ordered_json j = landing_json(sim, opt, video);
        write_file_atomic((fs::path(opt.out) / (std::string(base) + ".json")).string(), j.dump());
        nlohmann::ordered_json e;
        e["video"] = video.empty() ? nlohmann::ordered_json(nullptr) : nlohmann::ordered_json(video);
        e["annotation"] = std::string(base) + ".json";
        e["deviating"] = sim.deviating;
        e["cause"] = j["cause"];
        e["onset_time"] = j["onset_time"];
        e["deviation_time"] = j["deviation_time"];
        e["duration"] = j["duration"];
        e["num_frames"] = j["num_frames"];
        e["scene"] = j["scene"];
        e["lighting"] = j["conditions"]["lighting"];
        index[i] = e;
        prog.add(1, static_cast<long>(sim.frames.size()));
      } catch (...) {
        std::lock_guard<std::mutex> lock(err_mu);
        if (!err) err = std::current_exception();
        next = nv;
      }
    }
  };
  std::vector<std::thread> pool;
  const int nw = std::max(1, std::min(opt.workers, std::max(1, nv)));
  for (int k = 0; k < nw; ++k) pool.emplace_back(work);
  for (auto& t : pool) t.join();
  if (err) std::rethrow_exception(err);
  prog.finish();
  nlohmann::ordered_json idx;
  idx["format"] = "aerolite-synth/landings";
  idx["version"] = 1;
  idx["seed"] = opt.seed;
  idx["fps"] = opt.fps;
  idx["width"] = opt.width;
  idx["height"] = opt.height;
  idx["delta"] = opt.delta;
  idx["landings"] = index;
  write_file_atomic((fs::path(opt.out) / "landings.json").string(), idx.dump(1));
  nlohmann::ordered_json s;
  s["mode"] = "landing";
  s["videos"] = nv;
  long frames = 0;
  int dev = 0;
  for (const auto& e : index) {
    frames += e["num_frames"].get<long>();
    dev += e["deviating"].get<bool>();
  }
  s["frames"] = frames;
  s["deviating"] = dev;
  s["seconds"] = rnd(prog.seconds(), 2);
  s["frames_per_second"] = rnd(frames / std::max(1e-9, prog.seconds()), 2);
  return s;
}

nlohmann::ordered_json run_benchmark(int width, int height, int workers, int frames_per_worker, const std::string& tmp_dir) {
  tune_process();
  LandingOptions o;
  o.out = tmp_dir;
  o.width = width;
  o.height = height;
  o.videos = workers;
  o.workers = workers;
  o.max_frames = frames_per_worker;
  o.quiet = true;
  o.seed = 12345;
  auto cpu_now = [] {
    rusage u{};
    getrusage(RUSAGE_SELF, &u);
    return u.ru_utime.tv_sec + u.ru_stime.tv_sec + 1e-6 * (u.ru_utime.tv_usec + u.ru_stime.tv_usec);
  };
  const double c0 = cpu_now();
  const auto t0 = std::chrono::steady_clock::now();
  const nlohmann::ordered_json s = run_landing(o);
  const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double cpu = cpu_now() - c0;
  nlohmann::ordered_json j;
  j["bench"] = "aerolite-synth landing";
  j["width"] = width;
  j["height"] = height;
  j["workers"] = workers;
  j["frames"] = s["frames"];
  j["seconds"] = rnd(sec, 3);
  j["frames_per_second"] = rnd(s["frames"].get<long>() / sec, 2);
  j["cpu_seconds"] = rnd(cpu, 3);
  j["cpu_ms_per_frame"] = rnd(1000.0 * cpu / std::max(1L, s["frames"].get<long>()), 2);
  j["includes"] = "scene generation, rendering, labels, mp4 encoding, JSON";
  return j;
}

}  // namespace aerolite::synth
