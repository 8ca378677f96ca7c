#include "aerolite/infer_model.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <set>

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

bool is_conv(PrimKind k) { return k == PrimKind::Conv || k == PrimKind::DeformConv; }
// Conv2dParams or DeformConv2dParams of a step: its stride and padding in both directions.
template <class P, class S>
P strided(const S& step) {
  P p;
  p.stride = {step.s, step.s};
  p.padding = {step.p, step.p};
  return p;
}
size_t idx(int i) { return static_cast<size_t>(i); }
}  // namespace

InferModel::InferModel(Graph g, const Weights& w, InferOptions opt) : graph_(std::move(g)), opt_(opt) {
  if (opt_.int8)
    NN_CHECK(opt_.fuse_bn && opt_.dtype == nn::DType::F32,
             "InferModel: an int8 model runs with BatchNorm folded, in float32 (fuse_bn on, dtype F32)");
  const std::set<std::string> replaced = opt_.int8 ? quantized_params(graph_, *opt_.int8) : std::set<std::string>();
  check_weights(graph_, w, "InferModel", /*allow_extra=*/true, replaced);
  const Program prog = lower(graph_);
  prims_ = prog.prims.size();
  load_steps(prog, w);
  mark_offset_convs();
  node_step_ = prog.node_value;
  output_steps_ = prog.outputs;
  if (opt_.fuse_bn) {
    fold_batch_norms();
    silu_into_epilogues();
    if (opt_.int8) quantize_convs();
    if (opt_.fuse_layers) pack_and_fuse_adds();
  }
  consumers_ = readers();
  last_use_.assign(steps_.size(), -1);
  for (size_t i = 0; i < steps_.size(); ++i)
    for (int j : steps_[i].inputs) last_use_[idx(j)] = static_cast<int>(i);
  for (int o : output_steps_) last_use_[idx(o)] = static_cast<int>(steps_.size());
}

// The program's primitives as steps with their weights; a conv of the int8 table takes its entry
// instead (its float weight and the BatchNorm after it are not loaded).
void InferModel::load_steps(const Program& prog, const Weights& w) {
  auto get = [&](int param) { return w.at(prog.params[idx(param)].name).to(opt_.dtype).contiguous(); };
  for (const Prim& p : prog.prims) {
    Step s;
    s.kind = p.kind, s.inputs = p.inputs, s.node = p.node;
    s.k = p.k, s.s = p.s, s.p = p.p, s.start = p.start, s.end = p.end, s.factor = p.factor;
    if (is_conv(p.kind)) s.weight = prog.params[idx(p.params[0])].name;
    if (is_conv(p.kind) && opt_.int8 && opt_.int8->count(s.weight)) {
      s.quant = &opt_.int8->at(s.weight);
      s.b = s.quant->bias;
    } else if (p.kind == PrimKind::BatchNorm && steps_[idx(p.inputs[0])].quant) {
      // folded into the int8 conv before it (fold_batch_norms drops it)
    } else if (p.kind == PrimKind::BatchNorm) {
      s.bn_g = get(p.params[0]), s.bn_b = get(p.params[1]), s.bn_m = get(p.params[2]), s.bn_v = get(p.params[3]);
    } else if (!p.params.empty()) {
      s.w = get(p.params[0]);
      if (p.params.size() > 1) s.b = get(p.params[1]);
    }
    steps_.push_back(std::move(s));
  }
}

std::vector<std::vector<int>> InferModel::readers() const {
  std::vector<std::vector<int>> r(steps_.size());
  for (size_t i = 0; i < steps_.size(); ++i)
    for (int j : steps_[i].inputs) r[idx(j)].push_back(static_cast<int>(i));
  return r;
}

bool InferModel::is_output(int step) const {
  for (int o : output_steps_)
    if (o == step) return true;
  return false;
}

