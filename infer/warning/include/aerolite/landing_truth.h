// Reader of a landing's ground truth (aerolite-synth landing's OUT/landing_NNN.json, docs/SYNTH.md): the per-frame
// time, stage, deviating flag and instances that aerolite-warn-eval scores against. Only the keys read here are
// checked; the file's other keys (camera, scene, nest, ...) are ignored.
#pragma once
#include <optional>
#include <string>
#include <vector>

#include "aerolite/deviation.h"

namespace aerolite {

struct LandingTruthFrame {
  double t = 0;          // seconds
  int stage = 1;         // 1..5 (P1..P5)
  bool deviating = false;
  std::vector<GtInstance> instances;  // native pixels; polygons as x0,y0,x1,y1,... (possibly none)
};

struct LandingTruth {
  int width = 0, height = 0;  // the video's frame size
  double fps = 20;
  std::optional<double> deviation_time;  // seconds, when the landing deviates ("deviating": true)
  std::vector<LandingTruthFrame> frames;
};

// Parses and validates the text; every error is an nn::Error naming `source` and the key (and the frame and
// instance index). class_names: the instance classes in index order ("class" must be one of them).
LandingTruth parse_landing_truth(const std::string& text, const std::string& source,
                                 const std::vector<std::string>& class_names);
LandingTruth load_landing_truth(const std::string& path, const std::vector<std::string>& class_names);

}  // namespace aerolite
