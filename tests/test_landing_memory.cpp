// The decision with memory of the landing (LandingMemory, docs/WARNING.md "Decision with memory")
// against the paper's memoryless Algorithm 1 on hand-made frame sequences: the nest seen and then
// lost over its own roof, a brief miss, a one-frame flicker, the nest never seen, a QR code only,
// and the resets between landings. Crop 640x640: vision center (320, 320).
#include <catch2/catch.hpp>
#include <cmath>
#include <functional>
#include <stdexcept>

#include "aerolite/landing_memory.h"

using namespace aerolite;
using Case = Decision::Case;

namespace {

ObservedObject centered(int cls, float cx, float cy, float w, float h) {
  ObservedObject o;
  o.cls = cls;
  o.score = 0.9f;
  o.box[0] = cx - w / 2;
  o.box[1] = cy - h / 2;
  o.box[2] = cx + w / 2;
  o.box[3] = cy + h / 2;
  return o;
}
FrameObservation frame(std::vector<ObservedObject> objects) {
  FrameObservation f;
  f.width = f.height = 640;
  f.objects = std::move(objects);
  return f;
}
// A roof (house) under the whole crop: the vision center is always inside it.
ObservedObject roof() { return centered(kClassHouse, 320, 320, 600, 600); }
FrameObservation nest_on_roof(float cx, float cy) { return frame({roof(), centered(kClassNest, cx, cy, 100, 100)}); }

// Runs a sequence of frames at `fps` through both rules; frame k is make(k).
struct Run {
  std::vector<Decision> paper, memory;
};
Run run(int n, double fps, const std::function<FrameObservation(int)>& make, DeviationConfig cfg = {}) {
  Run r;
  cfg.rule = WarningRule::Memory;
  LandingMemory mem(cfg);
  DeviationConfig paper_cfg = cfg;
  paper_cfg.rule = WarningRule::Paper;
  LandingMemory paper(paper_cfg);
  for (int k = 0; k < n; ++k) {
    const FrameObservation f = make(k);
    r.paper.push_back(paper.decide(f, k / fps));
    r.memory.push_back(mem.decide(f, k / fps));
  }
  return r;
}
int alerts(const std::vector<Decision>& ds, int confirm = 3) {
  AlertConfirmer c(confirm);
  int n = 0;
  for (const auto& d : ds) n += c.update(d.deviating);
  return n;
}

}  // namespace

TEST_CASE("landing memory: nest seen, then lost over its own roof, is a deviation", "[deviation][memory]") {
  // 10 fps. The nest drifts right at 100 px/s (l = 100 px) from the center; from frame 20 (t = 2 s,
  // the nest at x = 520, d/l = 2) it is out of sight and only the roof under the center is seen.
  const Run r = run(40, 10, [](int k) {
    if (k < 20) return nest_on_roof(320 + 10.f * k, 320);
    return frame({roof()});
  });
  // While the nest is seen both rules agree: deviating once d/l > 0.5, i.e. from x = 371 (frame 6).
  for (int k = 0; k < 20; ++k) {
    CHECK(r.paper[k].deviating == (k >= 6));
    CHECK(r.memory[k].deviating == r.paper[k].deviating);
    CHECK(r.memory[k].rule == Case::NestOrQr);
  }
  // Then the paper's rule says "houses only, center inside": safe; the memory says deviating.
  for (int k = 20; k < 40; ++k) {
    INFO("frame " << k);
    CHECK(r.paper[k].rule == Case::HousesOnly);
    CHECK_FALSE(r.paper[k].deviating);
    CHECK(r.memory[k].deviating);
  }
  // Up to coast_s = 0.5 s after the last sighting (t = 1.9 s) the track carries the drift on:
  // predicted x = 510 + 100 px/s * (t - 1.9).
  for (int k = 20; k <= 24; ++k) {
    INFO("frame " << k);
    CHECK(r.memory[k].rule == Case::Coasting);
    CHECK(r.memory[k].target[0] == Approx(510 + 10.0 * (k - 19)).margin(2.0));
    CHECK(r.memory[k].target[1] == Approx(320).margin(1.0));
    CHECK(r.memory[k].l == Approx(100).margin(1.0));
    CHECK(r.memory[k].since_seen_s == Approx(0.1 * (k - 19)));
  }
  CHECK(r.memory[20].reason.find("coasting (nest last seen 0.1 s ago") == 0);
  for (int k = 25; k < 40; ++k) CHECK(r.memory[k].rule == Case::TargetLost);
  CHECK(r.memory[31].reason == "target lost (nest last seen 1.2 s ago)");
  // The paper's rule clears the alert (3 safe frames re-arm it); the memory keeps it.
  AlertConfirmer paper(3), memory(3);
  for (int k = 0; k < 40; ++k) {
    paper.update(r.paper[k].deviating);
    memory.update(r.memory[k].deviating);
  }
  CHECK_FALSE(paper.alert_active());
  CHECK(memory.alert_active());
}

