#include "aerolite/synth/look.h"

#include <iterator>
#include <stdexcept>

namespace aerolite::synth {

namespace {

// Names of every enumeration, in enum order (the bit index of a value is its position).
const char* const kFamilyNames[] = {"nest", "marker", "house", "ground", "camera", "geometry"};
const char* const kNestNames[] = {"box", "open", "pad", "hangar"};
const char* const kColorNames[] = {"white", "grey", "yellow", "black"};
const char* const kMarkerNames[] = {"qr", "aruco", "apriltag", "datamatrix", "aztec", "hpad", "rings"};
const char* const kRoofNames[] = {"flat", "gable", "hip"};
const char* const kGroundNames[] = {"mixed", "grass", "dirt", "gravel", "asphalt", "paving", "snow", "water"};
const char* const kKeyNames[] = {"nest", "color", "marker", "roof", "ground"};

// A value added to an enumeration without its name fails the build here.
static_assert(std::size(kFamilyNames) == static_cast<size_t>(Family::kCount));
static_assert(std::size(kNestNames) == static_cast<size_t>(NestDesign::kCount));
static_assert(std::size(kColorNames) == static_cast<size_t>(NestColor::kCount));
static_assert(std::size(kMarkerNames) == static_cast<size_t>(MarkerKind::kCount));
static_assert(std::size(kGroundNames) == static_cast<size_t>(GroundKind::kCount));
static_assert(std::size(kKeyNames) == static_cast<size_t>(LookKey::kCount));

struct KeyInfo {
  const char* const* names;
  int count;
  Family family;
};
const KeyInfo kKeys[] = {
    {kNestNames, static_cast<int>(NestDesign::kCount), Family::Nest},
    {kColorNames, static_cast<int>(NestColor::kCount), Family::Nest},
    {kMarkerNames, static_cast<int>(MarkerKind::kCount), Family::Marker},
    {kRoofNames, 3, Family::House},
    {kGroundNames, static_cast<int>(GroundKind::kCount), Family::Ground},
};

// Group names standing for several values.
struct Alias {
  LookKey key;
  const char* name;
  unsigned mask;
};
const Alias kAliases[] = {{LookKey::Roof, "pitched", 0b110u}};

std::string join(const char* const* names, int n, const char* sep) {
  std::string s;
  for (int i = 0; i < n; ++i) s += (i ? sep : "") + std::string(names[i]);
  return s;
}

int find_name(const char* const* names, int n, const std::string& v) {
  for (int i = 0; i < n; ++i)
    if (v == names[i]) return i;
  return -1;
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  size_t a = 0;
  for (;;) {
    const size_t b = s.find(sep, a);
    out.push_back(s.substr(a, b == std::string::npos ? std::string::npos : b - a));
    if (b == std::string::npos) return out;
    a = b + 1;
  }
}

constexpr int kFamilies = static_cast<int>(Family::kCount);
constexpr unsigned kAllFamilies = (1u << kFamilies) - 1;

}  // namespace

const char* family_name(Family f) { return kFamilyNames[static_cast<int>(f)]; }
const char* nest_design_name(NestDesign d) { return kNestNames[static_cast<int>(d)]; }
const char* nest_color_name(NestColor c) { return kColorNames[static_cast<int>(c)]; }
const char* marker_kind_name(MarkerKind k) { return kMarkerNames[static_cast<int>(k)]; }
const char* ground_kind_name(GroundKind g) { return kGroundNames[static_cast<int>(g)]; }
const char* look_key_name(LookKey k) { return kKeyNames[static_cast<int>(k)]; }
Family look_key_family(LookKey k) { return kKeys[static_cast<int>(k)].family; }
const char* look_value_name(LookKey k, int value) { return kKeys[static_cast<int>(k)].names[value]; }

LookOptions::LookOptions() {
  for (int k = 0; k < static_cast<int>(LookKey::kCount); ++k) allowed[k] = (1u << kKeys[k].count) - 1;
}

int LookOptions::first_allowed(LookKey key) const {
  const unsigned m = allowed[static_cast<int>(key)];
  for (int i = 0; i < 32; ++i)
    if ((m >> i) & 1u) return i;
  return 0;
}

unsigned parse_families(const std::string& option, const std::string& v) {
  const std::string valid = "valid: all, none, " + join(kFamilyNames, kFamilies, ", ") + " (or -NAME to switch one off)";
  if (v == "all") return kAllFamilies;
  if (v == "none") return 0;
  const auto parts = split(v, ',');
  const bool subtract = !parts.empty() && !parts[0].empty() && parts[0][0] == '-';
  unsigned m = subtract ? kAllFamilies : 0;
  for (const std::string& p : parts) {
    const bool minus = !p.empty() && p[0] == '-';
    if (minus != subtract) throw std::invalid_argument(option + ": mix of NAME and -NAME in '" + v + "'; " + valid);
    const int i = find_name(kFamilyNames, kFamilies, minus ? p.substr(1) : p);
    if (i < 0) throw std::invalid_argument(option + ": unknown family '" + p + "'; " + valid);
    if (minus) m &= ~(1u << i);
    else m |= 1u << i;
  }
  return m;
}

std::string look_values_help() {
  std::string s;
  for (int k = 0; k < static_cast<int>(LookKey::kCount); ++k) {
    s += (k ? ", " : "") + std::string(kKeyNames[k]) + "=" + join(kKeys[k].names, kKeys[k].count, "|");
    for (const Alias& a : kAliases)
      if (static_cast<int>(a.key) == k) s += std::string("|") + a.name;
  }
  return s;
}

std::string families_list(unsigned families) {
  std::string s;
  for (int i = 0; i < kFamilies; ++i)
    if ((families >> i) & 1u) s += (s.empty() ? "" : ",") + std::string(kFamilyNames[i]);
  return s.empty() ? "none" : s;
}

LookFilter parse_look_filter(const std::string& option, const std::string& v) {
  const auto eq = v.find('=');
  const int nkeys = static_cast<int>(LookKey::kCount);
  if (eq == std::string::npos)
    throw std::invalid_argument(option + ": expected KEY=VALUE (keys: " + join(kKeyNames, nkeys, ", ") + "), got '" + v + "'");
  LookFilter f;
  f.text = v;
  const int k = find_name(kKeyNames, nkeys, v.substr(0, eq));
  if (k < 0) throw std::invalid_argument(option + ": unknown key '" + v.substr(0, eq) + "'; valid: " + join(kKeyNames, nkeys, ", "));
  f.key = static_cast<LookKey>(k);
  const KeyInfo& info = kKeys[k];
  for (const std::string& name : split(v.substr(eq + 1), '+')) {
    const int i = find_name(info.names, info.count, name);
    unsigned bits = i >= 0 ? 1u << i : 0;
    for (const Alias& a : kAliases)
      if (a.key == f.key && name == a.name) bits = a.mask;
    if (!bits) {
      std::string valid = join(info.names, info.count, ", ");
      for (const Alias& a : kAliases)
        if (a.key == f.key) valid += std::string(", ") + a.name;
      throw std::invalid_argument(option + ": unknown " + kKeyNames[k] + " value '" + name + "'; valid: " + valid);
    }
    f.mask |= bits;
  }
  return f;
}

LookOptions split_look(const LookOptions& base, const std::vector<LookFilter>& holdout,
                       const std::vector<LookFilter>& exclude, bool val_split) {
  LookOptions o = base;
  auto need_family = [&](const LookFilter& f, const char* option) {
    if (!o.on(look_key_family(f.key)))
      throw std::invalid_argument(std::string(option) + " " + f.text + ": needs the '" + family_name(look_key_family(f.key)) +
                                  "' family (see --families)");
  };
  for (const LookFilter& f : exclude) {
    need_family(f, "--exclude");
    o.allowed[static_cast<int>(f.key)] &= ~f.mask;
  }
  for (const LookFilter& f : holdout) {
    need_family(f, "--holdout");
    unsigned& a = o.allowed[static_cast<int>(f.key)];
    a = val_split ? (a & f.mask) : (a & ~f.mask);
  }
  for (int k = 0; k < static_cast<int>(LookKey::kCount); ++k)
    if (!o.allowed[k])
      throw std::invalid_argument(std::string("--holdout/--exclude: no ") + kKeyNames[k] + " value left for the " +
                                  (val_split ? "val" : "train") + " split");
  return o;
}

}  // namespace aerolite::synth
