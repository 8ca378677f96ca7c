#include "aerolite/onnx_export.h"

#include <cstring>
#include <map>
#include <set>
#include <type_traits>

#include <nlohmann/json.hpp>
#include <onnx/checker.h>
#include <onnx/defs/schema.h>
#include <onnx/onnx_pb.h>

#include "aerolite/program.h"
#include "aerolite/version.h"

namespace aerolite {

namespace {

namespace ox = ONNX_NAMESPACE;

// The ONNX graph being written: nodes, initializers and fresh names.
class OnnxGraph {
 public:
  explicit OnnxGraph(ox::GraphProto* g) : g_(g) {}

  ox::NodeProto* node(const std::string& op, const std::vector<std::string>& in, const std::vector<std::string>& out,
                      const std::string& name) {
    ox::NodeProto* n = g_->add_node();
    n->set_op_type(op);
    n->set_name(name);
    for (const auto& s : in) n->add_input(s);
    for (const auto& s : out) n->add_output(s);
    return n;
  }
  static void ints(ox::NodeProto* n, const std::string& name, const std::vector<int64_t>& v) {
    ox::AttributeProto* a = n->add_attribute();
    a->set_name(name);
    a->set_type(ox::AttributeProto::INTS);
    for (int64_t x : v) a->add_ints(x);
  }
  static void integer(ox::NodeProto* n, const std::string& name, int64_t v) {
    ox::AttributeProto* a = n->add_attribute();
    a->set_name(name);
    a->set_type(ox::AttributeProto::INT);
    a->set_i(v);
  }
  static void real(ox::NodeProto* n, const std::string& name, float v) {
    ox::AttributeProto* a = n->add_attribute();
    a->set_name(name);
    a->set_type(ox::AttributeProto::FLOAT);
    a->set_f(v);
  }
  static void text(ox::NodeProto* n, const std::string& name, const std::string& v) {
    ox::AttributeProto* a = n->add_attribute();
    a->set_name(name);
    a->set_type(ox::AttributeProto::STRING);
    a->set_s(v);
  }
  // A weight, once, under its own name (float32, little-endian raw data).
  const std::string& weight(const std::string& name, const nn::Tensor& t) {
    if (!weights_.insert(name).second) return name;
    const nn::Tensor c = t.to(nn::DType::F32).contiguous();
    raw(name, ox::TensorProto::FLOAT, c.shape(), c.data<float>(), static_cast<size_t>(c.numel()) * sizeof(float));
    return name;
  }
  // Integer values (held as float, as nn::Tensor holds the int8 weights) as an INT8 or UINT8 tensor;
  // shape {} for a scalar.
  const std::string& bytes(const std::string& name, ox::TensorProto::DataType type, const nn::Shape& shape,
                           const std::vector<double>& v) {
    std::string b(v.size(), '\0');
    for (size_t i = 0; i < v.size(); ++i)
      b[i] = static_cast<char>(type == ox::TensorProto::INT8 ? static_cast<int8_t>(v[i]) : static_cast<uint8_t>(v[i]));
    raw(name, type, shape, b.data(), b.size());
    return name;
  }
  const std::string& scalar(const std::string& name, float v) {
    raw(name, ox::TensorProto::FLOAT, {}, &v, sizeof v);
    return name;
  }
  // A constant 1-d tensor (the axes, starts, ends and scales ONNX takes as inputs): int64 or float.
  template <class T>
  std::string constant(const std::string& name, const std::vector<T>& v) {
    ox::TensorProto* p = g_->add_initializer();
    p->set_name(name);
    p->add_dims(static_cast<int64_t>(v.size()));
    p->set_data_type(std::is_same<T, float>::value ? ox::TensorProto::FLOAT : ox::TensorProto::INT64);
    for (T x : v) {
      if constexpr (std::is_same<T, float>::value) p->add_float_data(x);
      else p->add_int64_data(x);
    }
    return name;
  }
  int count(const std::string& op) const {
    int n = 0;
    for (const auto& node : g_->node()) n += node.op_type() == op;
    return n;
  }

 private:
  void raw(const std::string& name, ox::TensorProto::DataType type, const nn::Shape& shape, const void* data, size_t n) {
    ox::TensorProto* p = g_->add_initializer();
    p->set_name(name);
    p->set_data_type(type);
    for (int64_t d : shape) p->add_dims(d);
    p->set_raw_data(std::string(static_cast<const char*>(data), n));
  }

