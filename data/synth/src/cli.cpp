#include "aerolite/synth/cli.h"

#include "aerolite/cli.h"

#include "aerolite/synth/landing.h"
#include "aerolite/synth/preview.h"
#include "aerolite/synth/still.h"
#include "aerolite/synth/util.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <stdexcept>

namespace aerolite::synth {

namespace {

// A value the option's own parser refused (exit status 2); the message starts with the option's name.
struct UsageError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

// A fixed value or a MIN:MAX range of [lo, hi] (in unit), as --hfov and --altitude take it.
void parse_range(const std::string& opt, const std::string& v, double lo, double hi, const char* unit, double& a,
                 double& b) {
  auto num = [&](const std::string& t) {
    double x = 0;
    if (!CLI::detail::lexical_cast(t, x) || !(x >= lo && x <= hi))
      throw UsageError(opt + ": expected " + unit + " in [" + CLI::detail::to_string(lo) + ", " +
                       CLI::detail::to_string(hi) + "] (X or MIN:MAX), got '" + v + "'");
    return x;
  };
  const auto c = v.find(':');
  if (c == std::string::npos) {
    a = b = num(v);
  } else {
    a = num(v.substr(0, c));
    b = num(v.substr(c + 1));
    if (b < a) throw UsageError(opt + ": range '" + v + "' must be MIN:MAX with MIN <= MAX");
  }
}

void parse_hfov(const std::string& opt, const std::string& v, double& a, double& b) {
  parse_range(opt, v, 10, 170, "degrees", a, b);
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

// The frame size options of a mode: --width W --height H, or --imgsz S for both.
void add_size(CLI::App* app, int& w, int& h) {
  auto* ow = app->add_option("--width", w, "Frame width")->type_name("W")->check(CLI::Range(64, 8192));
  auto* oh = app->add_option("--height", h, "Frame height")->type_name("H")->check(CLI::Range(64, 8192));
  app->add_option_function<int>("--imgsz", [&w, &h](int s) { w = h = s; }, "Sets --width and --height to S")
      ->type_name("S")
      ->check(CLI::Range(64, 8192))
      ->excludes(ow)
      ->excludes(oh);
}

// Options shared by the run modes (still, landing).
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

void add_common(CLI::App* app, Common& c) {
  app->add_option("--out", c.out, "Output directory")->type_name("DIR")->required();
  app->add_option("--seed", c.seed, "Random seed; same seed + options = same output")->type_name("N")->check(CLI::NonNegativeNumber);
  app->add_option("--workers", c.workers, "Parallel workers; the output does not depend on it")
      ->type_name("N")
      ->check(CLI::Range(1, 256));
  add_size(app, c.width, c.height);
  cli::add_parsed(
      *app, "--hfov", [&c](const std::string& o, const std::string& v) { parse_hfov(o, v, c.hfov_min, c.hfov_max); },
      "Horizontal field of view, fixed or drawn per image/video (default 65:85; still with the\n"
      "geometry family: 35:95)")
      ->type_name("DEG|MIN:MAX");
  app->add_option("--qr-min-px", c.qr_min_px, "Label a QR code when its shortest projected side is >= X px")
      ->type_name("X")
      ->check(CLI::Range(0.0, 1000.0));
  cli::add_parsed(
      *app, "--families", [&c](const std::string& o, const std::string& v) { c.families = parse_families(o, v); },
      "Randomized appearance families (default all): all, none, or a comma list of nest marker house\n"
      "ground camera geometry; -NAME,... = all but these")
      ->type_name("LIST");
  cli::add_parsed(
      *app, "--lighting", [&c](const std::string& o, const std::string& v) { c.lighting = parse_lighting_opt(o, v); },
      "Force day | overcast | low | night (default: random mix)")
      ->type_name("L");
  cli::add_parsed(
      *app, "--rain", [&c](const std::string& o, const std::string& v) { c.rain = parse_switch(o, v); },
      "Force rain off/on (default random, 14%)")
      ->type_name("0|1|random");
  cli::add_parsed(
      *app, "--fog", [&c](const std::string& o, const std::string& v) { c.fog = parse_switch(o, v); },
      "Force fog off/on (default random, 12%)")
      ->type_name("0|1|random");
  app->add_flag("--quiet", c.quiet, "No progress lines on stderr");
}

// The options every run mode has (still, landing).
template <class Options>
void set_run_options(const Common& c, Options& o) {
  o.out = c.out;
  o.seed = c.seed;
  o.workers = c.workers;
  o.quiet = c.quiet;
}

// still mode: the dataset.
int run_still_mode(const Common& c, StillOptions& o, int blur) {
  set_run_options(c, o);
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

// landing mode: the videos.
int run_landing_mode(const Common& c, LandingOptions& o) {
  set_run_options(c, o);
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

// generation speed (landing videos) as one JSON line.
int run_bench_mode(int w, int h, int workers, int frames) {
  const auto tmp = std::filesystem::temp_directory_path() / ("aerolite-synth-bench-" + std::to_string(::getpid()));
  const auto j = run_benchmark(w, h, workers, frames, tmp.string());
  std::error_code ec;
  std::filesystem::remove_all(tmp, ec);
  std::cout << j.dump() << std::endl;
  return 0;
}

}  // namespace

int cli_main(const std::vector<std::string>& argv) {
  CLI::App app{"UAV landing simulator (pinhole camera over a textured 3D scene).\n"
               "  aerolite-synth still   --out DIR [options]    a COCO dataset of still images\n"
               "  aerolite-synth landing --out DIR [options]    landing videos with per-frame ground truth\n"
               "  aerolite-synth preview --out DIR [options]    the documentation pictures\n"
               "  aerolite-synth bench [options]                generation speed (--benchmark: with the defaults)\n"
               "The options of a mode: aerolite-synth MODE --help (all modes: --help-all).",
               "aerolite-synth"};
  cli::setup(app,
             "still writes OUT/images/{train,val}/NNNNNN.jpg and OUT/annotations/instances_{train,val}.json (COCO,\n"
             "categories 1 Nest, 2 QRcode, 3 House); defaults 7506 train / 1636 val images, class balance as\n"
             "UAVLandData. landing writes OUT/landing_NNN.mp4 + OUT/landing_NNN.json (per-frame ground truth) and\n"
             "OUT/landings.json. --options FILE takes a mode's options from a TOML/INI file, in a section named\n"
             "after the mode ([still] train = 8000); docs/SYNTH.md.");
  cli::add_options_file(app);
  app.fallthrough();  // --options may also come after the mode
  app.require_subcommand(0, 1);
  bool benchmark = false;
  app.add_flag("--benchmark", benchmark, "Same as \"bench\" with the defaults (640x640, 2 workers, 300 frames)");

  CLI::App* still = app.add_subcommand("still", "A COCO dataset of still images");
  Common sc;
  StillOptions so;
  int blur = -1;
  add_common(still, sc);
  cli::add_parsed(
      *still, "--altitude",
      [&so](const std::string& o, const std::string& v) {
        parse_range(o, v, 0.3, 40, "metres", so.cfg.altitude_min, so.cfg.altitude_max);
      },
      "Camera height above the nest top, fixed or drawn per image (default: time-weighted like landing\n"
      "videos, 0.35-35 m; 40 m with the geometry family, the highest); images with several houses\n"
      "or without a nest may go higher, small QR codes lower")
      ->type_name("M|MIN:MAX");
  still->add_option("--train", so.train, "Train split size")->type_name("N")->check(CLI::Range(0, 10000000));
  still->add_option("--val", so.val, "Val split size")->type_name("N")->check(CLI::Range(0, 10000000));
  cli::add_parsed(
      *still, "--blur", [&blur](const std::string& o, const std::string& v) { blur = parse_switch(o, v); },
      "Force motion blur (default random, 15%)")
      ->type_name("0|1|random");
  std::vector<std::string> holdout, exclude;
  still->add_option("--holdout", holdout,
                    "Held-out family value: never in train, the only value in val (repeatable); keys and values: " +
                        look_values_help())
      ->type_name("KEY=V[+V]")
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll)
      ->expected(1);
  still->add_option("--exclude", exclude, "Value in neither split (an in-family val set for a holdout run; repeatable)")
      ->type_name("KEY=V[+V]")
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll)
      ->expected(1);

  CLI::App* landing = app.add_subcommand("landing", "Landing videos with per-frame ground truth");
  Common lc;
  LandingOptions lo;
  add_common(landing, lc);
  landing->add_option("--videos", lo.videos, "Number of landing videos")->type_name("N")->check(CLI::Range(0, 100000));
  landing->add_option("--fps", lo.fps, "Frame rate (10-30 recommended)")->type_name("F")->check(CLI::Range(1.0, 120.0));
  landing->add_option("--delta", lo.delta, "Deviating iff offset / nest length > D")
      ->type_name("D")
      ->check(CLI::Validator(
          [](std::string& v) {
            double x = 0;
            return CLI::detail::lexical_cast(v, x) && x > 0 && x <= 100 ? std::string() : "expected a number in (0, 100], got '" + v + "'";
          },
          "(0, 100]"));
  landing->add_option("--deviate-share", lo.deviate_share, "Share of deviating landings")->type_name("P")->check(CLI::Range(0.0, 1.0));
  landing->add_flag("--frames", lo.frames, "Also write PNG frames to OUT/landing_NNN_frames/");
  landing->add_option("--max-frames", lo.max_frames, "Truncate each video to N frames (debugging)")
      ->type_name("N")
      ->check(CLI::Range(1, 100000000));
  landing->add_option("--codec", lo.codec, "Video codec (MJPG writes .avi)")
      ->type_name("FOURCC")
      ->check(CLI::Validator(
          [](std::string& v) { return v.size() == 4 ? std::string() : "expected a four-character code such as mp4v or MJPG, got '" + v + "'"; },
          "FOURCC"));

  CLI::App* preview = app.add_subcommand("preview", "The documentation pictures");
  std::string preview_out, only;
  int size = 320;
  uint64_t preview_seed = 0;
  preview->add_option("--out", preview_out, "Output directory")->type_name("DIR")->required();
  preview->add_option("--size", size, "Width of the written PNGs")->type_name("PX")->check(CLI::Range(32, 8192));
  preview->add_option("--only", only,
                      "One picture: day overcast lowlight night rain fog motion_blur high_altitude touchdown\n"
                      "distractors labels family_nest family_marker family_house family_ground family_camera\n"
                      "family_geometry")
      ->type_name("NAME");
  preview->add_option("--seed", preview_seed, "Seed offset")->type_name("N")->check(CLI::NonNegativeNumber);

  CLI::App* bench = app.add_subcommand("bench", "Generation speed of landing videos as one JSON line");
  int bw = 640, bh = 640, bworkers = 2, bframes = 300;
  add_size(bench, bw, bh);
  bench->add_option("--workers", bworkers, "Parallel workers")->type_name("N")->check(CLI::Range(1, 256));
  bench->add_option("--frames", bframes, "Frames per worker")->type_name("N")->check(CLI::Range(1, 1000000));

  try {
    if (auto rc = cli::parse(app, std::vector<std::string>(argv.begin() + (argv.empty() ? 0 : 1), argv.end()))) return *rc;
    if (still->parsed()) {
      for (const std::string& v : holdout) so.holdout.push_back(parse_look_arg("--holdout", v, parse_look_filter));
      for (const std::string& v : exclude) so.exclude.push_back(parse_look_arg("--exclude", v, parse_look_filter));
      return run_still_mode(sc, so, blur);
    }
    if (landing->parsed()) return run_landing_mode(lc, lo);
    if (preview->parsed()) {
      try {
        return run_preview(preview_out, size, preview_seed, only);
      } catch (const std::invalid_argument& e) {
        throw UsageError(e.what());
      }
    }
    if (bench->parsed() || benchmark) return run_bench_mode(bw, bh, bworkers, bframes);
    return cli::usage_error(app, "expected a mode: still, landing, preview or bench");
  } catch (const UsageError& e) {
    return cli::usage_error(app, e.what());
  } catch (const std::exception& e) {
    std::cerr << "aerolite-synth: error: " << e.what() << "\n";
    return 1;
  }
}

}  // namespace aerolite::synth
