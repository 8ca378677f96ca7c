#include "aerolite/landing_truth.h"

#include <cmath>
#include <fstream>
#include <iterator>

#include <nlohmann/json.hpp>

#include "nn/tensor.h"

namespace aerolite {

namespace {

using json = nlohmann::json;

[[noreturn]] void fail(const std::string& where, const std::string& what) { throw nn::Error(where + ": " + what); }

const json& member(const json& obj, const char* key, const std::string& where) {
  auto it = obj.find(key);
  if (it == obj.end()) fail(where, "no \"" + std::string(key) + "\"");
  return *it;
}

double finite_number(const json& v, const std::string& where) {
  if (!v.is_number()) fail(where, "must be a number, got " + v.dump());
  const double d = v.get<double>();
  if (!std::isfinite(d)) fail(where, "must be finite, got " + v.dump());
  return d;
}

int positive_int(const json& v, const std::string& where) {
  if (!v.is_number_integer() || v.get<int64_t>() <= 0 || v.get<int64_t>() > 1000000)
    fail(where, "must be an integer in 1..1000000, got " + v.dump());
  return static_cast<int>(v.get<int64_t>());
}

bool boolean(const json& v, const std::string& where) {
  if (!v.is_boolean()) fail(where, "must be true or false, got " + v.dump());
  return v.get<bool>();
}

GtInstance parse_instance(const json& in, const std::vector<std::string>& names, const std::string& where) {
  if (!in.is_object()) fail(where, "must be a JSON object");
  GtInstance g;
  const json& c = member(in, "class", where);
  if (!c.is_string()) fail(where + " \"class\"", "must be a string, got " + c.dump());
  g.cls = -1;
  for (size_t k = 0; k < names.size(); ++k)
    if (names[k] == c.get<std::string>()) g.cls = static_cast<int>(k);
  if (g.cls < 0) fail(where + " \"class\"", "unknown class " + c.dump());
  const json& b = member(in, "bbox", where);
  if (!b.is_array() || b.size() != 4) fail(where + " \"bbox\"", "must be [x, y, w, h], got " + b.dump());
  double v[4];
  for (int k = 0; k < 4; ++k) v[k] = finite_number(b[k], where + " \"bbox\"");
  if (v[2] < 0 || v[3] < 0) fail(where + " \"bbox\"", "negative width or height " + b.dump());
  g.box[0] = static_cast<float>(v[0]), g.box[1] = static_cast<float>(v[1]);
  g.box[2] = static_cast<float>(v[0] + v[2]), g.box[3] = static_cast<float>(v[1] + v[3]);
  auto pit = in.find("polygon");
  if (pit != in.end() && !pit->is_null()) {
    const std::string pw = where + " \"polygon\"";
    if (!pit->is_array()) fail(pw, "must be an array of numbers or of [x, y] points");
    std::vector<float> poly;
    for (const auto& p : *pit) {
      if (p.is_array()) {
        if (p.size() != 2) fail(pw, "a point must be [x, y], got " + p.dump());
        poly.push_back(static_cast<float>(finite_number(p[0], pw)));
        poly.push_back(static_cast<float>(finite_number(p[1], pw)));
      } else {
        poly.push_back(static_cast<float>(finite_number(p, pw)));
      }
    }
    if (poly.size() % 2) fail(pw, "has an odd number of coordinates (" + std::to_string(poly.size()) + ")");
    if (!poly.empty()) g.polygons.push_back(std::move(poly));
  }
  return g;
}

}  // namespace

LandingTruth parse_landing_truth(const std::string& text, const std::string& source,
                                 const std::vector<std::string>& class_names) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    fail(source, std::string("not valid JSON: ") + e.what());
  }
  if (!j.is_object()) fail(source, "the landing ground truth must be a JSON object");
  LandingTruth lt;
  lt.width = positive_int(member(j, "width", source), source + ": key \"width\"");
  lt.height = positive_int(member(j, "height", source), source + ": key \"height\"");
  auto fit = j.find("fps");
  if (fit != j.end()) {
    lt.fps = finite_number(*fit, source + ": key \"fps\"");
    if (!(lt.fps > 0)) fail(source + ": key \"fps\"", "must be > 0, got " + fit->dump());
  }
  auto dit = j.find("deviating");
  if (dit != j.end() && boolean(*dit, source + ": key \"deviating\""))
    lt.deviation_time = finite_number(member(j, "deviation_time", source), source + ": key \"deviation_time\"");
  const json& frames = member(j, "frames", source);
  if (!frames.is_array()) fail(source + ": key \"frames\"", "must be an array");
  lt.frames.reserve(frames.size());
  for (size_t fi = 0; fi < frames.size(); ++fi) {
    const json& f = frames[fi];
    const std::string where = source + " frame " + std::to_string(fi);
    if (!f.is_object()) fail(where, "must be a JSON object");
    LandingTruthFrame fr;
    fr.t = finite_number(member(f, "t", where), where + " \"t\"");
    const json& st = member(f, "stage", where);
    const std::string s = st.is_string() ? st.get<std::string>() : "";
    if (!(s.size() == 2 && s[0] == 'P' && s[1] >= '1' && s[1] <= '5'))
      fail(where + " \"stage\"", st.dump() + " is not \"P1\"..\"P5\"");
    fr.stage = s[1] - '0';
    fr.deviating = boolean(member(f, "deviating", where), where + " \"deviating\"");
    const json& ins = member(f, "instances", where);
    if (!ins.is_array()) fail(where + " \"instances\"", "must be an array");
    for (size_t k = 0; k < ins.size(); ++k)
      fr.instances.push_back(parse_instance(ins[k], class_names, where + " instance " + std::to_string(k)));
    lt.frames.push_back(std::move(fr));
  }
  return lt;
}

LandingTruth load_landing_truth(const std::string& path, const std::vector<std::string>& class_names) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw nn::Error(path + ": cannot open");
  const std::string text((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  return parse_landing_truth(text, path, class_names);
}

}  // namespace aerolite
