#include "aerolite/train/train_config.h"

#include <nlohmann/json.hpp>

#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <sstream>

namespace aerolite {

using nlohmann::json;

namespace {
// One table of keys binds JSON, overrides and output: key -> (reader, writer).
struct Field {
  std::function<void(TrainConfig&, const json&, const std::string&)> read;
  std::function<json(const TrainConfig&)> write;
  bool text = false;  // a string: an override's value is the text itself (precision=bf16), not JSON
};

template <class T>
Field field(T TrainConfig::*m) {
  return {[m](TrainConfig& c, const json& v, const std::string& where) {
            if constexpr (std::is_same_v<T, bool>) {
              if (!v.is_boolean()) throw nn::Error(where + ": must be true or false, got " + v.dump());
            } else if constexpr (std::is_same_v<T, std::string>) {
              if (!v.is_string()) throw nn::Error(where + ": must be a string, got " + v.dump());
            } else if constexpr (std::is_integral_v<T>) {
              if (!v.is_number_integer()) throw nn::Error(where + ": must be an integer, got " + v.dump());
              // get<T>() would wrap a value out of T's range silently (4294967297 epochs read as 1)
              using L = std::numeric_limits<T>;
              const bool fits = v.is_number_unsigned()
                                    ? v.get<uint64_t>() <= static_cast<uint64_t>(L::max())
                                    : (L::is_signed ? v.get<int64_t>() >= static_cast<int64_t>(L::min()) &&
                                                          v.get<int64_t>() <= static_cast<int64_t>(L::max())
                                                    : v.get<int64_t>() >= 0);
              if (!fits) throw nn::Error(where + ": must be an integer in " + std::to_string(L::min()) + ".." +
                                         std::to_string(L::max()) + ", got " + v.dump());
            } else {
              if (!v.is_number()) throw nn::Error(where + ": must be a number, got " + v.dump());
            }
            c.*m = v.get<T>();
          },
          [m](const TrainConfig& c) { return json(c.*m); }, std::is_same_v<T, std::string>};
}

const std::map<std::string, Field>& fields() {
  static const std::map<std::string, Field> f = {
      {"epochs", field(&TrainConfig::epochs)}, {"batch", field(&TrainConfig::batch)},
      {"imgsz", field(&TrainConfig::imgsz)}, {"crop", field(&TrainConfig::crop)}, {"workers", field(&TrainConfig::workers)},
      {"threads", field(&TrainConfig::threads)}, {"seed", field(&TrainConfig::seed)},
      {"lr0", field(&TrainConfig::lr0)}, {"lrf", field(&TrainConfig::lrf)},
      {"momentum", field(&TrainConfig::momentum)}, {"beta2", field(&TrainConfig::beta2)},
      {"weight_decay", field(&TrainConfig::weight_decay)}, {"warmup_epochs", field(&TrainConfig::warmup_epochs)},
      {"warmup_momentum", field(&TrainConfig::warmup_momentum)}, {"warmup_bias_lr", field(&TrainConfig::warmup_bias_lr)},
      {"nbs", field(&TrainConfig::nbs)}, {"cos_lr", field(&TrainConfig::cos_lr)},
      {"sync_bn", field(&TrainConfig::sync_bn)}, {"replicas", field(&TrainConfig::replicas)}, {"bucket_mb", field(&TrainConfig::bucket_mb)},
      {"precision", field(&TrainConfig::precision)},
      {"ema_decay", field(&TrainConfig::ema_decay)}, {"ema_tau", field(&TrainConfig::ema_tau)},
      {"box", field(&TrainConfig::box)}, {"obj", field(&TrainConfig::obj)}, {"cls", field(&TrainConfig::cls)},
      {"anchor_t", field(&TrainConfig::anchor_t)}, {"fl_gamma", field(&TrainConfig::fl_gamma)},
      {"fl_alpha", field(&TrainConfig::fl_alpha)},
      {"lambda_seg", field(&TrainConfig::lambda_seg)}, {"hsv_h", field(&TrainConfig::hsv_h)},
      {"hsv_s", field(&TrainConfig::hsv_s)}, {"hsv_v", field(&TrainConfig::hsv_v)},
      {"degrees", field(&TrainConfig::degrees)}, {"translate", field(&TrainConfig::translate)},
      {"scale", field(&TrainConfig::scale)}, {"flipud", field(&TrainConfig::flipud)},
      {"fliplr", field(&TrainConfig::fliplr)}, {"mosaic", field(&TrainConfig::mosaic)},
      {"mixup", field(&TrainConfig::mixup)}, {"randconv", field(&TrainConfig::randconv)}, {"val_conf", field(&TrainConfig::val_conf)},
      {"val_iou", field(&TrainConfig::val_iou)}, {"val_every", field(&TrainConfig::val_every)},
      {"val_images", field(&TrainConfig::val_images)}, {"plot_images", field(&TrainConfig::plot_images)},
  };
  return f;
}

std::string known_keys() {
  std::string s;
  for (auto& [k, f] : fields()) s += (s.empty() ? "" : ", ") + k;
  return s;
}

void validate(const TrainConfig& c, const std::string& src) {
  auto bad = [&](const char* key, const std::string& what) { throw nn::Error(src + ": key \"" + key + "\": " + what); };
  if (c.epochs < 1) bad("epochs", "must be at least 1");
  if (c.batch < 1) bad("batch", "must be at least 1");
  if (c.imgsz < 32 || c.imgsz % 32) bad("imgsz", "must be a positive multiple of 32, got " + std::to_string(c.imgsz));
  if (c.crop < 0) bad("crop", "must be 0 (center crop to imgsz) or a positive crop side, got " + std::to_string(c.crop));
  if (c.workers < 1) bad("workers", "must be at least 1");
  if (c.threads < 1) bad("threads", "must be at least 1");
  if (c.replicas < 1) bad("replicas", "must be at least 1");
  if (!(c.lr0 > 0)) bad("lr0", "must be positive");
  if (!(c.lrf > 0 && c.lrf <= 1)) bad("lrf", "must be in (0, 1]");
  if (c.nbs < 1) bad("nbs", "must be at least 1");
  if (c.val_every < 1) bad("val_every", "must be at least 1");
  if (!(c.bucket_mb > 0)) bad("bucket_mb", "must be positive");
  if (c.precision != "fp32" && c.precision != "bf16") bad("precision", "must be \"fp32\" or \"bf16\", got \"" + c.precision + "\"");
  if (!(c.fl_gamma >= 0)) bad("fl_gamma", "must be >= 0");
  if (!(c.fl_alpha > 0 && c.fl_alpha < 1)) bad("fl_alpha", "must be in (0, 1)");
  if (!(c.randconv >= 0 && c.randconv <= 1)) bad("randconv", "must be a share in [0, 1]");
}
}  // namespace

LossConfig TrainConfig::loss_config() const {
  LossConfig l;
  l.box = box, l.obj = obj, l.cls = cls, l.anchor_t = anchor_t, l.fl_gamma = fl_gamma, l.fl_alpha = fl_alpha,
  l.lambda_seg = lambda_seg;
  return l;
}

void TrainConfig::check_combination(const std::string& src) const {
  auto bad = [&](const std::string& what) { throw nn::Error(src + ": key \"replicas\": " + what); };
  if (threads % replicas)
    bad("threads (" + std::to_string(threads) + ") must be a multiple of replicas (" + std::to_string(replicas) +
        "): each replica runs threads / replicas threads");
  if (batch % replicas)
    bad("batch (" + std::to_string(batch) + ") must be a multiple of replicas (" + std::to_string(replicas) +
        "): each replica takes batch / replicas images");
}

TrainConfig TrainConfig::from_json_text(const std::string& text, const std::string& src) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {  // parse_error, and out_of_range for a number too large for a double (1e309)
    throw nn::Error(src + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) throw nn::Error(src + ": the training config must be a JSON object");
  TrainConfig c;
  for (auto it = j.begin(); it != j.end(); ++it) {
    auto f = fields().find(it.key());
    if (f == fields().end()) throw nn::Error(src + ": unknown key \"" + it.key() + "\" (known: " + known_keys() + ")");
    f->second.read(c, it.value(), src + ": key \"" + it.key() + "\"");
  }
  validate(c, src);
  return c;
}

TrainConfig TrainConfig::load(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw nn::Error("cannot open training config " + path);
  std::stringstream ss;
  ss << in.rdbuf();
  return from_json_text(ss.str(), path);
}

std::string TrainConfig::to_json_text() const {
  json j = json::object();
  for (auto& [k, f] : fields()) j[k] = f.write(*this);
  return j.dump(2);
}

void TrainConfig::set(const std::string& a) {
  const size_t eq = a.find('=');
  if (eq == std::string::npos || eq == 0) throw nn::Error("override \"" + a + "\": expected key=value");
  const std::string key = a.substr(0, eq), val = a.substr(eq + 1);
  auto f = fields().find(key);
  if (f == fields().end()) throw nn::Error("override \"" + a + "\": unknown key \"" + key + "\" (known: " + known_keys() + ")");
  json v;
  try {
    v = f->second.text ? json(val) : json::parse(val);
  } catch (const json::exception&) {  // parse_error, or out_of_range (1e309)
    throw nn::Error("override \"" + a + "\": cannot parse value \"" + val + "\"");
  }
  f->second.read(*this, v, "override \"" + a + "\"");
  validate(*this, "override \"" + a + "\"");
}

}  // namespace aerolite
