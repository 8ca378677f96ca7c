#include "aerolite/infer_model.h"

#include <chrono>
#include <cmath>

#include "nn/kernels.h"

namespace aerolite {

using nn::Tensor;
namespace k = nn::kernels;

namespace {
// Fold BN (eval statistics) into conv weight (OC, ...) and bias: w' = w * g/sqrt(v+eps),
// b' = beta + (b - mean) * g/sqrt(v+eps).
void fold_bn(const Tensor& w, const Tensor& bias, const Tensor& g, const Tensor& beta, const Tensor& mean,
             const Tensor& var, Tensor* w_out, Tensor* b_out) {
  const int64_t oc = w.size(0), per = w.numel() / oc;
  const auto gv = g.to_vector(), bv = beta.to_vector(), mv = mean.to_vector(), vv = var.to_vector();
  const std::vector<double> b0 = bias.defined() ? bias.to_vector() : std::vector<double>(oc, 0.0);
  std::vector<double> wv = w.to_vector(), bo(oc);
  for (int64_t o = 0; o < oc; ++o) {
    const double s = gv[o] / std::sqrt(vv[o] + kBnEps);
    for (int64_t i = 0; i < per; ++i) wv[o * per + i] *= s;
    bo[o] = bv[o] + (b0[o] - mv[o]) * s;
  }
  *w_out = Tensor::from_data(w.shape(), wv).to(w.dtype());
  *b_out = Tensor::from_data({oc}, bo).to(w.dtype());
}
}  // namespace

InferModel::InferModel(Graph g, const Weights& w, InferOptions opt) : graph_(std::move(g)), opt_(opt) {
  check_weights(graph_, w, "InferModel", /*allow_extra=*/true);
  auto get = [&](const std::string& n) { return w.at(n).to(opt_.dtype).contiguous(); };
  layers_.resize(graph_.nodes.size());
  for (size_t i = 0; i < graph_.nodes.size(); ++i) {
    const Node& n = graph_.nodes[i];
    Layer& L = layers_[i];
    auto take_bn = [&](const std::string& bn, const Tensor& wt) {
      if (opt_.fuse_bn) {
        fold_bn(wt, Tensor(), get(bn + ".weight"), get(bn + ".bias"), get(bn + ".running_mean"),
                get(bn + ".running_var"), &L.w, &L.b);
      } else {
        L.w = wt;
        L.bn_g = get(bn + ".weight"), L.bn_b = get(bn + ".bias");
        L.bn_m = get(bn + ".running_mean"), L.bn_v = get(bn + ".running_var");
      }
    };
    switch (n.kind) {
      case NodeKind::ConvBnAct: take_bn(n.name + ".bn", get(n.name + ".conv.weight")); break;
      case NodeKind::ConvBias:
        L.w = get(n.name + ".weight");
        L.b = get(n.name + ".bias");
        break;
      case NodeKind::DeformBnAct:
        take_bn(n.name + ".bn", get(n.name + ".weight"));
        L.ow = get(n.name + ".offset.weight");
        L.ob = get(n.name + ".offset.bias");
        break;
      case NodeKind::ChannelAttn:
        L.fc_w = get(n.name + ".fc.weight");
        L.fc_b = get(n.name + ".fc.bias");
        break;
      case NodeKind::SpatialAttn: L.w = get(n.name + ".conv.weight"); break;
      default: break;
    }
  }
  last_use_.assign(graph_.nodes.size(), -1);
  consumers_.assign(graph_.nodes.size(), {});
  for (size_t i = 0; i < graph_.nodes.size(); ++i)
    for (int j : graph_.nodes[i].inputs) {
      last_use_[j] = static_cast<int>(i);
      consumers_[j].push_back(static_cast<int>(i));
    }
  for (int o : graph_.outputs) last_use_[o] = static_cast<int>(graph_.nodes.size());
  if (!opt_.fuse_bn || !opt_.fuse_layers) return;
  for (size_t i = 0; i < graph_.nodes.size(); ++i) {
    const Node& n = graph_.nodes[i];
    Layer& L = layers_[i];
    if (opt_.dtype == nn::DType::F32 && (n.kind == NodeKind::ConvBnAct || n.kind == NodeKind::ConvBias ||
                                         n.kind == NodeKind::DeformBnAct))
      L.packed_w = std::make_shared<const nn::kernels::PackedConvWeights>(L.w, 1);
    if (opt_.dtype == nn::DType::F32 && n.kind == NodeKind::DeformBnAct)
      L.packed_ow = std::make_shared<const nn::kernels::PackedConvWeights>(L.ow, 1);
    // y = a + h with h = ConvBnAct used by this Add alone and a computed before h: h's epilogue adds a.
    if (n.kind == NodeKind::Add && n.inputs.size() == 2) {
      for (int side = 0; side < 2; ++side) {
        const int h = n.inputs[side], a = n.inputs[1 - side];
        // (not a 1x1 conv: those may run before an upsampling, see run_nodes)
        const bool add_only = consumers_[h].size() == 1 && last_use_[h] < static_cast<int>(graph_.nodes.size());
        if (graph_.nodes[h].kind == NodeKind::ConvBnAct && graph_.nodes[h].k > 1 && add_only && a < h &&
            layers_[h].fused_add < 0) {
          layers_[h].fused_add = static_cast<int>(i);
          break;
        }
      }
    }
  }
}

bool InferModel::pointwise(const Node& n) {
  return (n.kind == NodeKind::ConvBnAct || n.kind == NodeKind::ConvBias) && n.k == 1 && n.s == 1 && n.p == 0;
}

std::vector<int> InferModel::fused_add_producers() const {
  std::vector<int> p(graph_.nodes.size(), -1);
  for (size_t i = 0; i < layers_.size(); ++i)
    if (layers_[i].fused_add >= 0) p[layers_[i].fused_add] = static_cast<int>(i);
  return p;
}

int InferModel::fused_adds() const {
  int n = 0;
  for (const Layer& L : layers_) n += L.fused_add >= 0;
  return n;
}

int InferModel::fused_producer(const Node& add, int add_index, const std::vector<char>& is_wanted) const {
  for (int h : add.inputs)
    if (layers_[h].fused_add == add_index && !is_wanted[h]) return h;
  return -1;
}

std::vector<Tensor> InferModel::run(nn::Context& ctx, const Tensor& x_in, std::vector<double>* node_ms) const {
  return run_nodes(ctx, x_in, graph_.outputs, node_ms);
}

std::vector<Tensor> InferModel::run_nodes(nn::Context& ctx, const Tensor& x_in, const std::vector<int>& wanted,
                                          std::vector<double>* node_ms) const {
  NN_CHECK(x_in.dim() == 4 && x_in.size(1) == 3, "model input must be (B,3,H,W), got " + x_in.str());
  NN_CHECK(x_in.size(2) % 32 == 0 && x_in.size(3) % 32 == 0,
           "model input " + x_in.str() + ": height and width must be multiples of 32");
  const Tensor x = x_in.to(opt_.dtype).contiguous();
  const nn::BatchNormParams bnp{kBnEps, kBnMomentum};
  std::vector<Tensor> act(graph_.nodes.size());
  size_t live = 0;
  int last_needed = 0;
  std::vector<int> last_use = last_use_;
  std::vector<char> is_wanted(graph_.nodes.size(), 0);
  for (int n : wanted) {
    NN_CHECK(n >= 0 && n < static_cast<int>(graph_.nodes.size()), "run_nodes: no node " + std::to_string(n));
    last_needed = std::max(last_needed, n);
    is_wanted[n] = 1;
    last_use[n] = static_cast<int>(graph_.nodes.size());  // keep requested outputs alive
  }
  peak_bytes_ = 0;
  if (node_ms) node_ms->assign(graph_.nodes.size(), 0.0);
  // Nearest upsampling commutes with 1x1 convs (+ SiLU): the seg branch's conv, up, conv, up, conv,
  // up, conv runs its convs at the lowest resolution and upsamples once at the end (8x less work
  // there). up[i] > 1: act[i] holds the tensor before an upsampling by up[i] still to be done;
  // a node defers so only when all its consumers commute too and nobody asked for it.
  std::vector<int64_t> up(graph_.nodes.size(), 1);
  std::vector<char> alias(graph_.nodes.size(), 0);  // act[i] shares its input's tensor (bytes counted there)
  deferred_upsamplings_ = 0;
  input_scale_.assign(graph_.nodes.size(), 1);
  const bool commute = opt_.fuse_bn && opt_.fuse_layers;
  auto may_defer = [&](size_t i) {
    if (!commute || is_wanted[i] || consumers_[i].empty()) return false;
    for (int c : consumers_[i])
      if (graph_.nodes[c].kind != NodeKind::Upsample && !pointwise(graph_.nodes[c])) return false;
    return true;
  };
  auto bytes = [](const Tensor& t) { return t.defined() ? static_cast<size_t>(t.numel()) * nn::dtype_size(t.dtype()) : 0; };
  for (size_t i = 0; i <= static_cast<size_t>(last_needed); ++i) {
    const Node& n = graph_.nodes[i];
    const Layer& L = layers_[i];
    const auto t_node = std::chrono::steady_clock::now();
    const Tensor& in = n.kind == NodeKind::Input ? x : act[n.inputs[0]];
    const int64_t in_up = n.kind == NodeKind::Input ? 1 : up[n.inputs[0]];
    for (int j : n.inputs)  // only upsamplings and 1x1 convs read a deferred upsampling (may_defer)
      NN_CHECK(up[j] == 1 || n.kind == NodeKind::Upsample || pointwise(n),
               "InferModel: node " + std::to_string(i) + " reads a deferred upsampling");
    auto finish_bn_act = [&](Tensor y) {
      if (!opt_.fuse_bn) y = k::batch_norm2d_eval(ctx, y, L.bn_g, L.bn_b, L.bn_m, L.bn_v, bnp);
      return k::unary(ctx, y, nn::UnaryOp::SiLU);
    };
    switch (n.kind) {
      case NodeKind::Input: act[i] = x; break;
      case NodeKind::ConvBnAct: {
        nn::Conv2dParams p;
        p.stride = {n.s, n.s};
        p.padding = {n.p, n.p};
        // BN folded: conv + bias + SiLU in one kernel (the epilogue runs on each tile in cache), and
        // the shortcut add of the Add node after it, unless this conv's own output was asked for
        k::ConvFusion f;
        f.packed = L.packed_w.get();
        if (L.fused_add >= 0 && !is_wanted[i]) {
          const Node& add = graph_.nodes[L.fused_add];
          f.residual = &act[add.inputs[0] == static_cast<int>(i) ? add.inputs[1] : add.inputs[0]];
        }
        act[i] = opt_.fuse_bn ? k::conv2d(ctx, in, L.w, L.b, p, k::ConvEpilogue::SiLU, f)
                              : finish_bn_act(k::conv2d(ctx, in, L.w, L.b, p));
        break;
      }
      case NodeKind::ConvBias: {
        k::ConvFusion f;
        f.packed = L.packed_w.get();
        act[i] = k::conv2d(ctx, in, L.w, L.b, nn::Conv2dParams{}, k::ConvEpilogue::None, f);
        break;
      }
      case NodeKind::DeformBnAct: {
        nn::Conv2dParams op;
        op.stride = {n.s, n.s};
        op.padding = {n.p, n.p};
        k::ConvFusion fo;
        fo.packed = L.packed_ow.get();
        Tensor om = k::conv2d(ctx, in, L.ow, L.ob, op, k::ConvEpilogue::None, fo);
        const int64_t kk = n.k * n.k;
        Tensor off = om.slice(1, 0, 2 * kk);
        Tensor mask = n.modulated ? k::unary(ctx, om.slice(1, 2 * kk, 3 * kk), nn::UnaryOp::Sigmoid) : Tensor();
        nn::DeformConv2dParams dp;
        dp.stride = {n.s, n.s};
        dp.padding = {n.p, n.p};
        k::ConvFusion f;
        f.packed = L.packed_w.get();
        act[i] = opt_.fuse_bn ? k::deform_conv2d(ctx, in, off, mask, L.w, L.b, dp, k::ConvEpilogue::SiLU, f)
                              : finish_bn_act(k::deform_conv2d(ctx, in, off, mask, L.w, L.b, dp));
        break;
      }
      case NodeKind::ChannelAttn: {
        Tensor g = k::spatial_mean(ctx, in);  // = mean over H,W, planes split over threads
        Tensor s = k::unary(ctx, k::linear(ctx, g, L.fc_w, L.fc_b), nn::UnaryOp::Sigmoid);
        act[i] = k::binary(ctx, in, s.view({s.size(0), s.size(1), 1, 1}), nn::BinaryOp::Mul);
        break;
      }
      case NodeKind::SpatialAttn: {
        Tensor v = k::channel_mean_max(ctx, in);  // = concat(mean over C, max over C), one parallel pass
        Tensor a = k::unary(ctx, k::conv2d(ctx, v, L.w, Tensor(), nn::Conv2dParams{}), nn::UnaryOp::Sigmoid);
        act[i] = k::binary(ctx, in, a, nn::BinaryOp::Mul);
        break;
      }
      case NodeKind::MaxPool:
        act[i] = k::max_pool2d(ctx, in, nn::Pool2dParams{{n.k, n.k}, {1, 1}, {n.p, n.p}});
        break;
      case NodeKind::Upsample:
        if (may_defer(i)) {
          // shares its input's tensor: counted once, unless the input is released right here
          // (an alias of an alias is not counted either; if another consumer releases the input first,
          // the report undercounts this tensor until it is released: peak_bytes_ is an estimate there)
          act[i] = in, up[i] = 2 * in_up;
          alias[i] = alias[n.inputs[0]] || last_use[n.inputs[0]] != static_cast<int>(i);
          ++deferred_upsamplings_;
        } else {
          act[i] = k::upsample_nearest(ctx, in, 2 * in_up);
        }
        break;
      case NodeKind::Concat: {
        std::vector<Tensor> xs;
        for (int j : n.inputs) xs.push_back(act[j]);
        act[i] = k::concat(ctx, xs, 1);
        break;
      }
      case NodeKind::Add: {
        const int h = fused_producer(n, static_cast<int>(i), is_wanted);
        if (h >= 0) {  // the conv before computed the sum: hand its tensor over
          act[i] = std::move(act[h]);
          live -= bytes(act[i]);  // counted again below as act[i]
          act[h] = Tensor();      // empty, so its release after this node subtracts nothing
        } else {
          act[i] = k::binary(ctx, act[n.inputs[0]], act[n.inputs[1]], nn::BinaryOp::Add);
        }
        break;
      }
    }
    input_scale_[i] = in_up;
    if (in_up > 1 && pointwise(n)) {  // this 1x1 conv ran before its input's upsampling
      if (may_defer(i)) up[i] = in_up;
      else act[i] = k::upsample_nearest(ctx, act[i], in_up);
    }
    if (node_ms)
      (*node_ms)[i] = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_node).count();
    if (!alias[i]) live += bytes(act[i]);  // (an alias's bytes stay counted with its input's)
    peak_bytes_ = std::max(peak_bytes_, live);
    for (int j : n.inputs)
      if (last_use[j] == static_cast<int>(i)) {
        if (!alias[j]) live -= bytes(act[j]);
        act[j] = Tensor();
      }
  }
  std::vector<Tensor> out;
  for (int o : wanted) out.push_back(act[o]);
  return out;
}

}  // namespace aerolite
