// Appearance families (domain randomization, issue 17): which parts of the look are randomized
// per image / per landing, and which values of the discrete ones may be drawn (held-out-family
// protocol: `--holdout roof=pitched` keeps pitched roofs out of the train split and puts only them
// in the val split).
//
// A family that is switched off renders its one original look (white closed box, QR code of
// 68-86 % of the lid width, the scene type's roof and ground mix, the original camera and
// geometry ranges), so `--families none` draws from the distribution of the simulator before
// issue 17 (not the same images: the random draws come in another order).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace aerolite::synth {

enum class Family : int { Nest = 0, Marker, House, Ground, Camera, Geometry, kCount };

// Discrete values that can be held out. Each key's values are bits of a mask.
enum class NestDesign : int { Box = 0, Open, Pad, Hangar, kCount };
enum class NestColor : int { White = 0, Grey, Yellow, Black, kCount };
enum class MarkerKind : int { Qr = 0, Aruco, AprilTag, DataMatrix, Aztec, HPad, Rings, kCount };
// Roof values are the RoofType order (flat, gable, hip).
enum class GroundKind : int { Mixed = 0, Grass, Dirt, Gravel, Asphalt, Paving, Snow, Water, kCount };

enum class LookKey : int { Nest = 0, Color, Marker, Roof, Ground, kCount };

const char* family_name(Family f);
const char* nest_design_name(NestDesign d);
const char* nest_color_name(NestColor c);
const char* marker_kind_name(MarkerKind k);
const char* ground_kind_name(GroundKind g);
const char* look_key_name(LookKey k);
// Name of value `value` of `key` (roof: RoofType order flat, gable, hip).
const char* look_value_name(LookKey k, int value);
// The family a key belongs to (a held-out value needs its family on).
Family look_key_family(LookKey k);

struct LookOptions {
  unsigned families = (1u << static_cast<int>(Family::kCount)) - 1;  // bit per Family, all on
  unsigned allowed[static_cast<int>(LookKey::kCount)];                // bit per value, all allowed
  LookOptions();
  bool on(Family f) const { return (families >> static_cast<int>(f)) & 1u; }
  bool allows(LookKey k, int value) const { return (allowed[static_cast<int>(k)] >> value) & 1u; }
  // Draws one of the allowed values of `key` with the given weights (one per value; a weight of 0
  // never draws it). Falls back to the first allowed value when all allowed weights are 0.
  template <class R>
  int pick(LookKey key, const std::vector<double>& w, R& rng) const {
    std::vector<double> m(w);
    bool any = false;
    for (size_t i = 0; i < m.size(); ++i) {
      if (!allows(key, static_cast<int>(i))) m[i] = 0;
      any = any || m[i] > 0;
    }
    if (!any) return first_allowed(key);
    return rng.weighted(m);
  }
  int first_allowed(LookKey key) const;
};

// "--families nest,marker" / "all" / "none" (or "-camera,-geometry": all but these). Throws
// std::invalid_argument naming the option and listing the valid names.
unsigned parse_families(const std::string& option, const std::string& v);
std::string families_list(unsigned families);  // "nest,marker,..." (or "none")

// KEY=VALUE[+VALUE...], e.g. roof=pitched, nest=hangar, marker=aruco+apriltag, ground=snow.
struct LookFilter {
  LookKey key = LookKey::Nest;
  unsigned mask = 0;
  std::string text;  // as given
};
LookFilter parse_look_filter(const std::string& option, const std::string& v);
// Every key with its values and group names, from the name tables: "nest=box|open|..., marker=qr|...".
std::string look_values_help();

// Split-specific looks. `holdout`: train never draws it, val draws only it. `exclude`: neither
// split draws it. Throws std::invalid_argument when a filter's family is off or a split would
// have no value left.
LookOptions split_look(const LookOptions& base, const std::vector<LookFilter>& holdout,
                       const std::vector<LookFilter>& exclude, bool val_split);

}  // namespace aerolite::synth
