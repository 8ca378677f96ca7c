#include "aerolite/weights.h"

#include <cmath>
#include <set>

namespace aerolite {

Weights init_weights(const Graph& g, nn::Context& ctx) {
  Weights w;
  const std::vector<ParamSpec> params = g.params();
  for (const ParamSpec& p : params) {
    const auto& s = p.shape;
    switch (p.role) {
      case ParamRole::ConvWeight:
      case ParamRole::LinearWeight: {
        const int64_t fan_in = nn::shape_numel(s) / s[0];
        const double bound = 1.0 / std::sqrt(static_cast<double>(fan_in));
        w[p.name] = ctx.uniform(s, -bound, bound);
        break;
      }
      case ParamRole::ConvBias:
      case ParamRole::LinearBias: {
        // The bias's fan-in is its weight's: find the sibling ".weight".
        const std::string wname = p.name.substr(0, p.name.size() - 4) + "weight";
        int64_t fan_in = 1;
        for (const ParamSpec& q : params)
          if (q.name == wname) fan_in = nn::shape_numel(q.shape) / q.shape[0];
        const double bound = 1.0 / std::sqrt(static_cast<double>(fan_in));
        w[p.name] = ctx.uniform(s, -bound, bound);
        break;
      }
      case ParamRole::BnWeight: w[p.name] = nn::Tensor::full(s, 1.0); break;
      case ParamRole::BnBias: w[p.name] = nn::Tensor::zeros(s); break;
      case ParamRole::RunningMean: w[p.name] = nn::Tensor::zeros(s); break;
      case ParamRole::RunningVar: w[p.name] = nn::Tensor::full(s, 1.0); break;
    }
  }
  // (drawn above all the same, so the random stream does not depend on which params start at zero)
  for (const ParamSpec& p : params)
    if (p.zero_init) w[p.name].zero();
  const int nc = g.config.nc, no = 5 + nc;
  for (int i = 0; i < 3; ++i) {
    auto it = w.find("detect." + std::to_string(i) + ".bias");
    if (it == w.end()) continue;  // a graph without the detection heads (tests of single blocks)
    float* b = it->second.data<float>();
    const double stride = static_cast<double>(kStrides[i]);
    for (int a = 0; a < 3; ++a) {
      b[a * no + 4] += static_cast<float>(std::log(8.0 / std::pow(640.0 / stride, 2)));
      for (int c = 0; c < nc; ++c) b[a * no + 5 + c] += static_cast<float>(std::log(0.6 / (nc - 0.99999)));
    }
  }
  return w;
}

void check_weights(const Graph& g, const Weights& w, const std::string& source, bool allow_extra,
                   const std::set<std::string>& may_be_absent) {
  std::set<std::string> needed;
  for (const ParamSpec& p : g.params()) {
    needed.insert(p.name);
    auto it = w.find(p.name);
    if (it == w.end() && may_be_absent.count(p.name)) continue;
    if (it == w.end())
      throw nn::Error(source + ": tensor \"" + p.name + "\" is missing (model " + g.config.variant_tag() + ")");
    if (it->second.shape() != p.shape)
      throw nn::Error(source + ": tensor \"" + p.name + "\" has shape " + nn::shape_str(it->second.shape()) +
                      ", the model expects " + nn::shape_str(p.shape));
  }
  if (!allow_extra)
    for (const auto& [name, t] : w)
      if (!needed.count(name))
        throw nn::Error(source + ": tensor \"" + name + "\" is not part of the model " + g.config.variant_tag() +
                        " (wrong config for these weights?)");
}

Weights load_weights(const Graph& g, const std::string& path, bool allow_extra) {
  nn::TensorFile f = nn::load_safetensors(path);
  Weights all;
  for (auto& [name, t] : f.tensors) all[name] = t;
  check_weights(g, all, path, allow_extra);
  Weights w;
  for (const ParamSpec& p : g.params()) w[p.name] = all.at(p.name).to(nn::DType::F32).contiguous();
  return w;
}

void save_weights(const std::string& path, const Graph& g, const Weights& w, nn::StoreType store) {
  check_weights(g, w, path);
  nn::save_safetensors(path, w, {{"config", g.config.to_json_text()}, {"format", "aerolite-weights-1"}}, store);
}

}  // namespace aerolite
