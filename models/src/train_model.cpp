#include "aerolite/train_model.h"

#include <chrono>

#include "nn/ops.h"

namespace aerolite {

using nn::Var;

TrainModel::TrainModel(Graph g, const Weights& w, nn::DType dt) : graph_(std::move(g)), prog_(lower(graph_)) {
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
  for (const ParamSpec& p : prog_.params) {
    prog_vars_.push_back(p.trainable() ? param(p.name) : Var());
    prog_buffers_.push_back(p.trainable() ? nullptr : &buffers_.at(p.name));
  }
  const auto readers = prog_.consumers();
  bn_silu_.assign(prog_.prims.size(), 0);
  silu_done_.assign(prog_.prims.size(), 0);
  for (size_t i = 0; i < prog_.prims.size(); ++i) {
    if (prog_.prims[i].kind != PrimKind::BatchNorm || readers[i].size() != 1) continue;
    const auto j = static_cast<size_t>(readers[i][0]);
    if (prog_.prims[j].kind == PrimKind::SiLU) bn_silu_[i] = silu_done_[j] = 1;
  }
  last_use_ = prog_.last_use();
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

Var TrainModel::run_prim(nn::Context& ctx, size_t i, const std::vector<Var>& v, bool training) const {
  const Prim& p = prog_.prims[i];
  auto in = [&](size_t j) -> const Var& { return v[static_cast<size_t>(p.inputs[j])]; };
  auto par = [&](size_t j) -> const Var& { return prog_vars_[static_cast<size_t>(p.params[j])]; };
  auto buf = [&](size_t j) -> nn::Tensor& { return *prog_buffers_[static_cast<size_t>(p.params[j])]; };
  switch (p.kind) {
    case PrimKind::Input: break;  // set by forward()
    case PrimKind::Conv: {
      nn::Conv2dParams cp;
      cp.stride = {p.s, p.s};
      cp.padding = {p.p, p.p};
      return nn::conv2d(ctx, in(0), par(0), p.params.size() > 1 ? par(1) : Var(), cp);
    }
    case PrimKind::DeformConv: {
      nn::DeformConv2dParams dp;
      dp.stride = {p.s, p.s};
      dp.padding = {p.p, p.p};
      return nn::deform_conv2d(ctx, in(0), in(1), p.inputs.size() > 2 ? in(2) : Var(), par(0), Var(), dp);
    }
    case PrimKind::BatchNorm: {
      const nn::BatchNormParams bnp{kBnEps, kBnMomentum};
      if (training && bn_silu_[i]) return nn::batch_norm2d_silu(ctx, in(0), par(0), par(1), buf(2), buf(3), bnp);
      return nn::batch_norm2d(ctx, in(0), par(0), par(1), buf(2), buf(3), bnp, training);
    }
    case PrimKind::SiLU: return training && silu_done_[i] ? in(0) : nn::silu(ctx, in(0));
    case PrimKind::Sigmoid: return nn::sigmoid(ctx, in(0));
    case PrimKind::Slice: return nn::slice(ctx, in(0), 1, p.start, p.end);
    case PrimKind::GlobalAvgPool: return nn::mean(ctx, in(0), {2, 3});
    case PrimKind::Linear: return nn::linear(ctx, in(0), par(0), par(1));
    case PrimKind::ScaleChannels: {  // x (B,C,H,W) * s (B,C)
      const Var& s = in(1);
      return nn::mul(ctx, in(0), nn::reshape(ctx, s, {s.size(0), s.size(1), 1, 1}));
    }
    case PrimKind::ChannelMeanMax:
      return nn::concat(ctx, {nn::mean(ctx, in(0), {1}, true), nn::max(ctx, in(0), {1}, true)}, 1);
    case PrimKind::Mul: return nn::mul(ctx, in(0), in(1));
    case PrimKind::MaxPool: return nn::max_pool2d(ctx, in(0), nn::Pool2dParams{{p.k, p.k}, {1, 1}, {p.p, p.p}});
    case PrimKind::Upsample: return nn::upsample_nearest(ctx, in(0), p.factor);
    case PrimKind::Concat: {
      std::vector<Var> xs;
      for (size_t j = 0; j < p.inputs.size(); ++j) xs.push_back(in(j));
      return nn::concat(ctx, xs, 1);
    }
    case PrimKind::Add: return nn::add(ctx, in(0), in(1));
    case PrimKind::count: break;
  }
  NN_CHECK(false, std::string("TrainModel: primitive ") + prim_kind_name(p.kind) + " has no autograd op");
  return Var();
}

std::vector<Var> TrainModel::forward(nn::Context& ctx, const Var& x, bool training, std::vector<double>* node_ms) {
  NN_CHECK(x.dim() == 4 && x.size(1) == 3, "model input must be (B,3,H,W), got " + x.value().str());
  NN_CHECK(x.size(2) % 32 == 0 && x.size(3) % 32 == 0,
           "model input " + x.value().str() + ": height and width must be multiples of 32");
  std::vector<Var> v(prog_.prims.size());
  if (node_ms) node_ms->assign(graph_.nodes.size(), 0.0);
  for (size_t i = 0; i < prog_.prims.size(); ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    const Prim& p = prog_.prims[i];
    v[i] = p.kind == PrimKind::Input ? x : run_prim(ctx, i, v, training);
    // Release activations after their last reader: the tape keeps what backward needs.
    for (int j : p.inputs)
      if (last_use_[static_cast<size_t>(j)] == static_cast<int>(i)) v[static_cast<size_t>(j)] = Var();
    if (node_ms)
      (*node_ms)[static_cast<size_t>(p.node)] +=
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  std::vector<Var> out;
  for (int o : prog_.outputs) out.push_back(v[static_cast<size_t>(o)]);
  return out;
}

}  // namespace aerolite
