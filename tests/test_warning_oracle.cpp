// Algorithm 1 on the simulator's own ground truth (perfect perception): the decision made from the
// labelled nest / QR / house instances in the 640x640 center crop must agree with the simulator's
// geometric deviating flag (offset / nest length > delta, from the camera and nest poses) on most
// frames. This ties the warning metrics to the ground truth they are measured against. The decision
// with memory of the landing (LandingMemory) must agree on all but a few frames, including those
// where the paper's rule is blind: the nest gone from view while the camera is over a roof.
#include <catch2/catch.hpp>
#include <sstream>

#include "aerolite/deviation.h"
#include "aerolite/landing_memory.h"
#include "aerolite/synth/landing.h"

using namespace aerolite;

TEST_CASE("Algorithm 1 on ground-truth instances agrees with the simulator's deviating flags", "[warning][synth]") {
  synth::LandingOptions opt;
  opt.videos = 4;
  opt.deviate_share = 0.5;
  opt.seed = 3;
  opt.write_video = false;
  opt.quiet = true;
  DeviationConfig dc;
  dc.delta = opt.delta;
  int64_t frames = 0, agree = 0, in_crop = 0, agree_in_crop = 0;
  int64_t other[3][5][2] = {};  // [rule][stage][agrees] for frames not decided by the nest rule
  int64_t memory_agree = 0, blind = 0, blind_memory_agree = 0;
  for (int v = 0; v < opt.videos; ++v) {
    synth::LandingSim sim = synth::simulate_landing(opt, v, /*build_world=*/true);
    const nlohmann::ordered_json j = synth::landing_json(sim, opt, "oracle");
    const int W = j["width"], H = j["height"];
    const float ox = (W - 640) / 2.0f, oy = (H - 640) / 2.0f;
    LandingMemory memory(dc);  // one landing
    for (const auto& f : j["frames"]) {
      std::vector<GtInstance> gt;
      for (const auto& in : f["instances"]) {
        GtInstance g;
        const std::string c = in["class"];
        g.cls = c == "nest" ? 0 : c == "qrcode" ? 1 : 2;
        const auto b = in["bbox"];
        g.box[0] = b[0], g.box[1] = b[1], g.box[2] = b[0].get<float>() + b[2].get<float>(),
        g.box[3] = b[1].get<float>() + b[3].get<float>();
        std::vector<float> poly;
        for (const auto& p : in["polygon"]) {
          if (p.is_array()) {
            poly.push_back(p[0]);
            poly.push_back(p[1]);
          } else {
            poly.push_back(p);
          }
        }
        g.polygons.push_back(poly);
        gt.push_back(g);
      }
      const FrameObservation obs = observe_ground_truth(gt, 640, 640, ox, oy);
      const Decision d = decide(obs, dc);
      const Decision m = memory.decide(obs, f["t"].get<double>());
      const bool truth = f["deviating"];
      ++frames;
      agree += d.deviating == truth;
      memory_agree += m.deviating == truth;
      if (truth && d.rule == Decision::Case::HousesOnly && !d.deviating) {  // the blind spot
        ++blind;
        blind_memory_agree += m.deviating;
      }
      // Frames whose target is inside the crop: the nest-based rule applies.
      if (f["target_in_image"].get<bool>() && d.rule == Decision::Case::NestOrQr) {
        ++in_crop;
        agree_in_crop += d.deviating == truth;
      } else {
        const std::string st = f["stage"];
        other[static_cast<int>(d.rule)][st[1] - '1'][d.deviating == truth]++;
      }
    }
  }
  const double all = static_cast<double>(agree) / frames, nest = static_cast<double>(agree_in_crop) / in_crop;
  std::ostringstream breakdown;
  for (int r = 0; r < 3; ++r)
    for (int st = 0; st < 5; ++st)
      if (other[r][st][0] + other[r][st][1])
        breakdown << " rule " << r << " P" << st + 1 << ": " << other[r][st][1] << " agree / " << other[r][st][0] << " not;";
  INFO("frames not decided by the nest rule:" << breakdown.str());
  INFO(frames << " frames: agreement " << all << "; " << in_crop << " frames decided by the nest rule: " << nest);
  CHECK(frames > 1000);
  CHECK(in_crop > frames / 2);
  // Wherever the nest (or QR code) is seen, the image-space rule reproduces the 3-D ground truth.
  CHECK(nest >= 0.99);  // measured 1.0 (2356 frames)
  // The rest is Algorithm 1's own blind spot, measured 0.895 overall: when a deviating landing has
  // carried the nest out of the crop in P3-P5 while the camera is still over a roof, the houses-only
  // rule says "not deviating" (and near touchdown in P5 the same happens over the nest's own roof).
  // A drop below 0.85 means the simulator or the decision changed, not the rule.
  CHECK(all >= 0.85);
  // With memory: a lost nest is a deviation whatever roof the camera is over.
  INFO("memory rule: agreement " << static_cast<double>(memory_agree) / frames << "; " << blind
                                 << " blind-spot frames of the paper's rule, memory right on " << blind_memory_agree);
  CHECK(blind > 100);  // these landings do include the roof case
  CHECK(static_cast<double>(memory_agree) / frames >= 0.995);
  CHECK(blind_memory_agree == blind);
}