  ox::GraphProto* g_;
  std::set<std::string> weights_;
};

void value_info(ox::ValueInfoProto* v, const std::string& name, const nn::Shape& shape) {
  v->set_name(name);
  ox::TypeProto_Tensor* t = v->mutable_type()->mutable_tensor_type();
  t->set_elem_type(ox::TensorProto::FLOAT);
  for (size_t i = 0; i < shape.size(); ++i) {
    ox::TensorShapeProto_Dimension* d = t->mutable_shape()->add_dim();
    if (i == 0) d->set_dim_param("batch");
    else d->set_dim_value(shape[i]);
  }
}

// The table's entry of the conv with weight `name`, or null (a float conv, or no table).
const QuantConv* quant_entry(const QuantTable* int8, const std::string& name) {
  if (!int8) return nullptr;
  const auto it = int8->find(name);
  return it == int8->end() ? nullptr : &it->second;
}

// The inputs of an int8 conv (aerolite/quant.h) in QDQ form: its input x quantized to u8 and dequantized
// with the table's scale and zero point (QuantizeLinear rounds x / s half to even, aerolite x * (1/s) half up:
// they differ only within float rounding of a tie); its BN-folded int8 weights, named as in the int8 file,
// dequantized per output channel (axis 0, zero point 0); its folded bias, float.
std::vector<std::string> qdq_conv_inputs(OnnxGraph& G, const QuantConv& qc, const std::string& weight,
                                         const std::string& x, const std::string& at) {
  const std::string xs = G.scalar(at + ".x_scale", qc.input.scale);
  const std::string xz = G.bytes(at + ".x_zero_point", ox::TensorProto::UINT8, {}, {static_cast<double>(qc.input.zero)});
  G.node("QuantizeLinear", {x, xs, xz}, {at + ".x_q"}, at + ".x_q");
  G.node("DequantizeLinear", {at + ".x_q", xs, xz}, {at + ".x_dq"}, at + ".x_dq");
  const std::string q = "quant." + weight;
  const int64_t oc = qc.q.size(0);
  G.bytes(q, ox::TensorProto::INT8, qc.q.shape(), qc.q.to_vector());
  G.bytes(q + ".zero_point", ox::TensorProto::INT8, {oc}, std::vector<double>(static_cast<size_t>(oc), 0.0));
  OnnxGraph::integer(G.node("DequantizeLinear", {q, G.weight(q + ".scale", qc.scale), q + ".zero_point"}, {q + ".dq"}, at + ".w_dq"),
                     "axis", 0);
  return {at + ".x_dq", q + ".dq", G.weight(q + ".bias", qc.bias)};
}

// One primitive as ONNX nodes: `in` are its inputs' value names, `out` its output's; `at` names the nodes.
// int8: an int8 model's table (its convs as QDQ) or null. A switch without default: a new primitive is a
// -Wswitch warning here too.
void emit(OnnxGraph& G, const Prim& p, const Program& prog, const Weights& w, const QuantTable* int8,
          const std::vector<std::string>& in, const std::string& out, const std::string& at) {
  auto param_name = [&](size_t i) -> const std::string& { return prog.params[static_cast<size_t>(p.params[i])].name; };
  auto param = [&](size_t i) { return G.weight(param_name(i), w.at(param_name(i))); };
  auto conv_attrs = [&](ox::NodeProto* n) {
    OnnxGraph::ints(n, "kernel_shape", {p.k, p.k});
    OnnxGraph::ints(n, "strides", {p.s, p.s});
    OnnxGraph::ints(n, "pads", {p.p, p.p, p.p, p.p});
    OnnxGraph::ints(n, "dilations", {1, 1});
    OnnxGraph::integer(n, "group", 1);
  };
  switch (p.kind) {
    case PrimKind::Input: return;  // the graph input itself
    case PrimKind::Conv: {
      std::vector<std::string> x;
      if (const QuantConv* q = quant_entry(int8, param_name(0))) {
        x = qdq_conv_inputs(G, *q, param_name(0), in[0], at);
      } else {
        x = {in[0], param(0)};
        if (p.params.size() > 1) x.push_back(param(1));
      }
      conv_attrs(G.node("Conv", x, {out}, at));
      return;
    }
    case PrimKind::DeformConv: {
      // inputs X, W, offset, B (none), mask; offsets as torchvision lays them out: (dy, dx) per tap
      std::vector<std::string> x{in[0], param(0), in[1]};
      if (in.size() > 2) x.insert(x.end(), {"", in[2]});
      ox::NodeProto* n = G.node("DeformConv", x, {out}, at);
      conv_attrs(n);
      OnnxGraph::integer(n, "offset_group", 1);
      return;
    }
    case PrimKind::BatchNorm: {
      ox::NodeProto* n = G.node("BatchNormalization", {in[0], param(0), param(1), param(2), param(3)}, {out}, at);
      OnnxGraph::real(n, "epsilon", static_cast<float>(kBnEps));
      return;
    }
    case PrimKind::SiLU:
      G.node("Sigmoid", {in[0]}, {out + ".sigmoid"}, at + ".sigmoid");
      G.node("Mul", {in[0], out + ".sigmoid"}, {out}, at);
      return;
    case PrimKind::Sigmoid: G.node("Sigmoid", {in[0]}, {out}, at); return;
    case PrimKind::Slice:
      G.node("Slice", {in[0], G.constant<int64_t>(at + ".starts", {p.start}), G.constant<int64_t>(at + ".ends", {p.end}),
                       G.constant<int64_t>(at + ".axes", {1})},
             {out}, at);
      return;
    case PrimKind::GlobalAvgPool:
      G.node("GlobalAveragePool", {in[0]}, {out + ".pooled"}, at + ".pool");
      OnnxGraph::integer(G.node("Flatten", {out + ".pooled"}, {out}, at), "axis", 1);
      return;
    case PrimKind::Linear:
      OnnxGraph::integer(G.node("Gemm", {in[0], param(0), param(1)}, {out}, at), "transB", 1);
      return;
    case PrimKind::ScaleChannels:
      G.node("Unsqueeze", {in[1], G.constant<int64_t>(at + ".axes", {2, 3})}, {out + ".scale"}, at + ".unsqueeze");
      G.node("Mul", {in[0], out + ".scale"}, {out}, at);
      return;
    case PrimKind::ChannelMeanMax: {
      const std::string axes = G.constant<int64_t>(at + ".axes", {1});
      OnnxGraph::integer(G.node("ReduceMean", {in[0], axes}, {out + ".mean"}, at + ".mean"), "keepdims", 1);
      OnnxGraph::integer(G.node("ReduceMax", {in[0], axes}, {out + ".max"}, at + ".max"), "keepdims", 1);
      OnnxGraph::integer(G.node("Concat", {out + ".mean", out + ".max"}, {out}, at), "axis", 1);
      return;
    }
    case PrimKind::Mul: G.node("Mul", {in[0], in[1]}, {out}, at); return;
    case PrimKind::MaxPool: {
      ox::NodeProto* n = G.node("MaxPool", {in[0]}, {out}, at);
      OnnxGraph::ints(n, "kernel_shape", {p.k, p.k});
      OnnxGraph::ints(n, "strides", {1, 1});
      OnnxGraph::ints(n, "pads", {p.p, p.p, p.p, p.p});
      return;
    }
    case PrimKind::Upsample: {
      const float f = static_cast<float>(p.factor);
      ox::NodeProto* n = G.node("Resize", {in[0], "", G.constant<float>(at + ".scales", {1, 1, f, f})}, {out}, at);
      OnnxGraph::text(n, "mode", "nearest");
      OnnxGraph::text(n, "coordinate_transformation_mode", "asymmetric");
      OnnxGraph::text(n, "nearest_mode", "floor");
      return;
    }
    case PrimKind::Concat: OnnxGraph::integer(G.node("Concat", in, {out}, at), "axis", 1); return;
    case PrimKind::Add: G.node("Add", {in[0], in[1]}, {out}, at); return;
    case PrimKind::count: break;
  }
  throw nn::Error(std::string("export_onnx: no ONNX form for primitive ") + prim_kind_name(p.kind));
}

// The schemas of opsets 18 and 19 that the checker of ONNX 1.12 (Debian 12's libonnx, which knows
// opsets up to 17) lacks and this exporter writes; every other op is checked against the library's own.
class Opset19Schemas final : public ox::ISchemaRegistry {
 public:
  Opset19Schemas() {
    const std::vector<std::string> floats{"tensor(float16)", "tensor(float)", "tensor(double)"};
    auto reduce = [&](const char* name) {
      ox::OpSchema s;
      s.SetName(name).SetDomain(ox::ONNX_DOMAIN).SinceVersion(18);
      s.Input(0, "data", "", "T").Input(1, "axes", "", "tensor(int64)", ox::OpSchema::Optional);
      s.Output(0, "reduced", "", "T").TypeConstraint("T", floats, "");
      s.Attr("keepdims", "", ox::AttributeProto::INT, static_cast<int64_t>(1));
      s.Attr("noop_with_empty_axes", "", ox::AttributeProto::INT, static_cast<int64_t>(0));
      s.Finalize();
      own_.emplace(name, std::move(s));
    };
    reduce("ReduceMean");
    reduce("ReduceMax");
    ox::OpSchema d;
    d.SetName("DeformConv").SetDomain(ox::ONNX_DOMAIN).SinceVersion(19);
    d.Input(0, "X", "", "T").Input(1, "W", "", "T").Input(2, "offset", "", "T");
    d.Input(3, "B", "", "T", ox::OpSchema::Optional).Input(4, "mask", "", "T", ox::OpSchema::Optional);
    d.Output(0, "Y", "", "T").TypeConstraint("T", floats, "");
    d.Attr("dilations", "", ox::AttributeProto::INTS, false).Attr("kernel_shape", "", ox::AttributeProto::INTS, false);
    d.Attr("pads", "", ox::AttributeProto::INTS, false).Attr("strides", "", ox::AttributeProto::INTS, false);
    d.Attr("group", "", ox::AttributeProto::INT, static_cast<int64_t>(1));
    d.Attr("offset_group", "", ox::AttributeProto::INT, static_cast<int64_t>(1));
    d.Finalize();
    own_.emplace("DeformConv", std::move(d));
  }
  const ox::OpSchema* GetSchema(const std::string& key, const int max_version, const std::string& domain) const override {
    const auto it = own_.find(key);
    if (it != own_.end() && (domain.empty() || domain == "ai.onnx") && max_version >= it->second.SinceVersion())
      return &it->second;
    return ox::OpSchemaRegistry::Schema(key, max_version, domain);
  }