void InferModel::compact(const std::vector<char>& absorbed) {
  std::vector<int> renum(steps_.size(), -1);
  std::vector<Step> kept;
  for (size_t i = 0; i < steps_.size(); ++i) {
    if (absorbed[i]) {  // its readers read its first input instead
      renum[i] = renum[idx(steps_[i].inputs[0])];
      continue;
    }
    for (int& j : steps_[i].inputs) j = renum[idx(j)];
    renum[i] = static_cast<int>(kept.size());
    kept.push_back(std::move(steps_[i]));
  }
  steps_ = std::move(kept);
  for (int& v : node_step_) v = renum[idx(v)];
  for (int& v : output_steps_) v = renum[idx(v)];
}

// A BatchNorm whose input is a conv read by it alone becomes the conv's weight and bias.
void InferModel::fold_batch_norms() {
  const auto r = readers();
  std::vector<char> absorbed(steps_.size(), 0);
  for (size_t i = 0; i < steps_.size(); ++i) {
    Step& bn = steps_[i];
    if (bn.kind != PrimKind::BatchNorm) continue;
    const int c = bn.inputs[0];
    Step& conv = steps_[idx(c)];
    if (!is_conv(conv.kind) || r[idx(c)].size() != 1 || is_output(c)) {
      NN_CHECK(!conv.quant, "InferModel: int8 conv " + conv.weight + ": its BatchNorm cannot be folded into it");
      continue;
    }
    if (!conv.quant) fold_bn(conv.w, conv.b, bn.bn_g, bn.bn_b, bn.bn_m, bn.bn_v, &conv.w, &conv.b);
    absorbed[i] = 1;  // an int8 conv's table holds the folded weights already
  }
  compact(absorbed);
}

// A SiLU whose input is a conv read by it alone runs on each output tile in the conv's epilogue.
void InferModel::silu_into_epilogues() {
  const auto r = readers();
  std::vector<char> absorbed(steps_.size(), 0);
  for (size_t i = 0; i < steps_.size(); ++i) {
    if (steps_[i].kind != PrimKind::SiLU) continue;
    const int c = steps_[i].inputs[0];
    Step& conv = steps_[idx(c)];
    if (!is_conv(conv.kind) || conv.epilogue != k::ConvEpilogue::None || r[idx(c)].size() != 1 || is_output(c))
      continue;
    conv.epilogue = k::ConvEpilogue::SiLU;
    absorbed[i] = 1;
  }
  compact(absorbed);
}

// A DeformConv's offsets (input 1) are a channel slice of the conv that predicts them (with the mask:
// the sigmoid of another slice of it, DCNv2).
void InferModel::mark_offset_convs() {
  for (const Step& d : steps_) {
    if (d.kind != PrimKind::DeformConv || d.inputs.size() < 2) continue;
    const Step& slice = steps_[idx(d.inputs[1])];
    if (slice.kind == PrimKind::Slice && steps_[idx(slice.inputs[0])].kind == PrimKind::Conv)
      steps_[idx(slice.inputs[0])].offsets = true;
  }
}

// Convs with BN folded and SiLU in the epilogue, and the convs predicting the deformable convs'
// offsets (plain conv + bias: their int8 epilogue is the dequantization and the bias alone).
bool InferModel::int8_candidate(const Step& s) const {
  return is_conv(s.kind) && (s.epilogue == k::ConvEpilogue::SiLU || s.offsets) && (s.quant || s.w.defined());
}

// The table's convs: each must be a candidate (BN folded and SiLU in the epilogue, or an offset
// conv); int8 weights packed for the int8 GEMM once, here.
void InferModel::quantize_convs() {
  for (Step& s : steps_) {
    if (!s.quant) continue;
    NN_CHECK(int8_candidate(s), "InferModel: int8 conv " + s.weight +
                                    " is not a conv + BatchNorm + SiLU nor a deformable conv's offset conv: only "
                                    "those run on the int8 path");
    s.int8 = std::make_shared<const k::Int8ConvWeights>(s.quant->q, s.quant->scale, opt_.int8_kernel);
    if (s.kind == PrimKind::DeformConv) s.w = s.int8->dequantized();  // deform_conv2d's shapes and checks
  }
}

std::vector<Int8Candidate> InferModel::int8_candidates() const {
  std::vector<Int8Candidate> c;
  for (size_t i = 0; i < steps_.size(); ++i)
    if (int8_candidate(steps_[i]) && !steps_[i].quant)
      c.push_back({static_cast<int>(i), steps_[i].weight, steps_[i].w, steps_[i].b,
                   steps_[i].kind == PrimKind::DeformConv, steps_[i].offsets});
  return c;
}

