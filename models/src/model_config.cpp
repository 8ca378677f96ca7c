#include "aerolite/model_config.h"

#include <nlohmann/json.hpp>

#include <climits>
#include <cmath>
#include <fstream>
#include <set>
#include <sstream>

#include "nn/tensor.h"

namespace aerolite {

using nlohmann::json;

std::array<int64_t, 5> ModelConfig::channels() const {
  const int64_t base[5] = {64, 128, 256, 512, 1024};
  std::array<int64_t, 5> c{};
  for (int i = 0; i < 5; ++i) c[i] = static_cast<int64_t>(std::ceil(base[i] * width_multiple / 8.0)) * 8;
  return c;
}

std::array<int64_t, 4> ModelConfig::repeats() const {
  const double base[4] = {3, 6, 9, 3};
  std::array<int64_t, 4> n{};
  // Python's round() (half to even) as YOLOv5 uses it.
  for (int i = 0; i < 4; ++i) n[i] = std::max<int64_t>(static_cast<int64_t>(std::nearbyint(base[i] * depth_multiple)), 1);
  return n;
}

namespace {
constexpr int kMaxClasses = 10000;
[[noreturn]] void fail(const std::string& source, const std::string& key, const std::string& what) {
  throw nn::Error(source + ": key \"" + key + "\": " + what);
}
bool get_bool(const json& j, const char* key, const std::string& src) {
  if (!j[key].is_boolean()) fail(src, key, "must be true or false, got " + j[key].dump());
  return j[key].get<bool>();
}
double get_number(const json& j, const char* key, const std::string& src) {
  if (!j[key].is_number()) fail(src, key, "must be a number, got " + j[key].dump());
  return j[key].get<double>();
}
int get_int(const json& j, const char* key, const std::string& src) {
  if (!j[key].is_number_integer()) fail(src, key, "must be an integer, got " + j[key].dump());
  // get<int>() would wrap a larger value silently (4294967299 read as 3)
  const bool fits = j[key].is_number_unsigned() ? j[key].get<uint64_t>() <= static_cast<uint64_t>(INT_MAX)
                                                : j[key].get<int64_t>() >= INT_MIN && j[key].get<int64_t>() <= INT_MAX;
  if (!fits) fail(src, key, "must be an integer that fits in 32 bits, got " + j[key].dump());
  return j[key].get<int>();
}
}  // namespace

ModelConfig ModelConfig::from_json_text(const std::string& text, const std::string& src) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {  // parse_error, and out_of_range for a number too large for a double (1e309)
    throw nn::Error(src + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) throw nn::Error(src + ": the model config must be a JSON object");
  static const std::set<std::string> known = {"name", "nc", "names", "width_multiple", "depth_multiple", "anchors",
                                              "imgsz", "sca", "ca", "seg", "dcn", "modulated"};
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!known.count(it.key()))
      fail(src, it.key(), "unknown key (known: name, nc, names, width_multiple, depth_multiple, anchors, imgsz, "
                          "sca, ca, seg, dcn, modulated)");
  ModelConfig c;
  if (j.contains("name")) {
    if (!j["name"].is_string()) fail(src, "name", "must be a string");
    c.name = j["name"];
  }
  if (j.contains("nc")) c.nc = get_int(j, "nc", src);
  // An upper bound too: the names (and the head's 3 * (5 + nc) channels) are made from nc before anything else is
  // checked, so "nc": 399999999 (found by fuzzing) took gigabytes.
  if (c.nc < 1 || c.nc > kMaxClasses)
    fail(src, "nc", "must be in 1.." + std::to_string(kMaxClasses) + ", got " + std::to_string(c.nc));
  if (j.contains("names")) {
    if (!j["names"].is_array()) fail(src, "names", "must be an array of strings");
    c.names.clear();
    for (auto& n : j["names"]) {
      if (!n.is_string()) fail(src, "names", "must be an array of strings, has " + n.dump());
      c.names.push_back(n);
    }
  } else if (c.nc != 3) {
    c.names.clear();
    for (int i = 0; i < c.nc; ++i) c.names.push_back("class" + std::to_string(i));
  }
  if (static_cast<int>(c.names.size()) != c.nc)
    fail(src, "names", "has " + std::to_string(c.names.size()) + " names for nc = " + std::to_string(c.nc));
  if (j.contains("width_multiple")) c.width_multiple = get_number(j, "width_multiple", src);
  if (!(c.width_multiple > 0 && c.width_multiple <= 4))
    fail(src, "width_multiple", "must be in (0, 4], got " + std::to_string(c.width_multiple));
  if (j.contains("depth_multiple")) c.depth_multiple = get_number(j, "depth_multiple", src);
  if (!(c.depth_multiple > 0 && c.depth_multiple <= 4))
    fail(src, "depth_multiple", "must be in (0, 4], got " + std::to_string(c.depth_multiple));
  if (j.contains("anchors")) {
    const json& a = j["anchors"];
    if (!a.is_array() || a.size() != 3)
      fail(src, "anchors", "must be 3 levels (P3, P4, P5) of 3 (w, h) pairs: [[w,h,w,h,w,h], ...]");
    for (int l = 0; l < 3; ++l) {
      if (!a[l].is_array() || a[l].size() != 6)
        fail(src, "anchors", "level " + std::to_string(l) + " must have 6 numbers (3 w,h pairs), got " + a[l].dump());
      for (int k = 0; k < 6; ++k) {
        if (!a[l][k].is_number() || a[l][k].get<double>() <= 0)
          fail(src, "anchors", "level " + std::to_string(l) + " has a non-positive or non-numeric value " + a[l][k].dump());
        c.anchors[l][k] = a[l][k];
      }
    }
  }
  if (j.contains("imgsz")) c.imgsz = get_int(j, "imgsz", src);
  if (c.imgsz < 32 || c.imgsz % 32 != 0)
    fail(src, "imgsz", "must be a positive multiple of 32 (the network's largest stride), got " + std::to_string(c.imgsz));
  if (j.contains("sca")) c.sca = get_bool(j, "sca", src);
  if (j.contains("ca")) c.ca = get_bool(j, "ca", src);
  if (j.contains("seg")) c.seg = get_bool(j, "seg", src);
  if (j.contains("dcn")) c.dcn = get_bool(j, "dcn", src);
  if (j.contains("modulated")) c.modulated = get_bool(j, "modulated", src);
  // The seg head narrows P3's channels by 8; it needs at least 8 of them.
  if (c.seg && c.channels()[2] < 8) fail(src, "width_multiple", "too small for the segmentation head");
  return c;
}

ModelConfig ModelConfig::load(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw nn::Error("cannot open model config " + path);
  std::stringstream ss;
  ss << in.rdbuf();
  return from_json_text(ss.str(), path);
}

std::string ModelConfig::to_json_text() const {
  json j;
  j["name"] = name;
  j["nc"] = nc;
  j["names"] = names;
  j["width_multiple"] = width_multiple;
  j["depth_multiple"] = depth_multiple;
  j["anchors"] = json::array();
  for (auto& l : anchors) j["anchors"].push_back(std::vector<double>(l.begin(), l.end()));
  j["imgsz"] = imgsz;
  j["sca"] = sca;
  j["ca"] = ca;
  j["seg"] = seg;
  j["dcn"] = dcn;
  j["modulated"] = modulated;
  return j.dump(2);
}

std::string ModelConfig::variant_tag() const {
  std::ostringstream o;
  o << "sca" << sca << "_ca" << ca << "_seg" << seg << "_dcn" << dcn << "_mod" << modulated;
  return o.str();
}

}  // namespace aerolite
