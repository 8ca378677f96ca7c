// build_graph: SPEC section 1, module by module. Names follow the PyTorch reference
// (tests/reference/aerolite_mdnet.py) and tests/reference/aerolite-mdnet-tensors.txt exactly.
#include "aerolite/graph.h"

#include <algorithm>

#include "aerolite/program.h"
#include "nn/tensor.h"

namespace aerolite {

namespace {

// Emits nodes in forward order. `module` / `type` label the current top-level module.
class Builder {
 public:
  explicit Builder(Graph& g) : g_(g) {}
  std::string module, type;

  int add(Node n) {
    n.module = module;
    n.module_type = type;
    g_.nodes.push_back(std::move(n));
    return static_cast<int>(g_.nodes.size()) - 1;
  }
  // Conv(c1,c2,k,s,p=k/2): Conv2d -> BN -> SiLU
  int conv(const std::string& name, int in, int64_t c1, int64_t c2, int64_t k, int64_t s, int64_t p = -1) {
    Node n;
    n.kind = NodeKind::ConvBnAct;
    n.name = name;
    n.inputs = {in};
    n.c1 = c1, n.c2 = c2, n.k = k, n.s = s, n.p = p < 0 ? k / 2 : p;
    return add(n);
  }
  int conv_bias(const std::string& name, int in, int64_t c1, int64_t c2) {
    Node n;
    n.kind = NodeKind::ConvBias;
    n.name = name;
    n.inputs = {in};
    n.c1 = c1, n.c2 = c2, n.k = 1, n.s = 1, n.p = 0;
    return add(n);
  }
  int channel_attn(const std::string& name, int in, int64_t c) {
    Node n;
    n.kind = NodeKind::ChannelAttn;
    n.name = name;
    n.inputs = {in};
    n.c1 = n.c2 = c;
    return add(n);
  }
  int spatial_attn(const std::string& name, int in, int64_t c) {
    Node n;
    n.kind = NodeKind::SpatialAttn;
    n.name = name;
    n.inputs = {in};
    n.c1 = n.c2 = c;
    return add(n);
  }
  int simple(NodeKind kind, std::vector<int> ins, int64_t c, int64_t k = 0) {
    Node n;
    n.kind = kind;
    n.inputs = std::move(ins);
    n.c1 = n.c2 = c;
    n.k = k;
    n.s = 1;
    n.p = k / 2;
    return add(n);
  }
  int concat(std::vector<int> ins) {
    int64_t c = 0;
    for (int i : ins) c += g_.nodes[i].c2;
    return simple(NodeKind::Concat, std::move(ins), c);
  }
  int up(int in) { return simple(NodeKind::Upsample, {in}, g_.nodes[in].c2); }

  // DCNv2(c1,c2,k=3,s=2) or, without dcn, Conv(c1,c2,3,2)
  int down(const std::string& name, int in, int64_t c1, int64_t c2, const ModelConfig& cfg) {
    if (!cfg.dcn) {
      type = "Conv";
      return conv(name, in, c1, c2, 3, 2);
    }
    type = cfg.modulated ? "DCNv2" : "DCNv1";
    Node n;
    n.kind = NodeKind::DeformBnAct;
    n.name = name;
    n.inputs = {in};
    n.c1 = c1, n.c2 = c2, n.k = 3, n.s = 2, n.p = 1;
    n.modulated = cfg.modulated;
    return add(n);
  }

  // C3 / SCA_C3: c_ = c2/2; y = [CA](m(cv1 x)); z = cv3(cat(y, cv2 x)); out = [SA](z)
  int c3(const std::string& name, int in, int64_t c1, int64_t c2, int64_t n, bool shortcut, bool sca) {
    type = sca ? "SCA_C3" : "C3";
    const int64_t c_ = c2 / 2;
    int y = conv(name + ".cv1", in, c1, c_, 1, 1);
    for (int64_t i = 0; i < n; ++i) {
      const std::string b = name + ".m." + std::to_string(i);
      int h = conv(b + ".cv1", y, c_, c_, 1, 1);
      h = conv(b + ".cv2", h, c_, c_, 3, 1);
      y = shortcut ? simple(NodeKind::Add, {y, h}, c_) : h;
    }
    if (sca) y = channel_attn(name + ".ca", y, c_);
    int x2 = conv(name + ".cv2", in, c1, c_, 1, 1);
    int z = conv(name + ".cv3", concat({y, x2}), 2 * c_, c2, 1, 1);
    if (sca) z = spatial_attn(name + ".sa", z, c2);
    return z;
  }