int InferModel::int8_convs() const {
  int n = 0;
  for (const Step& s : steps_) n += s.int8 != nullptr;
  return n;
}

// Float32 weights packed for the GEMM kernel; y = a + h with h a k>1 conv read by this Add alone and
// a computed before h: h's epilogue adds a (bit-identical: the same sum, on each tile in cache).
void InferModel::pack_and_fuse_adds() {
  const auto r = readers();
  for (size_t i = 0; i < steps_.size(); ++i) {
    Step& s = steps_[i];
    if (opt_.dtype == nn::DType::F32 && is_conv(s.kind) && !s.int8)
      s.packed = std::make_shared<const k::PackedConvWeights>(s.w, 1);
    if (s.kind != PrimKind::Add || s.inputs.size() != 2) continue;
    for (int side = 0; side < 2; ++side) {
      const int h = s.inputs[idx(side)], a = s.inputs[idx(1 - side)];
      Step& conv = steps_[idx(h)];
      // (not a 1x1 conv: those may run before an upsampling, see run_nodes)
      if (conv.kind == PrimKind::Conv && conv.k > 1 && r[idx(h)].size() == 1 && !is_output(h) && a < h &&
          conv.fused_add < 0) {
        conv.fused_add = static_cast<int>(i);
        break;
      }
    }
  }
}

bool InferModel::pointwise(const Step& s) const {
  return s.kind == PrimKind::Conv && s.k == 1 && s.s == 1 && s.p == 0 && s.fused_add < 0;
}

std::vector<int> InferModel::fused_add_producers() const {
  std::vector<int> p(graph_.nodes.size(), -1);
  for (const Step& s : steps_)
    if (s.fused_add >= 0) p[idx(steps_[idx(s.fused_add)].node)] = s.node;
  return p;
}

int InferModel::fused_adds() const {
  int n = 0;
  for (const Step& s : steps_) n += s.fused_add >= 0;
  return n;
}

int InferModel::fused_producer(const Step& add, int add_index, const std::vector<char>& is_wanted) const {
  for (int h : add.inputs)
    if (steps_[idx(h)].fused_add == add_index && !is_wanted[idx(h)]) return h;
  return -1;
}

std::vector<Tensor> InferModel::run(nn::Context& ctx, const Tensor& x_in, InferStats* stats) const {
  return run_nodes(ctx, x_in, graph_.outputs, stats);
}

std::vector<Tensor> InferModel::run_observed(nn::Context& ctx, const Tensor& x, const StepInputObserver& observer) const {
  return run_nodes(ctx, x, graph_.outputs, nullptr, &observer);
}

