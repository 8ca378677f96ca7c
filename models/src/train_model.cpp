#include "aerolite/train_model.h"

#include <chrono>

#include "nn/ops.h"

namespace aerolite {

using nn::Var;

TrainModel::TrainModel(Graph g, const Weights& w, nn::DType dt) : graph_(std::move(g)) {
  check_weights(graph_, w, "TrainModel", /*allow_extra=*/true);
  for (const ParamSpec& p : graph_.params()) {
    nn::Tensor t = w.at(p.name).to(dt).clone();
    if (p.trainable()) {
      index_[p.name] = params_.size();
      params_.emplace_back(p.name, Var(t, true));
    } else {
      buffers_[p.name] = t;
    }
  }
}

const Var& TrainModel::param(const std::string& name) const {
  auto it = index_.find(name);
  NN_CHECK(it != index_.end(), "TrainModel: no parameter named \"" + name + "\"");
  return params_[it->second].second;
}

Weights TrainModel::state() const {
  Weights w = buffers_;
  for (const auto& [name, v] : params_) w[name] = v.value();
  return w;
}

void TrainModel::load_state(const Weights& w) {
  check_weights(graph_, w, "TrainModel::load_state", true);
  for (auto& [name, v] : params_) v.mutable_value().copy_from(w.at(name));
  for (auto& [name, t] : buffers_) t.copy_from(w.at(name));
}

std::vector<Var> TrainModel::forward(nn::Context& ctx, const Var& x, bool training, std::vector<double>* node_ms) {
  NN_CHECK(x.dim() == 4 && x.size(1) == 3, "model input must be (B,3,H,W), got " + x.value().str());
  NN_CHECK(x.size(2) % 32 == 0 && x.size(3) % 32 == 0,
           "model input " + x.value().str() + ": height and width must be multiples of 32");
  const nn::BatchNormParams bnp{kBnEps, kBnMomentum};
  std::vector<Var> act(graph_.nodes.size());
  // Release activations after their last consumer: the tape keeps what backward needs.
  std::vector<int> last_use(graph_.nodes.size(), -1);
  for (size_t i = 0; i < graph_.nodes.size(); ++i)
    for (int j : graph_.nodes[i].inputs) last_use[j] = static_cast<int>(i);
  for (int o : graph_.outputs) last_use[o] = static_cast<int>(graph_.nodes.size());

  // BN + SiLU: one fused op in training (one pass, and the normalised values are not kept for
  // backward), the two ops with the running statistics in eval.
  auto bn_act = [&](const Var& y, const std::string& bn) {
    const Var &gamma = param(bn + ".weight"), &beta = param(bn + ".bias");
    nn::Tensor &rm = buffers_.at(bn + ".running_mean"), &rv = buffers_.at(bn + ".running_var");
    if (training) return nn::batch_norm2d_silu(ctx, y, gamma, beta, rm, rv, bnp);
    return nn::silu(ctx, nn::batch_norm2d(ctx, y, gamma, beta, rm, rv, bnp, false));
  };
  if (node_ms) node_ms->assign(graph_.nodes.size(), 0.0);
  for (size_t i = 0; i < graph_.nodes.size(); ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    const Node& n = graph_.nodes[i];
    const Var& in = n.kind == NodeKind::Input ? x : act[n.inputs[0]];
    switch (n.kind) {
      case NodeKind::Input: act[i] = x; break;
      case NodeKind::ConvBnAct: {
        nn::Conv2dParams p;
        p.stride = {n.s, n.s};
        p.padding = {n.p, n.p};
        act[i] = bn_act(nn::conv2d(ctx, in, param(n.name + ".conv.weight"), Var(), p), n.name + ".bn");
        break;
      }
      case NodeKind::ConvBias: {
        nn::Conv2dParams p;
        act[i] = nn::conv2d(ctx, in, param(n.name + ".weight"), param(n.name + ".bias"), p);
        break;
      }
      case NodeKind::DeformBnAct: {
        nn::Conv2dParams op;
        op.stride = {n.s, n.s};
        op.padding = {n.p, n.p};
        Var om = nn::conv2d(ctx, in, param(n.name + ".offset.weight"), param(n.name + ".offset.bias"), op);
        const int64_t kk = n.k * n.k;
        Var off = nn::slice(ctx, om, 1, 0, 2 * kk);
        Var mask = n.modulated ? nn::sigmoid(ctx, nn::slice(ctx, om, 1, 2 * kk, 3 * kk)) : Var();
        nn::DeformConv2dParams dp;
        dp.stride = {n.s, n.s};
        dp.padding = {n.p, n.p};
        act[i] = bn_act(nn::deform_conv2d(ctx, in, off, mask, param(n.name + ".weight"), Var(), dp), n.name + ".bn");
        break;
      }
      case NodeKind::ChannelAttn: {
        // s = sigmoid(fc(GAP(y))) (B,C); y * s
        Var g = nn::mean(ctx, in, {2, 3});
        Var s = nn::sigmoid(ctx, nn::linear(ctx, g, param(n.name + ".fc.weight"), param(n.name + ".fc.bias")));
        act[i] = nn::mul(ctx, in, nn::reshape(ctx, s, {s.size(0), s.size(1), 1, 1}));
        break;
      }
      case NodeKind::SpatialAttn: {
        // v = cat(mean_c, max_c) (B,2,H,W); z * sigmoid(conv1x1(v))
        Var v = nn::concat(ctx, {nn::mean(ctx, in, {1}, true), nn::max(ctx, in, {1}, true)}, 1);
        Var a = nn::conv2d(ctx, v, param(n.name + ".conv.weight"), Var(), nn::Conv2dParams{});
        act[i] = nn::mul(ctx, in, nn::sigmoid(ctx, a));
        break;
      }
      case NodeKind::MaxPool:
        act[i] = nn::max_pool2d(ctx, in, nn::Pool2dParams{{n.k, n.k}, {1, 1}, {n.p, n.p}});
        break;
      case NodeKind::Upsample: act[i] = nn::upsample_nearest(ctx, in, 2); break;
      case NodeKind::Concat: {
        std::vector<Var> xs;
        for (int j : n.inputs) xs.push_back(act[j]);
        act[i] = nn::concat(ctx, xs, 1);
        break;
      }
      case NodeKind::Add: act[i] = nn::add(ctx, act[n.inputs[0]], act[n.inputs[1]]); break;
    }
    for (int j : n.inputs)
      if (last_use[j] == static_cast<int>(i)) act[j] = Var();
    if (node_ms)
      (*node_ms)[i] = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  std::vector<Var> out;
  for (int o : graph_.outputs) out.push_back(act[o]);
  return out;
}

}  // namespace aerolite
