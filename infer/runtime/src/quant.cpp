#include "aerolite/quant.h"

#include <cmath>

#include "aerolite/program.h"

namespace aerolite {

namespace {
constexpr const char* kPrefix = "quant.";

std::string param_name(const Program& prog, int param) { return prog.params[static_cast<size_t>(param)].name; }

// a quantized tensor of the file, named in errors with the file
const nn::Tensor& quant_tensor(const nn::TensorFile& f, const std::string& name, const nn::Shape& shape) {
  if (!f.has(name)) throw nn::Error(f.path + ": int8 model: tensor \"" + name + "\" is missing");
  return f.get(name, shape);
}
}  // namespace

std::set<std::string> quantized_params(const Graph& g, const QuantTable& table) {
  const Program prog = lower(g);
  std::set<std::string> out, found;
  std::vector<char> quantized(prog.prims.size(), 0);
  for (size_t i = 0; i < prog.prims.size(); ++i) {
    const Prim& p = prog.prims[i];
    if ((p.kind == PrimKind::Conv || p.kind == PrimKind::DeformConv) && table.count(param_name(prog, p.params[0]))) {
      quantized[i] = 1;
      found.insert(param_name(prog, p.params[0]));
      for (int q : p.params) out.insert(param_name(prog, q));
    } else if (p.kind == PrimKind::BatchNorm && quantized[static_cast<size_t>(p.inputs[0])]) {
      for (int q : p.params) out.insert(param_name(prog, q));
    }
  }
  for (const auto& [name, qc] : table)
    if (!found.count(name))
      throw nn::Error("int8 model: \"" + name + "\" is not the weight of a conv of the model " + g.config.variant_tag());
  return out;
}

void save_int8_model(const std::string& path, const Graph& g, const Weights& w, const QuantTable& table,
                     const std::string& summary, nn::StoreType float_store) {
  const std::set<std::string> replaced = quantized_params(g, table);
  check_weights(g, w, path);
  std::map<std::string, nn::Tensor> out;
  std::map<std::string, nn::StoreType> store;
  for (const auto& [name, t] : w)
    if (!replaced.count(name)) out[name] = t;
  for (const auto& [name, qc] : table) {
    const std::string base = kPrefix + name;
    out[base] = qc.q;
    store[base] = nn::StoreType::I8;
    out[base + ".scale"] = qc.scale, store[base + ".scale"] = nn::StoreType::F32;
    out[base + ".bias"] = qc.bias, store[base + ".bias"] = nn::StoreType::F32;
    out[base + ".input"] =
        nn::Tensor::from_data({2}, std::vector<float>{qc.input.scale, static_cast<float>(qc.input.zero)});
    store[base + ".input"] = nn::StoreType::F32;
  }
  nn::save_safetensors(path, out,
                       {{"config", g.config.to_json_text()}, {"format", kInt8Format}, {"quantization", summary}},
                       float_store, store);
}

QuantTable read_quant_table(const nn::TensorFile& f) {
  const auto fmt = f.metadata.find("format");
  if (fmt == f.metadata.end() || fmt->second != kInt8Format)
    throw nn::Error(f.path + ": not an int8 model (metadata \"format\" is not \"" + kInt8Format + "\")");
  QuantTable table;
  const std::string prefix = kPrefix;
  for (const auto& [name, t] : f.tensors) {
    if (name.compare(0, prefix.size(), prefix) != 0) continue;
    const std::string wname = name.substr(prefix.size());
    if (wname.size() < 6 || wname.compare(wname.size() - 6, 6, "weight") != 0) continue;  // .scale, .bias, .input
    NN_CHECK(t.dim() == 4, f.path + ": int8 model: tensor \"" + name + "\" must be (OC,C,k,k), got " + t.str());
    const int64_t oc = t.size(0);
    QuantConv qc;
    qc.q = t;
    qc.scale = quant_tensor(f, name + ".scale", {oc});
    qc.bias = quant_tensor(f, name + ".bias", {oc});
    const std::vector<double> in = quant_tensor(f, name + ".input", {2}).to_vector();
    NN_CHECK(in[0] > 0 && std::isfinite(in[0]) && in[1] >= 0 && in[1] <= 255 && in[1] == std::nearbyint(in[1]),
             f.path + ": int8 model: tensor \"" + name + ".input\" must be [scale > 0, zero point in 0..255], got [" +
                 std::to_string(in[0]) + ", " + std::to_string(in[1]) + "]");
    qc.input.scale = static_cast<float>(in[0]);
    qc.input.zero = static_cast<int32_t>(in[1]);
    table[wname] = std::move(qc);
  }
  if (table.empty()) throw nn::Error(f.path + ": int8 model without quantized convs (no \"quant.*weight\" tensors)");
  return table;
}

ModelFile load_model_file(const std::string& path, const std::string& config_path) {
  nn::TensorFile f = nn::load_safetensors(path);
  ModelFile m;
  if (!config_path.empty()) {
    m.cfg = ModelConfig::load(config_path);
  } else if (f.metadata.count("config")) {
    m.cfg = ModelConfig::from_json_text(f.metadata.at("config"), path + " (metadata \"config\")");
  } else {
    throw nn::Error(path + ": no model config in the file's metadata; pass --config");
  }
  m.graph = build_graph(m.cfg);
  const auto fmt = f.metadata.find("format");
  const bool int8 = fmt != f.metadata.end() && fmt->second == kInt8Format;
  std::set<std::string> replaced;
  if (int8) {
    auto table = std::make_shared<QuantTable>(read_quant_table(f));
    replaced = quantized_params(m.graph, *table);
    m.quant = table;
    m.quant_summary = f.metadata.count("quantization") ? f.metadata.at("quantization") : "";
  }
  for (auto& [name, t] : f.tensors)
    if (name.compare(0, 6, kPrefix) != 0) m.weights[name] = t;
  check_weights(m.graph, m.weights, path, /*allow_extra=*/false, replaced);
  return m;
}

}  // namespace aerolite