TEST_CASE("landing memory: a brief miss is coasted, at any frame rate", "[deviation][memory]") {
  for (double fps : {10.0, 30.0}) {
    INFO(fps << " fps");
    // The nest hovers at (330, 320) (d/l = 0.1); for 0.3 s from t = 1 s it is not detected (nothing
    // at all: Algorithm 1 says "target left the crop").
    const int n = static_cast<int>(3 * fps), miss0 = static_cast<int>(fps), miss1 = static_cast<int>(1.3 * fps);
    const Run r = run(n, fps, [&](int k) {
      if (k >= miss0 && k < miss1) return frame({});
      return frame({centered(kClassNest, 330, 320, 100, 100)});
    });
    for (int k = miss0; k < miss1; ++k) {
      INFO("frame " << k);
      CHECK(r.paper[k].rule == Case::Nothing);
      CHECK(r.paper[k].deviating);
      CHECK(r.memory[k].rule == Case::Coasting);
      CHECK_FALSE(r.memory[k].deviating);
      CHECK(r.memory[k].ratio == Approx(0.1).margin(0.02));
    }
    // Three or more missed frames fire an alert under the paper's rule, none with the memory.
    CHECK(alerts(r.paper) == 1);
    CHECK(alerts(r.memory) == 0);
  }
}

TEST_CASE("landing memory: the coasted length stays near the last sighting's", "[deviation][memory]") {
  // The nest (l = 100) hovers at the center, then only its QR code is seen (l = 4 * 15 = 60: the
  // length estimate jumps), then nothing for 0.5 s. The length's rate says "shrinking fast"; the
  // coasted length is kept within 25 % of the last sighting's (60), so the target 20 px off
  // the center stays on target (d / l <= 20 / 45) instead of a shrinking l making it "deviating".
  const Run r = run(20, 10, [](int k) {
    if (k < 10) return frame({centered(kClassNest, 340, 320, 100, 100)});  // d = 20: d/l 0.2, then 0.33
    if (k < 13) return frame({centered(kClassQr, 340, 320, 15, 15)});
    return frame({});
  });
  for (int k = 13; k <= 17; ++k) {
    INFO("frame " << k << ": " << r.memory[k].reason);
    REQUIRE(r.memory[k].rule == Case::Coasting);
    CHECK(r.memory[k].l >= 0.75 * 60);
    CHECK(r.memory[k].l <= 1.25 * 60);
    CHECK_FALSE(r.memory[k].deviating);
  }
}

TEST_CASE("landing memory: a miss longer than the coast time is a lost target", "[deviation][memory]") {
  DeviationConfig cfg;
  cfg.coast_s = 0.2;
  const Run r = run(20, 10, [](int k) { return k < 5 ? frame({centered(kClassNest, 320, 320, 100, 100)}) : frame({}); }, cfg);
  CHECK(r.memory[5].rule == Case::Coasting);  // 0.1 s
  CHECK(r.memory[6].rule == Case::Coasting);  // 0.2 s: the bound is inclusive
  CHECK_FALSE(r.memory[6].deviating);
  CHECK(r.memory[7].rule == Case::TargetLost);
  CHECK(r.memory[7].deviating);
}

TEST_CASE("landing memory: a brief miss during a deviation does not hide the alert", "[deviation][memory]") {
  // The nest sits at d/l = 1 (deviating); at frames 3 and 4 only the roof is seen, center inside.
  const Run r = run(10, 10, [](int k) {
    if (k == 3 || k == 4) return frame({roof()});
    return nest_on_roof(420, 320);
  });
  CHECK_FALSE(r.paper[3].deviating);
  CHECK(r.memory[3].rule == Case::Coasting);
  CHECK(r.memory[3].deviating);
  CHECK(r.memory[4].deviating);
  // Paper: deviating frames 0-2 fire at frame 2 anyway; the memory keeps every frame deviating.
  for (const auto& d : r.memory) CHECK(d.deviating);
}

TEST_CASE("landing memory: one flicker onto a far-off detection is bridged, two are believed", "[deviation][memory]") {
  // The nest hovers at the center; at frame 10 a false nest appears at (600, 600) instead; at
  // frames 20 and 21 the nest is really there.
  const Run r = run(30, 10, [](int k) {
    if (k == 10 || k == 20 || k == 21) return frame({centered(kClassNest, 600, 600, 100, 100)});
    return frame({centered(kClassNest, 320, 320, 100, 100)});
  });
  CHECK(r.paper[10].deviating);
  CHECK(r.memory[10].rule == Case::Coasting);
  CHECK_FALSE(r.memory[10].deviating);
  CHECK(r.memory[10].reason.find("off the track") != std::string::npos);
  CHECK(r.memory[11].rule == Case::NestOrQr);  // back on the track: an ordinary sighting
  CHECK(r.memory[20].rule == Case::Coasting);
  CHECK(r.memory[21].rule == Case::NestOrQr);  // the second one in a row is the target
  CHECK(r.memory[21].deviating);
  CHECK(r.memory[22].rule == Case::Coasting);  // the jump back is off the new track: bridged once
  CHECK(r.memory[23].rule == Case::NestOrQr);
}

