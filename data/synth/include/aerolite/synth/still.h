// Still mode: a COCO dataset of single frames with Nest / QRcode / House polygons.
#pragma once

#include "aerolite/synth/render.h"
#include "aerolite/synth/world.h"

#include <nlohmann/json.hpp>

#include <array>
#include <memory>
#include <string>
#include <vector>

namespace aerolite::synth {

// What one image must contain (exact: the generator retries until the labels match).
struct StillPlanItem {
  int nests = 0;                       // 0, 1 or 2 labelled nests
  std::array<bool, 2> qr{false, false};  // labelled QR code on nest 0 / 1
  bool on_roof = false;
  int houses = 0;                      // labelled houses (a roof nest's house included)
};

struct ClassTargets {
  int nest = 0, qr = 0, house = 0;
};
// Targets of SPEC section 5 scaled to n images of a split ("train" / "val").
ClassTargets spec_targets(const std::string& split, int n);
// The per-image plan of a split: totals exactly `t` (when feasible), deterministic in the seed.
// roof_nests = false (flat roofs held out or excluded): every nest stands on the ground.
std::vector<StillPlanItem> make_plan(int n, const ClassTargets& t, uint64_t seed, bool roof_nests = true);

struct StillConfig {
  int width = 1280, height = 720;
  double hfov_min = -1, hfov_max = -1;   // degrees, drawn per image; < 0: 35-95 with the geometry
                                         // family on, else 65-85
  LookOptions look;                      // appearance families and allowed values
  LabelOptions labels;
  // Overrides (previews, tests); empty / negative = random.
  std::string lighting;                  // day / overcast / low / night
  int rain = -1, fog = -1, blur = -1;
  double altitude_min = -1, altitude_max = -1;  // metres above the nest top (or ground)
  int scene = -1;                        // SceneType
  double distractors = 1.0;
  double center_sigma = 0.25;            // spread of the target around the image centre (crop halves)
  double offset_share = 0.25;            // share of images with the target anywhere in the frame
};

struct StillSample {
  std::unique_ptr<World> world;
  Camera cam;
  std::vector<Instance> labels;
  double altitude = 0;  // camera height above the nest top (nest images) or the ground
  int attempts = 0;
  bool exact = true;    // labels match the plan
};

// Samples the scene and camera of one image (no rendering).
StillSample make_still(uint64_t seed, const StillPlanItem& plan, const StillConfig& cfg);

struct StillOptions {
  std::string out;
  int train = 7506, val = 1636;
  StillConfig cfg;
  uint64_t seed = 1;
  int workers = 2;
  bool quiet = false;
  // Held-out-family protocol: `holdout` values never in train, only they in val; `exclude`
  // values in neither split.
  std::vector<LookFilter> holdout, exclude;
};

// Writes OUT/images/{train,val}/NNNNNN.jpg and OUT/annotations/instances_{train,val}.json.
// Returns a summary (counts per class and split, timing).
nlohmann::ordered_json run_still(const StillOptions& opt);

// The discrete family values a world shows: {nest, color, marker (when printed), roofs [...], ground}.
nlohmann::ordered_json look_json(const World& w);

// COCO JSON of a split from samples (used by run_still and the tests).
nlohmann::ordered_json coco_header();

}  // namespace aerolite::synth