// One step's kernel (Upsample, Add and Input are handled by run_nodes).
Tensor InferModel::run_step(nn::Context& ctx, size_t i, const std::vector<Tensor>& act,
                            const std::vector<char>& is_wanted, const StepInputObserver* observer) const {
  const Step& S = steps_[i];
  auto in = [&](size_t j) -> const Tensor& { return act[idx(S.inputs[j])]; };
  switch (S.kind) {
    case PrimKind::Conv: {
      if (observer && int8_candidate(S)) (*observer)(static_cast<int>(i), in(0));
      k::ConvFusion f;
      f.packed = S.packed.get();
      if (S.fused_add >= 0 && !is_wanted[i]) {  // the shortcut of the Add after it, unless this conv was asked for
        const Step& add = steps_[idx(S.fused_add)];
        f.residual = &act[idx(add.inputs[0] == static_cast<int>(i) ? add.inputs[1] : add.inputs[0])];
      }
      // x (B,C,H,W) float, quantized to u8 by the int8 conv itself; w (OC,C,k,k) int8, packed at load
      if (S.int8)
        return k::conv2d_int8(ctx, in(0), *S.int8, S.b, S.quant->input, strided<nn::Conv2dParams>(S), S.epilogue,
                              f.residual);
      return k::conv2d(ctx, in(0), S.w, S.b, strided<nn::Conv2dParams>(S), S.epilogue, f);
    }
    case PrimKind::DeformConv: {
      if (observer && int8_candidate(S)) (*observer)(static_cast<int>(i), in(0));
      k::ConvFusion f;
      f.packed = S.packed.get();
      if (S.int8) f.int8 = S.int8.get(), f.int8_input = S.quant->input;  // the sampling stays float
      return k::deform_conv2d(ctx, in(0), in(1), S.inputs.size() > 2 ? in(2) : Tensor(), S.w, S.b,
                              strided<nn::DeformConv2dParams>(S), S.epilogue, f);
    }
    case PrimKind::BatchNorm:
      return k::batch_norm2d_eval(ctx, in(0), S.bn_g, S.bn_b, S.bn_m, S.bn_v, nn::BatchNormParams{kBnEps, kBnMomentum});
    case PrimKind::SiLU: return k::unary(ctx, in(0), nn::UnaryOp::SiLU);
    case PrimKind::Sigmoid: return k::unary(ctx, in(0), nn::UnaryOp::Sigmoid);
    case PrimKind::Slice: return in(0).slice(1, S.start, S.end);  // a view
    case PrimKind::GlobalAvgPool: return k::spatial_mean(ctx, in(0));  // planes split over threads
    case PrimKind::Linear: return k::linear(ctx, in(0), S.w, S.b);
    case PrimKind::ScaleChannels: {
      const Tensor& s = in(1);
      return k::binary(ctx, in(0), s.view({s.size(0), s.size(1), 1, 1}), nn::BinaryOp::Mul);
    }
    case PrimKind::ChannelMeanMax: return k::channel_mean_max(ctx, in(0));  // one parallel pass
    case PrimKind::Mul: return k::binary(ctx, in(0), in(1), nn::BinaryOp::Mul);
    case PrimKind::MaxPool: return k::max_pool2d(ctx, in(0), nn::Pool2dParams{{S.k, S.k}, {1, 1}, {S.p, S.p}});
    case PrimKind::Concat: {
      std::vector<Tensor> xs;
      for (size_t j = 0; j < S.inputs.size(); ++j) xs.push_back(in(j));
      return k::concat(ctx, xs, 1);
    }
    case PrimKind::Add: return k::binary(ctx, in(0), in(1), nn::BinaryOp::Add);
    case PrimKind::Input:
    case PrimKind::Upsample:
    case PrimKind::count: break;
  }
  NN_CHECK(false, std::string("InferModel: no kernel for primitive ") + prim_kind_name(S.kind));
  return Tensor();
}

