// Example pictures for docs/SYNTH.md (`aerolite-synth preview`): the condition gallery and one
// mosaic per appearance family (issue 17) showing several values of that family.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace aerolite::synth {

// Names accepted by --only, in output order.
std::vector<std::string> preview_names();

// Writes OUT/NAME.png for every preview, or only `only`: single frames size_px wide, family
// mosaics 1.5 x size_px wide (2x2 labelled tiles). Throws std::invalid_argument for an unknown name.
int run_preview(const std::string& out, int size_px, uint64_t seed_offset, const std::string& only);

}  // namespace aerolite::synth
