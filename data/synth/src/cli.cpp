#include "aerolite/synth/cli.h"

#include "aerolite/synth/landing.h"
#include "aerolite/synth/preview.h"
#include "aerolite/synth/still.h"
#include "aerolite/synth/util.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <stdexcept>

namespace aerolite::synth {

namespace {

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

long parse_long(const std::string& opt, const std::string& v, long lo, long hi) {
  errno = 0;
  char* end = nullptr;
  const long x = std::strtol(v.c_str(), &end, 10);
  if (v.empty() || *end || errno) throw UsageError(opt + ": expected an integer, got '" + v + "'");
  if (x < lo || x > hi)
    throw UsageError(opt + ": " + v + " is out of range [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return x;
}

double parse_double(const std::string& opt, const std::string& v, double lo, double hi, bool lo_open = false) {
  errno = 0;
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end || errno || !(x == x)) throw UsageError(opt + ": expected a number, got '" + v + "'");
  if (x < lo || x > hi || (lo_open && x <= lo)) {
    char b[160];
    std::snprintf(b, sizeof b, ": %s is out of range %s%g, %g]", v.c_str(), lo_open ? "(" : "[", lo, hi);
    throw UsageError(opt + b);
  }
  return x;
}

uint64_t parse_seed(const std::string& opt, const std::string& v) {
  errno = 0;
  char* end = nullptr;
  const unsigned long long x = std::strtoull(v.c_str(), &end, 10);
  if (v.empty() || *end || errno || v[0] == '-') throw UsageError(opt + ": expected a non-negative integer, got '" + v + "'");
  return x;
}

void parse_hfov(const std::string& opt, const std::string& v, double& a, double& b) {
  const auto c = v.find(':');
  if (c == std::string::npos) {
    a = b = parse_double(opt, v, 10, 170);
  } else {
    a = parse_double(opt, v.substr(0, c), 10, 170);
    b = parse_double(opt, v.substr(c + 1), 10, 170);
    if (b < a) throw UsageError(opt + ": range '" + v + "' must be MIN:MAX with MIN <= MAX");
  }
}

int parse_switch(const std::string& opt, const std::string& v) {
  if (v == "0" || v == "off" || v == "no") return 0;
  if (v == "1" || v == "on" || v == "yes") return 1;
  if (v == "random" || v == "auto") return -1;
  throw UsageError(opt + ": expected 0/1/random, got '" + v + "'");
}

std::string parse_lighting_opt(const std::string& opt, const std::string& v) {
  Lighting l;
  if (!parse_lighting(v, l)) throw UsageError(opt + ": expected day, overcast, low or night, got '" + v + "'");
  return lighting_name(l);
}

// Runs a look.h parser, turning its std::invalid_argument into a usage error (exit status 2).
template <class F>
auto parse_look_arg(const std::string& opt, const std::string& v, F parse) {
  try {
    return parse(opt, v);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
}

class Args {
 public:
  Args(const std::vector<std::string>& a, size_t start) : a_(a), i_(start) {}
  bool next(std::string& opt) {
    if (i_ >= a_.size()) return false;
    opt = a_[i_++];
    const auto eq = opt.find('=');
    pending_.clear();
    has_pending_ = false;
    if (opt.rfind("--", 0) == 0 && eq != std::string::npos) {
      pending_ = opt.substr(eq + 1);
      has_pending_ = true;
      opt = opt.substr(0, eq);
    }
    if (opt.rfind("--", 0) != 0) throw UsageError("unexpected argument '" + opt + "'");
    return true;
  }
  std::string value(const std::string& opt) {
    if (has_pending_) {
      has_pending_ = false;
      return pending_;
    }
    if (i_ >= a_.size()) throw UsageError(opt + ": missing value");
    return a_[i_++];
  }
  void no_value(const std::string& opt) const {
    if (has_pending_) throw UsageError(opt + ": takes no value");
  }

 private:
  const std::vector<std::string>& a_;
  size_t i_;
  std::string pending_;
  bool has_pending_ = false;
};

// Options shared by the modes; returns true when `opt` was one of them.
struct Common {
  std::string out;
  uint64_t seed = 1;
  int workers = 2;
  int width = 1280, height = 720;
  double hfov_min = -1, hfov_max = -1;  // < 0: the mode's default range
  double qr_min_px = 8;
  unsigned families = LookOptions().families;
  bool quiet = false;
  std::string lighting;
  int rain = -1, fog = -1;
};

bool parse_common(Args& args, const std::string& opt, Common& c) {
  if (opt == "--out") c.out = args.value(opt);
  else if (opt == "--seed") c.seed = parse_seed(opt, args.value(opt));
  else if (opt == "--workers") c.workers = static_cast<int>(parse_long(opt, args.value(opt), 1, 256));
  else if (opt == "--width") c.width = static_cast<int>(parse_long(opt, args.value(opt), 64, 8192));
  else if (opt == "--height") c.height = static_cast<int>(parse_long(opt, args.value(opt), 64, 8192));
  else if (opt == "--imgsz") c.width = c.height = static_cast<int>(parse_long(opt, args.value(opt), 64, 8192));
  else if (opt == "--hfov") parse_hfov(opt, args.value(opt), c.hfov_min, c.hfov_max);
  else if (opt == "--qr-min-px") c.qr_min_px = parse_double(opt, args.value(opt), 0, 1000);
  else if (opt == "--lighting") c.lighting = parse_lighting_opt(opt, args.value(opt));
  else if (opt == "--rain") c.rain = parse_switch(opt, args.value(opt));
  else if (opt == "--fog") c.fog = parse_switch(opt, args.value(opt));
  else if (opt == "--families") c.families = parse_look_arg(opt, args.value(opt), parse_families);
  else if (opt == "--quiet") { args.no_value(opt); c.quiet = true; }
  else return false;
  return true;
}

// The options every run mode has (still, landing); --out is required.
template <class Options>
void set_run_options(const Common& c, const char* mode, Options& o) {
  if (c.out.empty()) throw UsageError(std::string(mode) + ": --out DIR is required");
  o.out = c.out;
  o.seed = c.seed;
  o.workers = c.workers;
  o.quiet = c.quiet;
}

// still mode: options, then the dataset.
int cmd_still(Args& args) {
  std::string opt;
  Common c;
  StillOptions o;
  int blur = -1;
  while (args.next(opt)) {
    if (parse_common(args, opt, c)) continue;
    if (opt == "--train") o.train = static_cast<int>(parse_long(opt, args.value(opt), 0, 10000000));
    else if (opt == "--val") o.val = static_cast<int>(parse_long(opt, args.value(opt), 0, 10000000));
    else if (opt == "--blur") blur = parse_switch(opt, args.value(opt));
    else if (opt == "--holdout") o.holdout.push_back(parse_look_arg(opt, args.value(opt), parse_look_filter));
    else if (opt == "--exclude") o.exclude.push_back(parse_look_arg(opt, args.value(opt), parse_look_filter));
    else if (opt == "--help") { std::cout << cli_usage(); return 0; }
    else throw UsageError("still: unknown option '" + opt + "'");
  }
  set_run_options(c, "still", o);
  o.cfg.width = c.width;
  o.cfg.height = c.height;
  o.cfg.hfov_min = c.hfov_min;
  o.cfg.hfov_max = c.hfov_max;
  o.cfg.labels.qr_min_px = c.qr_min_px;
  o.cfg.lighting = c.lighting;
  o.cfg.rain = c.rain;
  o.cfg.fog = c.fog;
  o.cfg.blur = blur;
  o.cfg.look.families = c.families;
  try {  // a held-out value whose family is off, or a split left without values
    for (bool val : {false, true}) split_look(o.cfg.look, o.holdout, o.exclude, val);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  std::cout << run_still(o).dump() << std::endl;
  return 0;
}

// landing mode: options, then the videos.
int cmd_landing(Args& args) {
  std::string opt;
  Common c;
  LandingOptions o;
  while (args.next(opt)) {
    if (parse_common(args, opt, c)) continue;
    if (opt == "--videos") o.videos = static_cast<int>(parse_long(opt, args.value(opt), 0, 100000));
    else if (opt == "--fps") o.fps = parse_double(opt, args.value(opt), 1, 120);
    else if (opt == "--delta") o.delta = parse_double(opt, args.value(opt), 0, 100, true);
    else if (opt == "--deviate-share") o.deviate_share = parse_double(opt, args.value(opt), 0, 1);
    else if (opt == "--frames") { args.no_value(opt); o.frames = true; }
    else if (opt == "--max-frames") o.max_frames = static_cast<int>(parse_long(opt, args.value(opt), 1, 100000000));
    else if (opt == "--codec") {
      o.codec = args.value(opt);
      if (o.codec.size() != 4) throw UsageError("--codec: expected a four-character code such as mp4v or MJPG, got '" + o.codec + "'");
    } else if (opt == "--help") { std::cout << cli_usage(); return 0; }
    else throw UsageError("landing: unknown option '" + opt + "'");
  }
  set_run_options(c, "landing", o);
  o.width = c.width;
  o.height = c.height;
  if (c.hfov_min >= 0) {
    o.hfov_min = c.hfov_min;
    o.hfov_max = c.hfov_max;
  }
  o.look.families = c.families;
  o.labels.qr_min_px = c.qr_min_px;
  o.lighting = c.lighting;
  o.rain = c.rain;
  o.fog = c.fog;
  std::cout << run_landing(o).dump() << std::endl;
  return 0;
}

// the documentation pictures.
int cmd_preview(Args& args) {
  std::string opt;
  Common c;
  int size = 320;
  std::string only;
  uint64_t off = 0;
  while (args.next(opt)) {
    if (opt == "--out") c.out = args.value(opt);
    else if (opt == "--size") size = static_cast<int>(parse_long(opt, args.value(opt), 32, 8192));
    else if (opt == "--only") only = args.value(opt);
    else if (opt == "--seed") off = parse_seed(opt, args.value(opt));
    else throw UsageError("preview: unknown option '" + opt + "'");
  }
  if (c.out.empty()) throw UsageError("preview: --out DIR is required");
  try {
    return run_preview(c.out, size, off, only);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
}

// generation speed (landing videos) as one JSON line.
int cmd_bench(Args& args) {
  std::string opt;
  int w = 640, h = 640, workers = 2, frames = 300;
  while (args.next(opt)) {
    if (opt == "--width") w = static_cast<int>(parse_long(opt, args.value(opt), 64, 8192));
    else if (opt == "--height") h = static_cast<int>(parse_long(opt, args.value(opt), 64, 8192));
    else if (opt == "--imgsz") w = h = static_cast<int>(parse_long(opt, args.value(opt), 64, 8192));
    else if (opt == "--workers") workers = static_cast<int>(parse_long(opt, args.value(opt), 1, 256));
    else if (opt == "--frames") frames = static_cast<int>(parse_long(opt, args.value(opt), 1, 1000000));
    else throw UsageError("bench: unknown option '" + opt + "'");
  }
  const auto tmp = std::filesystem::temp_directory_path() / ("aerolite-synth-bench-" + std::to_string(::getpid()));
  const auto j = run_benchmark(w, h, workers, frames, tmp.string());
  std::error_code ec;
  std::filesystem::remove_all(tmp, ec);
  std::cout << j.dump() << std::endl;
  return 0;
}

}  // namespace

std::string cli_usage() {
  return R"(aerolite-synth: UAV landing simulator (pinhole camera over a textured 3D scene)

usage:
  aerolite-synth still   --out DIR [--train N] [--val N] [--holdout K=V] [--exclude K=V] [common options]
  aerolite-synth landing --out DIR [--videos N] [--fps F] [--delta D] [--deviate-share P]
                         [--frames] [--max-frames N] [--codec FOURCC] [common options]
  aerolite-synth preview --out DIR [--size PX] [--only NAME]
  aerolite-synth bench   [--width W --height H | --imgsz S] [--workers N] [--frames N]
  aerolite-synth --benchmark   (same as "bench" with defaults: 640x640, 2 workers)

still mode writes OUT/images/{train,val}/NNNNNN.jpg and OUT/annotations/instances_{train,val}.json
(COCO, categories 1 Nest, 2 QRcode, 3 House); defaults 7506 train / 1636 val images, class
balance as UAVLandData.
landing mode writes OUT/landing_NNN.mp4 + OUT/landing_NNN.json (per-frame ground truth) and
OUT/landings.json.

common options:
  --out DIR            output directory (required for still/landing/preview)
  --seed N             random seed (default 1); same seed + options = same output
  --workers N          parallel workers (default 2); output does not depend on it
  --width W --height H frame size (default 1280x720); --imgsz S sets both to S
  --hfov DEG|MIN:MAX   horizontal field of view, fixed or drawn per image/video (default 65:85;
                       still with the geometry family: 55:95)
  --qr-min-px X        label a QR code when its shortest projected side is >= X px (default 8)
  --families LIST      randomized appearance families (default all): all, none, or a comma list of
                       nest marker house ground camera geometry; -NAME,... = all but these
  --lighting L         force day | overcast | low | night (default: random mix)
  --rain 0|1|random    force rain off/on (default random, 14%)
  --fog 0|1|random     force fog off/on (default random, 12%)
  --quiet              no progress lines on stderr
still options:
  --train N --val N    split sizes (default 7506 / 1636)
  --blur 0|1|random    force motion blur (default random, 15%)
  --holdout KEY=V[+V]  held-out family value: never in train, the only value in val (repeatable);
                       keys and values: nest=box|open|pad|hangar, color=white|grey|yellow|black,
                       marker=qr|aruco|apriltag, roof=flat|gable|hip|pitched,
                       ground=mixed|grass|dirt|gravel|asphalt|paving|snow|water
  --exclude KEY=V[+V]  value in neither split (an in-family val set for a holdout run)
landing options:
  --videos N           number of landing videos (default 20)
  --fps F              frame rate (default 20; 10-30 recommended)
  --delta D            deviating iff offset / nest length > D (default 0.5)
  --deviate-share P    share of deviating landings (default 0.5)
  --frames             also write PNG frames to OUT/landing_NNN_frames/
  --max-frames N       truncate each video to N frames (debugging)
  --codec FOURCC       video codec (default mp4v; MJPG writes .avi)
preview options:
  --size PX            width of the written PNGs (default 320)
  --only NAME          one picture: day overcast lowlight night rain fog motion_blur high_altitude
                       touchdown distractors labels family_nest family_marker family_house
                       family_ground family_camera family_geometry
bench options:
  --frames N           frames per worker (default 300)
)";
}

int cli_main(const std::vector<std::string>& argv) {
  try {
    if (argv.size() < 2 || argv[1] == "--help" || argv[1] == "-h" || argv[1] == "help") {
      std::cout << cli_usage();
      return argv.size() < 2 ? 2 : 0;
    }
    std::string cmd = argv[1];
    if (cmd == "--benchmark") {
      cmd = "bench";
    } else if (cmd.rfind("--", 0) == 0) {
      throw UsageError("expected a mode (still, landing, preview, bench) before '" + cmd + "'");
    }
    Args args(argv, 2);
    if (cmd == "still") return cmd_still(args);
    if (cmd == "landing") return cmd_landing(args);
    if (cmd == "preview") return cmd_preview(args);
    if (cmd == "bench") return cmd_bench(args);
    throw UsageError("unknown mode '" + cmd + "' (expected still, landing, preview or bench)");
  } catch (const UsageError& e) {
    std::cerr << "aerolite-synth: " << e.what() << "\n(see aerolite-synth --help)\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "aerolite-synth: error: " << e.what() << "\n";
    return 1;
  }
}

}  // namespace aerolite::synth