  int sppf(const std::string& name, int in, int64_t c1, int64_t c2) {
    type = "SPPF";
    const int64_t c_ = c1 / 2;
    int x = conv(name + ".cv1", in, c1, c_, 1, 1);
    int y1 = simple(NodeKind::MaxPool, {x}, c_, 5);
    int y2 = simple(NodeKind::MaxPool, {y1}, c_, 5);
    int y3 = simple(NodeKind::MaxPool, {y2}, c_, 5);
    return conv(name + ".cv2", concat({x, y1, y2, y3}), 4 * c_, c2, 1, 1);
  }

 private:
  Graph& g_;
};

}  // namespace

Graph build_graph(const ModelConfig& cfg) {
  Graph g;
  g.config = cfg;
  const auto c = cfg.channels();
  const auto n = cfg.repeats();
  const int64_t no = 3 * (5 + cfg.nc);
  Builder b(g);
  Node input;
  input.kind = NodeKind::Input;
  input.name = "input";
  input.c2 = 3;
  b.module = "input";
  b.type = "Input";
  int x = b.add(input);

  auto at = [&](const char* module) { b.module = module; };

  // ---- backbone ----
  at("backbone.stem");
  b.type = cfg.ca ? "CA_Conv" : "Conv";
  x = b.conv("backbone.stem.conv", x, 3, c[0], 6, 2, 2);
  if (cfg.ca) x = b.channel_attn("backbone.stem.ca", x, c[0]);
  at("backbone.down1");
  x = b.down("backbone.down1", x, c[0], c[1], cfg);
  at("backbone.stage1");
  x = b.c3("backbone.stage1", x, c[1], c[1], n[0], true, cfg.sca);
  at("backbone.down2");
  x = b.down("backbone.down2", x, c[1], c[2], cfg);
  at("backbone.stage2");
  const int p3 = b.c3("backbone.stage2", x, c[2], c[2], n[1], true, cfg.sca);
  at("backbone.down3");
  x = b.down("backbone.down3", p3, c[2], c[3], cfg);
  at("backbone.stage3");
  const int p4 = b.c3("backbone.stage3", x, c[3], c[3], n[2], true, cfg.sca);
  at("backbone.down4");
  x = b.down("backbone.down4", p4, c[3], c[4], cfg);
  at("backbone.stage4");
  x = b.c3("backbone.stage4", x, c[4], c[4], n[3], true, cfg.sca);
  at("backbone.sppf");
  const int p5 = b.sppf("backbone.sppf", x, c[4], c[4]);

  // ---- neck (PAN); every neck C3 without shortcut (YOLOv5 head convention) ----
  at("neck.reduce5");
  b.type = "Conv";
  const int r5 = b.conv("neck.reduce5", p5, c[4], c[3], 1, 1);
  at("neck.fuse4");
  const int f4 = b.c3("neck.fuse4", b.concat({b.up(r5), p4}), 2 * c[3], c[3], n[0], false, cfg.sca);
  at("neck.reduce4");
  b.type = "Conv";
  const int r4 = b.conv("neck.reduce4", f4, c[3], c[2], 1, 1);
  at("neck.out3");
  const int o3 = b.c3("neck.out3", b.concat({b.up(r4), p3}), 2 * c[2], c[2], n[0], false, cfg.sca);
  at("neck.down3");
  b.type = "Conv";
  const int d3 = b.conv("neck.down3", o3, c[2], c[2], 3, 2);
  at("neck.out4");
  const int o4 = b.c3("neck.out4", b.concat({d3, r4}), 2 * c[2], c[3], n[0], false, cfg.sca);
  at("neck.down4");
  b.type = "Conv";
  const int d4 = b.conv("neck.down4", o4, c[3], c[3], 3, 2);
  at("neck.out5");
  const int o5 = b.c3("neck.out5", b.concat({d4, r5}), 2 * c[3], c[4], n[0], false, cfg.sca);

  // ---- heads ----
  const int outs[3] = {o3, o4, o5};
  const int64_t oc[3] = {c[2], c[3], c[4]};
  for (int i = 0; i < 3; ++i) {
    const std::string name = "detect." + std::to_string(i);
    b.module = name;
    b.type = "Detect";
    g.outputs.push_back(b.conv_bias(name, outs[i], oc[i], no));
    g.output_names.push_back("det." + std::to_string(i));
  }
  if (cfg.seg) {
    at("seg.fuse4");
    int s = b.c3("seg.fuse4", b.concat({b.up(o5), o4}), c[4] + c[3], c[3], n[0], false, false);
    at("seg.fuse3");
    s = b.c3("seg.fuse3", b.concat({b.up(s), o3}), c[3] + c[2], c[2], n[0], false, false);
    const int64_t r[4] = {c[2], c[2] / 2, c[2] / 4, c[2] / 8};
    for (int i = 1; i <= 3; ++i) {
      const std::string name = "seg.refine" + std::to_string(i);
      b.module = name;
      b.type = "Conv+Up";
      s = b.up(b.conv(name, s, r[i - 1], r[i], 1, 1));
    }
    b.module = "seg.logits";
    b.type = "Conv2d";
    g.outputs.push_back(b.conv_bias("seg.logits", s, r[3], cfg.nc));
    g.output_names.push_back("seg");
  }
  return g;
}

std::vector<ParamSpec> Graph::params() const {
  std::vector<ParamSpec> ps;
  // PyTorch registers a module's parameters in construction order: C3 builds cv1, cv2, cv3, m, ca, sa,
  // so reorder the forward-order nodes of each C3 to match the state_dict (tensors file) order.
  auto rank = [](const Node* n) -> int {
    // Within one C3 prefix: cv1 0, cv2 1, cv3 2, m.* 3, ca 4, sa 5; everything else keeps its place.
    const std::string& s = n->name;
    auto ends = [&](const char* suf) {
      const std::string t(suf);
      return s.size() >= t.size() && s.compare(s.size() - t.size(), t.size(), t) == 0;
    };
    if (n->module_type != "C3" && n->module_type != "SCA_C3") return -1;
    if (s.find(".m.") != std::string::npos) return 3;
    if (ends(".cv1")) return 0;
    if (ends(".cv2")) return 1;
    if (ends(".cv3")) return 2;
    if (ends(".ca")) return 4;
    if (ends(".sa")) return 5;
    return -1;
  };
  // Sort within each module (modules are contiguous in forward order).
  std::vector<const Node*> order;
  for (size_t i = 0; i < nodes.size();) {
    size_t j = i;
    while (j < nodes.size() && nodes[j].module == nodes[i].module) ++j;
    std::vector<const Node*> chunk;
    for (size_t k = i; k < j; ++k) chunk.push_back(&nodes[k]);
    std::stable_sort(chunk.begin(), chunk.end(), [&](const Node* a, const Node* b) { return rank(a) < rank(b); });
    order.insert(order.end(), chunk.begin(), chunk.end());
    i = j;
  }
  const Program prog = lower(*this);
  for (const Node* np : order)
    for (int id : prog.node_params[static_cast<size_t>(np - nodes.data())]) ps.push_back(prog.params[static_cast<size_t>(id)]);
  return ps;
}

int64_t Graph::trainable_parameters() const {
  int64_t n = 0;
  for (const auto& p : params())
    if (p.trainable()) n += nn::shape_numel(p.shape);
  return n;
}

std::vector<nn::Shape> Graph::infer_shapes(int64_t batch, int64_t h, int64_t w) const {
  const Program prog = lower(*this);
  const std::vector<nn::Shape> vs = prog.shapes(batch, h, w);
  std::vector<nn::Shape> s(nodes.size());
  for (size_t i = 0; i < nodes.size(); ++i) s[i] = vs[static_cast<size_t>(prog.node_value[i])];
  return s;
}

std::vector<double> Graph::node_flops(const std::vector<nn::Shape>& shapes) const {
  NN_CHECK(!shapes.empty() && shapes[0].size() == 4, "node_flops: shapes must come from infer_shapes");
  const Program prog = lower(*this);
  const std::vector<double> pf = prog.flops(prog.shapes(shapes[0][0], shapes[0][2], shapes[0][3]));
  std::vector<double> f(nodes.size(), 0.0);
  for (size_t i = 0; i < prog.prims.size(); ++i) f[static_cast<size_t>(prog.prims[i].node)] += pf[i];
  return f;
}

}  // namespace aerolite
