// The primitive program: lowering through the block definitions, and shapes and FLOPs per primitive.
#include "aerolite/program.h"

#include <array>

namespace aerolite {

namespace {
constexpr std::array<const char*, static_cast<size_t>(PrimKind::count)> kPrimNames{{
#define AEROLITE_PRIM_NAME(name, text) text,
    AEROLITE_PRIMS(AEROLITE_PRIM_NAME)
#undef AEROLITE_PRIM_NAME
}};
}  // namespace

const char* prim_kind_name(PrimKind k) {
  const auto i = static_cast<size_t>(k);
  return i < kPrimNames.size() ? kPrimNames[i] : "?";
}

// ---- BlockEmitter ----

const Node& BlockEmitter::node() const { return g_.nodes[static_cast<size_t>(node_)]; }

int BlockEmitter::input(size_t i) const {
  const Node& n = node();
  NN_CHECK(i < n.inputs.size(), "block " + n.name + " (" + node_kind_name(n.kind) + "): no input " + std::to_string(i));
  return prog_.node_value[static_cast<size_t>(n.inputs[i])];
}

int BlockEmitter::image() {
  NN_CHECK(prog_.prims.empty(), "the Input block must be the graph's first node");
  return emit(Prim{});
}

int BlockEmitter::param(const std::string& name, nn::Shape shape, ParamRole role, bool zero_init) {
  prog_.params.push_back({name, std::move(shape), role, zero_init});
  const int id = static_cast<int>(prog_.params.size()) - 1;
  prog_.node_params[static_cast<size_t>(node_)].push_back(id);
  return id;
}

BlockEmitter::Bn BlockEmitter::bn(const std::string& prefix, int64_t c) {
  Bn b;
  b.weight = param(prefix + ".weight", {c}, ParamRole::BnWeight);
  b.bias = param(prefix + ".bias", {c}, ParamRole::BnBias);
  b.mean = param(prefix + ".running_mean", {c}, ParamRole::RunningMean);
  b.var = param(prefix + ".running_var", {c}, ParamRole::RunningVar);
  return b;
}

int BlockEmitter::emit(Prim p) {
  p.node = node_;
  for (int v : p.inputs)
    NN_CHECK(v >= 0 && v < static_cast<int>(prog_.prims.size()),
             "block " + node().name + ": primitive " + prim_kind_name(p.kind) + " reads an undefined value");
  prog_.prims.push_back(std::move(p));
  return static_cast<int>(prog_.prims.size()) - 1;
}

namespace {
Prim make_prim(PrimKind kind, std::vector<int> inputs, std::vector<int> params = {}) {
  Prim p;
  p.kind = kind;
  p.inputs = std::move(inputs);
  p.params = std::move(params);
  return p;
}
}  // namespace

int BlockEmitter::unary(PrimKind k, int x) { return emit(make_prim(k, {x})); }
int BlockEmitter::binary(PrimKind k, int a, int b) { return emit(make_prim(k, {a, b})); }

int BlockEmitter::conv(int x, int weight, int bias, int64_t k, int64_t s, int64_t pad) {
  Prim p = make_prim(PrimKind::Conv, {x}, {weight});
  if (bias >= 0) p.params.push_back(bias);
  p.k = k, p.s = s, p.p = pad;
  return emit(std::move(p));
}

int BlockEmitter::deform_conv(int x, int offset, int mask, int weight, int64_t k, int64_t s, int64_t pad) {
  Prim p = make_prim(PrimKind::DeformConv, {x, offset}, {weight});
  if (mask >= 0) p.inputs.push_back(mask);
  p.k = k, p.s = s, p.p = pad;
  return emit(std::move(p));
}

int BlockEmitter::batch_norm(int x, const Bn& bn) {
  return emit(make_prim(PrimKind::BatchNorm, {x}, {bn.weight, bn.bias, bn.mean, bn.var}));
}

int BlockEmitter::slice(int x, int64_t start, int64_t end) {
  Prim p = make_prim(PrimKind::Slice, {x});
  p.start = start, p.end = end;
  return emit(std::move(p));
}

int BlockEmitter::linear(int x, int weight, int bias) { return emit(make_prim(PrimKind::Linear, {x}, {weight, bias})); }

int BlockEmitter::max_pool(int x, int64_t k, int64_t pad) {
  Prim p = make_prim(PrimKind::MaxPool, {x});
  p.k = k, p.p = pad;
  return emit(std::move(p));
}

int BlockEmitter::upsample(int x, int64_t factor) {
  Prim p = make_prim(PrimKind::Upsample, {x});
  p.factor = factor;
  return emit(std::move(p));
}

int BlockEmitter::concat(std::vector<int> xs) { return emit(make_prim(PrimKind::Concat, std::move(xs))); }

// ---- Program ----

Program lower(const Graph& g) {
  Program prog;
  prog.node_value.assign(g.nodes.size(), -1);
  prog.node_params.assign(g.nodes.size(), {});
  for (size_t i = 0; i < g.nodes.size(); ++i) {
    BlockEmitter e(prog, g, static_cast<int>(i));
    prog.node_value[i] = block_def(g.nodes[i].kind).lower(e);
  }
  for (int o : g.outputs) prog.outputs.push_back(prog.node_value[static_cast<size_t>(o)]);
  return prog;
}

std::vector<nn::Shape> Program::shapes(int64_t batch, int64_t h, int64_t w) const {
  NN_CHECK(h % 32 == 0 && w % 32 == 0 && h > 0 && w > 0,
           "input size " + std::to_string(h) + "x" + std::to_string(w) + " is not a positive multiple of 32");
  std::vector<nn::Shape> s(prims.size());
  for (size_t i = 0; i < prims.size(); ++i) {
    const Prim& p = prims[i];
    const nn::Shape in = p.inputs.empty() ? nn::Shape{} : s[static_cast<size_t>(p.inputs[0])];
    auto weight_shape = [&](size_t j) -> const nn::Shape& { return params[static_cast<size_t>(p.params[j])].shape; };
    auto out_hw = [&](int64_t v) { return (v + 2 * p.p - p.k) / p.s + 1; };
    switch (p.kind) {
      case PrimKind::Input: s[i] = {batch, 3, h, w}; break;
      case PrimKind::Conv:
      case PrimKind::DeformConv: s[i] = {in[0], weight_shape(0)[0], out_hw(in[2]), out_hw(in[3])}; break;
      case PrimKind::Slice: s[i] = {in[0], p.end - p.start, in[2], in[3]}; break;
      case PrimKind::GlobalAvgPool: s[i] = {in[0], in[1]}; break;
      case PrimKind::Linear: s[i] = {in[0], weight_shape(0)[0]}; break;
      case PrimKind::ChannelMeanMax: s[i] = {in[0], 2, in[2], in[3]}; break;
      case PrimKind::Upsample: s[i] = {in[0], in[1], in[2] * p.factor, in[3] * p.factor}; break;
      case PrimKind::Concat:
        s[i] = in;
        s[i][1] = 0;
        for (int j : p.inputs) s[i][1] += s[static_cast<size_t>(j)][1];
        break;
      case PrimKind::BatchNorm:
      case PrimKind::SiLU:
      case PrimKind::Sigmoid:
      case PrimKind::ScaleChannels:
      case PrimKind::Mul:
      case PrimKind::MaxPool:  // stride 1, padding k/2
      case PrimKind::Add: s[i] = in; break;
      case PrimKind::count: NN_CHECK(false, "Program::shapes: invalid primitive");
    }
  }
  return s;
}

std::vector<double> Program::flops(const std::vector<nn::Shape>& shapes) const {
  NN_CHECK(shapes.size() == prims.size(), "Program::flops: " + std::to_string(shapes.size()) + " shapes for " +
                                              std::to_string(prims.size()) + " primitives");
  std::vector<double> f(prims.size(), 0.0);
  for (size_t i = 0; i < prims.size(); ++i) {
    const Prim& p = prims[i];
    const nn::Shape& o = shapes[i];
    const nn::Shape& in = p.inputs.empty() ? o : shapes[static_cast<size_t>(p.inputs[0])];
    const double numel = static_cast<double>(nn::shape_numel(o));
    const double kk = static_cast<double>(p.k) * p.k;
    const double out_hw = o.size() == 4 ? static_cast<double>(o[0]) * o[2] * o[3] : 0.0;
    switch (p.kind) {
      case PrimKind::Conv: f[i] = 2.0 * in[1] * kk * o[1] * out_hw; break;
      case PrimKind::DeformConv: f[i] = 8.0 * in[1] * kk * out_hw + 2.0 * in[1] * kk * o[1] * out_hw; break;
      case PrimKind::GlobalAvgPool: f[i] = static_cast<double>(nn::shape_numel(in)); break;  // one add per value
      case PrimKind::ChannelMeanMax: f[i] = 2.0 * nn::shape_numel(in); break;  // one add and one max
      case PrimKind::Linear: f[i] = 2.0 * in[1] * o[1] * o[0]; break;
      case PrimKind::MaxPool: f[i] = numel * (kk - 1); break;
      case PrimKind::ScaleChannels:
      case PrimKind::Mul:
      case PrimKind::Add: f[i] = numel; break;
      case PrimKind::Input:
      case PrimKind::BatchNorm:  // folded into the conv at inference; not counted, as before
      case PrimKind::SiLU:
      case PrimKind::Sigmoid:
      case PrimKind::Slice:
      case PrimKind::Upsample:
      case PrimKind::Concat: break;
      case PrimKind::count: NN_CHECK(false, "Program::flops: invalid primitive");
    }
  }
  return f;
}

std::vector<std::vector<int>> Program::consumers() const {
  std::vector<std::vector<int>> c(prims.size());
  for (size_t i = 0; i < prims.size(); ++i)
    for (int v : prims[i].inputs) c[static_cast<size_t>(v)].push_back(static_cast<int>(i));
  return c;
}

std::vector<int> Program::last_use() const {
  std::vector<int> last(prims.size(), -1);
  for (size_t i = 0; i < prims.size(); ++i)
    for (int v : prims[i].inputs) last[static_cast<size_t>(v)] = static_cast<int>(i);
  for (int o : outputs) last[static_cast<size_t>(o)] = static_cast<int>(prims.size());
  return last;
}

}  // namespace aerolite