 private:
  std::map<std::string, ox::OpSchema> own_;
};

// onnx::checker on the whole graph (nodes against their schemas, attributes, initializers, topological
// order, value infos) with the schemas above added.
void check(const ox::ModelProto& m) {
  static const Opset19Schemas schemas;
  ox::checker::CheckerContext ctx;
  ctx.set_ir_version(static_cast<int>(m.ir_version()));
  std::unordered_map<std::string, int> opsets;
  for (const auto& o : m.opset_import()) opsets[o.domain()] = static_cast<int>(o.version());
  ctx.set_opset_imports(opsets);
  ctx.set_schema_registry(&schemas);
  ox::checker::LexicalScopeContext lex;
  try {
    ox::checker::check_graph(m.graph(), ctx, lex);
  } catch (const ox::checker::ValidationError& e) {
    throw nn::Error(std::string("export_onnx: the ONNX checker rejects the model: ") + e.what());
  }
}

// Per primitive, whether it is a conv of the int8 table (all zero without one). Throws naming `source`
// for a deformable conv of the table.
std::vector<char> quantized_convs(const Program& prog, const QuantTable* int8, const std::string& source) {
  std::vector<char> q(prog.prims.size(), 0);
  for (size_t i = 0; i < prog.prims.size(); ++i) {
    const Prim& p = prog.prims[i];
    if (p.kind != PrimKind::Conv && p.kind != PrimKind::DeformConv) continue;
    const std::string& name = prog.params[static_cast<size_t>(p.params[0])].name;
    if (!quant_entry(int8, name)) continue;
    if (p.kind == PrimKind::DeformConv)
      throw nn::Error(source + ": the deformable conv " + name +
                      " is on the int8 path (aerolite-quantize --int8-deform), which quantizes its bilinearly sampled "
                      "columns: ONNX's DeformConv has no such step. Quantize without --int8-deform to export it");
    q[i] = 1;
  }
  return q;
}

}  // namespace

std::string export_onnx(const Graph& g, const Weights& w, const OnnxExportOptions& opt, const std::string& source,
                        OnnxExportInfo* info) {
  if (opt.opset != kOnnxOpset)
    throw nn::Error("opset " + std::to_string(opt.opset) +
                    (opt.opset < kOnnxOpset ? ": DeformConv needs opset 19" : ": not supported (this exporter writes opset 19)"));
  const int imgsz = opt.imgsz > 0 ? opt.imgsz : g.config.imgsz;
  if (imgsz <= 0 || imgsz % 32) throw nn::Error("imgsz " + std::to_string(imgsz) + " is not a positive multiple of 32");
  const QuantTable* int8 = opt.int8.get();
  check_weights(g, w, source, /*allow_extra=*/false, int8 ? quantized_params(g, *int8) : std::set<std::string>());
  const Program prog = lower(g);
  const std::vector<char> quantized = quantized_convs(prog, int8, source);
  const std::vector<nn::Shape> shapes = prog.shapes(1, imgsz, imgsz);

  // the outputs wanted, and the values they need (without seg, its branch is left out)
  std::vector<std::pair<int, std::string>> outputs;
  for (size_t i = 0; i < prog.outputs.size(); ++i)
    if (opt.seg || g.output_names[i] != "seg") outputs.emplace_back(prog.outputs[i], g.output_names[i]);
  std::vector<char> needed(prog.prims.size(), 0);
  for (const auto& o : outputs) needed[static_cast<size_t>(o.first)] = 1;
  for (size_t i = prog.prims.size(); i-- > 0;)
    if (needed[i])
      for (int j : prog.prims[i].inputs) needed[static_cast<size_t>(j)] = 1;

  ox::ModelProto m;
  m.set_ir_version(ox::IR_VERSION);
  m.set_producer_name("aerolite-export");
  m.set_producer_version(version());
  m.set_model_version(1);
  m.set_doc_string(g.config.name + " (" + g.config.variant_tag() + "), AeroLite's primitive program" +
                   (int8 ? std::string(", int8 convs as QDQ (aerolite-quantize)") : std::string()) +
                   "; outputs raw head tensors as aerolite-infer --dump-raw");
  ox::OperatorSetIdProto* op = m.add_opset_import();
  op->set_domain("");
  op->set_version(opt.opset);
  ox::GraphProto* gp = m.mutable_graph();
  gp->set_name(g.config.name);
  OnnxGraph G(gp);

  std::vector<std::string> value(prog.prims.size());
  for (size_t i = 0; i < prog.prims.size(); ++i) {
    const Prim& p = prog.prims[i];
    value[i] = p.kind == PrimKind::Input ? "images"
                                         : g.nodes[static_cast<size_t>(p.node)].name + "/" + prim_kind_name(p.kind) + ":" + std::to_string(i);
  }
  for (const auto& o : outputs) value[static_cast<size_t>(o.first)] = o.second;
  for (size_t i = 0; i < prog.prims.size(); ++i) {
    if (!needed[i]) continue;
    const Prim& p = prog.prims[i];
    std::vector<std::string> in;
    for (int j : p.inputs) in.push_back(value[static_cast<size_t>(j)]);
    if (p.kind == PrimKind::BatchNorm && quantized[static_cast<size_t>(p.inputs[0])]) {
      value[i] = in[0];  // folded into the int8 conv before it (never an output: a SiLU reads it)
      continue;
    }
    emit(G, p, prog, w, int8, in, value[i], value[i]);
  }
  value_info(gp->add_input(), "images", {1, 3, imgsz, imgsz});
  for (const auto& o : outputs) value_info(gp->add_output(), o.second, shapes[static_cast<size_t>(o.first)]);

  auto meta = [&](const std::string& k, const std::string& v) {
    ox::StringStringEntryProto* e = m.add_metadata_props();
    e->set_key(k);
    e->set_value(v);
  };
  meta("names", nlohmann::json(g.config.names).dump());
  meta("strides", nlohmann::json(std::vector<int64_t>(kStrides.begin(), kStrides.end())).dump());
  nlohmann::json anchors = nlohmann::json::array();
  for (const auto& level : g.config.anchors) anchors.push_back(std::vector<double>(level.begin(), level.end()));
  meta("anchors", anchors.dump());
  meta("imgsz", std::to_string(imgsz));
  meta("outputs", [&] {
    nlohmann::json j = nlohmann::json::array();
    for (const auto& o : outputs) j.push_back(o.second);
    return j.dump();
  }());
  meta("config", g.config.to_json_text());
  if (int8)
    meta("quantization", nlohmann::json{{"format", "QDQ"},
                                        {"int8_convs", G.count("QuantizeLinear")},  // one per int8 conv written
                                        {"from", kInt8Format}}
                             .dump());

  check(m);
  if (info) {
    info->nodes = gp->node_size();
    info->deform_convs = G.count("DeformConv");
    info->int8_convs = G.count("QuantizeLinear");
    info->initializers = gp->initializer_size();
    info->imgsz = imgsz;
    info->outputs.clear();
    for (const auto& o : outputs) info->outputs.push_back(o.second);
  }
  std::string bytes;
  if (!m.SerializeToString(&bytes)) throw nn::Error("export_onnx: protobuf serialization failed");
  return bytes;
}

}  // namespace aerolite