std::vector<Tensor> InferModel::run_nodes(nn::Context& ctx, const Tensor& x_in, const std::vector<int>& wanted_nodes,
                                          InferStats* stats, const StepInputObserver* observer) const {
  NN_CHECK(x_in.dim() == 4 && x_in.size(1) == 3, "model input must be (B,3,H,W), got " + x_in.str());
  NN_CHECK(x_in.size(2) % 32 == 0 && x_in.size(3) % 32 == 0,
           "model input " + x_in.str() + ": height and width must be multiples of 32");
  const Tensor x = x_in.to(opt_.dtype).contiguous();
  const size_t n_steps = steps_.size();
  std::vector<Tensor> act(n_steps);
  std::vector<int> last_use = last_use_;
  std::vector<char> is_wanted(n_steps, 0);
  std::vector<int> wanted;
  int last_needed = 0;
  for (int n : wanted_nodes) {
    NN_CHECK(n >= 0 && n < static_cast<int>(graph_.nodes.size()), "run_nodes: no node " + std::to_string(n));
    const int s = node_step_[idx(n)];
    wanted.push_back(s);
    last_needed = std::max(last_needed, s);
    is_wanted[idx(s)] = 1;
    last_use[idx(s)] = static_cast<int>(n_steps);  // keep requested outputs alive
  }
  InferStats local;
  InferStats& st = stats ? *stats : local;
  st = InferStats{};
  st.node_ms.assign(graph_.nodes.size(), 0.0);
  st.input_scales.assign(graph_.nodes.size(), 1);
  size_t live = 0;
  // Nearest upsampling commutes with 1x1 convs (+ SiLU): the seg branch's conv, up, conv, up, conv,
  // up, conv runs its convs at the lowest resolution and upsamples once at the end (8x less work
  // there). up[i] > 1: act[i] holds the tensor before an upsampling by up[i] still to be done;
  // a step defers so only when all its readers commute too and nobody asked for it.
  std::vector<int64_t> up(n_steps, 1);
  std::vector<char> alias(n_steps, 0);  // act[i] shares another step's tensor (bytes counted there)
  const bool commute = opt_.fuse_bn && opt_.fuse_layers;
  auto may_defer = [&](size_t i) {
    if (!commute || is_wanted[i] || consumers_[i].empty()) return false;
    for (int c : consumers_[i])
      if (steps_[idx(c)].kind != PrimKind::Upsample && !pointwise(steps_[idx(c)])) return false;
    return true;
  };
  auto bytes = [](const Tensor& t) { return t.defined() ? static_cast<size_t>(t.numel()) * nn::dtype_size(t.dtype()) : 0; };
  for (size_t i = 0; i <= idx(last_needed); ++i) {
    const Step& S = steps_[i];
    const auto t0 = std::chrono::steady_clock::now();
    const int64_t in_up = S.kind == PrimKind::Input ? 1 : up[idx(S.inputs[0])];
    for (int j : S.inputs)  // only upsamplings and 1x1 convs read a deferred upsampling (may_defer)
      NN_CHECK(up[idx(j)] == 1 || S.kind == PrimKind::Upsample || pointwise(S),
               "InferModel: step " + std::to_string(i) + " reads a deferred upsampling");
    switch (S.kind) {
      case PrimKind::Input: act[i] = x; break;
      case PrimKind::Upsample: {
        const Tensor& in = act[idx(S.inputs[0])];
        if (may_defer(i)) {
          // shares its input's tensor: counted once, unless the input is released right here
          // (an alias of an alias is not counted either; if another reader releases the input first,
          // the report undercounts this tensor until it is released: the peak is an estimate there)
          act[i] = in, up[i] = S.factor * in_up;
          alias[i] = alias[idx(S.inputs[0])] || last_use[idx(S.inputs[0])] != static_cast<int>(i);
          ++st.deferred_upsamplings;
        } else {
          act[i] = k::upsample_nearest(ctx, in, S.factor * in_up);
        }
        break;
      }
      case PrimKind::Add: {
        const int h = fused_producer(S, static_cast<int>(i), is_wanted);
        if (h >= 0) {  // the conv before computed the sum: hand its tensor over
          act[i] = std::move(act[idx(h)]);
          live -= bytes(act[i]);  // counted again below as act[i]
          act[idx(h)] = Tensor();  // empty, so its release after this step subtracts nothing
        } else {
          act[i] = run_step(ctx, i, act, is_wanted, observer);
        }
        break;
      }
      case PrimKind::Slice:
        act[i] = run_step(ctx, i, act, is_wanted, observer);
        alias[i] = 1;  // a view of its input
        break;
      default: act[i] = run_step(ctx, i, act, is_wanted, observer); break;
    }
    const size_t node = idx(S.node);
    st.input_scales[node] = std::max(st.input_scales[node], in_up);
    if (in_up > 1 && pointwise(S)) {  // this 1x1 conv ran before its input's upsampling
      if (may_defer(i)) up[i] = in_up;
      else act[i] = k::upsample_nearest(ctx, act[i], in_up);
    }
    st.node_ms[node] += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (!alias[i]) live += bytes(act[i]);
    st.peak_activation_bytes = std::max(st.peak_activation_bytes, live);
    for (int j : S.inputs)
      if (last_use[idx(j)] == static_cast<int>(i)) {
        if (!alias[idx(j)]) live -= bytes(act[idx(j)]);
        act[idx(j)] = Tensor();
      }
  }
  std::vector<Tensor> out;
  for (int s : wanted) out.push_back(act[idx(s)]);
  return out;
}

InferModel make_infer_model(const ModelFile& file, InferOptions opt) {
  opt.int8 = file.quant;
  return InferModel(file.graph, file.weights, opt);
}

}  // namespace aerolite
