// Landing mode: videos of a descent onto the nest with per-frame ground truth.
//
// Stages (by the vertical profile; altitude = camera height above the nest top):
//   P1 start descent       t < t1 (2.5-4 s): hover, then the descent speed ramps up
//   P2 stabilised descent  constant speed (1.1-1.9 m/s) down to ~10 m
//   P3 approaching nest    speed falls linearly to 0.4-0.7 m/s at ~3 m
//   P4 posture adjustment  slow descent to ~1.2 m with a 1.5-3 s hover at ~2 m; yaw aligns to the nest
//   P5 recovery            last metre, touchdown (camera 0.22-0.32 m above the lid), 1.5-3 s on the nest
// Lateral motion: the point where the optical axis meets the nest-top plane follows the target
// (QR centre) with a bounded noise (offset < 0.6 * delta nest lengths); a deviating landing adds,
// from the onset time, a drift (constant velocity), a gust (decaying velocity impulse) or a GPS
// error (step offset the drone flies to), each reaching > 2 * delta nest lengths within seconds.
#pragma once

#include "aerolite/synth/render.h"
#include "aerolite/synth/world.h"

#include <nlohmann/json.hpp>

#include <memory>
#include <string>
#include <vector>

namespace aerolite::synth {

extern const char* const kStageNames[5];   // "P1".."P5"
extern const char* const kStageLabels[5];  // "start descent", ...

struct LandingOptions {
  std::string out;
  int videos = 20;
  int width = 1280, height = 720;
  double fps = 20;
  double hfov_min = 65, hfov_max = 85;
  double delta = 0.5;          // deviating iff offset / nest length > delta
  double deviate_share = 0.5;  // share of deviating landings
  uint64_t seed = 1;
  int workers = 2;
  bool frames = false;         // also dump PNG frames
  int max_frames = 0;          // > 0: truncate each video (debugging, tests)
  bool write_video = true;
  std::string codec = "mp4v";  // fourcc; falls back to MJPG/.avi when it cannot be opened
  std::string lighting;        // force day/overcast/low/night
  int rain = -1, fog = -1;
  LabelOptions labels;
  bool quiet = false;
  LookOptions look;            // appearance families (the geometry family does not apply: the
                               // descent defines the camera)
};

struct LandingFrame {
  double t = 0;
  int stage = 0;               // 0..4 = P1..P5
  Camera cam;
  double altitude = 0;         // camera height above the nest top
  Vec3 hit;                    // optical axis on the nest-top plane
  double offset_m = 0, offset_ratio = 0;
  bool deviating = false;
  cv::Point2d blur{0, 0};
};

struct LandingSim {
  std::unique_ptr<World> world;
  Intrinsics K;
  std::vector<LandingFrame> frames;
  double fps = 20, duration = 0;
  double stage_start[5] = {0, 0, 0, 0, 0}, stage_end[5] = {0, 0, 0, 0, 0};
  double touchdown_time = 0;
  bool deviating = false;
  std::string cause;           // "drift", "gust", "gps" or ""
  double onset_time = -1;      // cause starts
  double deviation_time = -1;  // first frame with offset / length > delta
  nlohmann::ordered_json cause_params;
  uint64_t seed = 0;
};

// Simulates landing number `index` (scene, trajectory, ground truth; no rendering).
// build_world = false skips textures and faces (fast; geometry and labels only).
LandingSim simulate_landing(const LandingOptions& opt, int index, bool build_world = true);

// Ground truth JSON of one landing (frames with instances).
nlohmann::ordered_json landing_json(const LandingSim& sim, const LandingOptions& opt, const std::string& video_name);

// Writes OUT/landing_NNN.{mp4,json} and OUT/landings.json; returns a summary.
nlohmann::ordered_json run_landing(const LandingOptions& opt);

// Generation speed: renders and encodes landing frames with `workers` threads; JSON summary with fps.
nlohmann::ordered_json run_benchmark(int width, int height, int workers, int frames_per_worker, const std::string& tmp_dir);

// Process-wide tuning for the generator (single-threaded OpenCV inside workers, allocator that
// keeps large blocks instead of returning them to the kernel). Called by run_* automatically.
void tune_process();

}  // namespace aerolite::synth
