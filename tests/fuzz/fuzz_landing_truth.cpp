// libFuzzer harness: aerolite::parse_landing_truth (aerolite-synth's landing_NNN.json, read by aerolite-warn-eval).
// Contract: nn::Error or a LandingTruth; its instances then go through observe_ground_truth's input checks here.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "aerolite/landing_truth.h"
#include "nn/tensor.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const aerolite::LandingTruth lt = aerolite::parse_landing_truth(text, "fuzz.json", {"nest", "qrcode", "house"});
    if (lt.width <= 0 || lt.height <= 0) std::abort();
    for (const auto& f : lt.frames) {
      if (f.stage < 1 || f.stage > 5) std::abort();
      for (const auto& g : f.instances) {
        if (g.cls < 0 || g.cls > 2) std::abort();
        for (const auto& p : g.polygons)
          if (p.size() % 2) std::abort();
      }
    }
  } catch (const nn::Error&) {
  }
  return 0;
}