TEST_CASE("landing memory: the nest never seen gives Algorithm 1 as is", "[deviation][memory]") {
  // Houses with the center inside, then outside, then nothing, then a house again.
  const Run r = run(40, 10, [](int k) {
    if (k < 10) return frame({roof()});
    if (k < 20) return frame({centered(kClassHouse, 100, 100, 80, 80)});
    if (k < 30) return frame({});
    return frame({roof()});
  });
  for (int k = 0; k < 40; ++k) {
    INFO("frame " << k);
    CHECK(r.memory[k].rule == r.paper[k].rule);
    CHECK(r.memory[k].deviating == r.paper[k].deviating);
    CHECK(r.memory[k].reason == r.paper[k].reason);
    CHECK(r.memory[k].deviating == (k >= 10 && k < 30));
  }
}

TEST_CASE("landing memory: a QR code only is a target too", "[deviation][memory]") {
  // A 20 px QR code (l = 4 * 20 = 80) at the center for 1 s, then only the roof.
  const Run r = run(30, 10, [](int k) {
    if (k < 10) return frame({roof(), centered(kClassQr, 320, 320, 20, 20)});
    return frame({roof()});
  });
  CHECK(r.memory[9].rule == Case::NestOrQr);
  CHECK(r.memory[9].l == Approx(80));
  CHECK(r.memory[12].rule == Case::Coasting);
  CHECK(r.memory[12].l == Approx(80).margin(1.0));
  CHECK_FALSE(r.memory[12].deviating);
  CHECK(r.memory[20].rule == Case::TargetLost);
  CHECK(r.memory[20].reason == "target lost (QR code last seen 1.1 s ago)");
  CHECK_FALSE(r.paper[20].deviating);
}

TEST_CASE("landing memory: reset between landings - time going back - long absence", "[deviation][memory]") {
  DeviationConfig cfg;
  cfg.landing_reset_after_s = 5;
  LandingMemory m(cfg);
  const FrameObservation nest = nest_on_roof(320, 320), roof_only = frame({roof()});
  m.decide(nest, 0.0);
  CHECK(m.target_seen());
  CHECK(m.decide(roof_only, 1.0).rule == Case::TargetLost);
  SECTION("reset()") {
    m.reset();
    CHECK_FALSE(m.target_seen());
    CHECK(m.decide(roof_only, 1.1).rule == Case::HousesOnly);
  }
  SECTION("time goes back: a new source") {
    const Decision d = m.decide(roof_only, 0.0);
    CHECK(d.rule == Case::HousesOnly);
    CHECK_FALSE(d.deviating);
  }
  SECTION("no target for landing_reset_after_s") {
    CHECK(m.decide(roof_only, 5.0).rule == Case::TargetLost);  // exactly 5 s: still this landing
    CHECK(m.decide(roof_only, 5.1).rule == Case::HousesOnly);
    CHECK_FALSE(m.target_seen());
  }
  SECTION("landing_reset_after_s = 0: never") {
    DeviationConfig never = cfg;
    never.landing_reset_after_s = 0;
    LandingMemory n(never);
    n.decide(nest, 0.0);
    CHECK(n.decide(roof_only, 3600.0).rule == Case::TargetLost);
  }
}

TEST_CASE("landing memory: rule names and bad configurations", "[deviation][memory]") {
  CHECK(parse_warning_rule("paper") == WarningRule::Paper);
  CHECK(parse_warning_rule("memory") == WarningRule::Memory);
  CHECK(std::string(warning_rule_name(WarningRule::Paper)) == "paper");
  try {
    parse_warning_rule("kalman", "--rule");
    FAIL("no exception");
  } catch (const std::invalid_argument& e) {
    CHECK(std::string(e.what()).find("--rule kalman") != std::string::npos);
  }
  DeviationConfig bad;
  bad.coast_s = -1;
  CHECK_THROWS_AS(LandingMemory(bad), std::invalid_argument);
  CHECK(std::string(case_name(Case::Coasting)) == "coasting");
  CHECK(std::string(case_name(Case::TargetLost)) == "target_lost");
}

TEST_CASE("constant-velocity filter: follows a ramp and extrapolates it", "[deviation][memory]") {
  ConstantVelocity1D f(0.6, 0.005);
  f.init(0.5);
  for (int k = 1; k <= 10; ++k) {
    f.predict(0.1);
    f.update(0.5 + 0.02 * k);  // 0.2 per second
  }
  CHECK(f.value() == Approx(0.7).margin(1e-3));
  CHECK(f.rate() == Approx(0.2).margin(0.01));
  f.predict(0.5);
  CHECK(f.value() == Approx(0.8).margin(0.006));
  const double v0 = f.variance();
  f.predict(0.5);
  CHECK(f.variance() > v0);  // uncertainty grows while coasting
}
