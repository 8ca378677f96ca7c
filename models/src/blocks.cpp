// Every block kind, defined once: its parameters (names, shapes and roles, declared in PyTorch's
// state_dict order so the weight files match tests/reference/aerolite-mdnet-tensors.txt) and the
// primitive ops it computes from them. The training and the inference executor both run what these
// functions emit (aerolite/program.h); neither knows a block. docs/ADDING_A_BLOCK.md walks through
// adding one.
#include <array>

#include "aerolite/program.h"

namespace aerolite {

namespace {

// The image (B,3,H,W).
int input_block(BlockEmitter& e) { return e.image(); }

// Conv(c1,c2,k,s,p): Conv2d (no bias) -> BatchNorm2d -> SiLU.
// name.conv.weight (c2,c1,k,k), name.bn.{weight,bias,running_mean,running_var} (c2)
int conv_bn_act(BlockEmitter& e) {
  const Node& n = e.node();
  const int w = e.param(n.name + ".conv.weight", {n.c2, n.c1, n.k, n.k}, ParamRole::ConvWeight);
  const BlockEmitter::Bn bn = e.bn(n.name + ".bn", n.c2);
  return e.silu(e.batch_norm(e.conv(e.input(0), w, -1, n.k, n.s, n.p), bn));
}

// nn.Conv2d(c1,c2,1) with bias, no activation (the detection and segmentation outputs).
// name.weight (c2,c1,k,k), name.bias (c2)
int conv_bias(BlockEmitter& e) {
  const Node& n = e.node();
  const int w = e.param(n.name + ".weight", {n.c2, n.c1, n.k, n.k}, ParamRole::ConvWeight);
  const int b = e.param(n.name + ".bias", {n.c2}, ParamRole::ConvBias);
  return e.conv(e.input(0), w, b, n.k, n.s, n.p);
}

// DCNv2 (modulated) or DCNv1: om = offset conv(x); offsets = om[:2kk]; mask = sigmoid(om[2kk:3kk]);
// deform_conv2d(x, offsets, mask, weight) -> BatchNorm2d -> SiLU.
// name.weight (c2,c1,k,k), name.offset.weight ((3|2)kk,c1,k,k), name.offset.bias, name.bn.* (c2)
int deform_bn_act(BlockEmitter& e) {
  const Node& n = e.node();
  const int64_t kk = n.k * n.k, om_c = (n.modulated ? 3 : 2) * kk;
  const int w = e.param(n.name + ".weight", {n.c2, n.c1, n.k, n.k}, ParamRole::ConvWeight);
  // the offsets start at zero: the layer begins as a plain conv (SPEC section 1)
  const int ow = e.param(n.name + ".offset.weight", {om_c, n.c1, n.k, n.k}, ParamRole::ConvWeight, true);
  const int ob = e.param(n.name + ".offset.bias", {om_c}, ParamRole::ConvBias, true);
  const BlockEmitter::Bn bn = e.bn(n.name + ".bn", n.c2);
  const int x = e.input(0);
  const int om = e.conv(x, ow, ob, n.k, n.s, n.p);
  const int offsets = e.slice(om, 0, 2 * kk);
  const int mask = n.modulated ? e.sigmoid(e.slice(om, 2 * kk, 3 * kk)) : -1;
  return e.silu(e.batch_norm(e.deform_conv(x, offsets, mask, w, n.k, n.s, n.p), bn));
}

// Channel attention: s = sigmoid(fc(GAP(y))) (B,C); y * s. name.fc.weight (c,c), name.fc.bias (c)
int channel_attn(BlockEmitter& e) {
  const Node& n = e.node();
  const int w = e.param(n.name + ".fc.weight", {n.c1, n.c1}, ParamRole::LinearWeight);
  const int b = e.param(n.name + ".fc.bias", {n.c1}, ParamRole::LinearBias);
  const int y = e.input(0);
  return e.scale_channels(y, e.sigmoid(e.linear(e.global_avg_pool(y), w, b)));
}

// Spatial attention: v = cat(mean_c z, max_c z) (B,2,H,W); z * sigmoid(conv1x1(v)).
// name.conv.weight (1,2,1,1), no bias
int spatial_attn(BlockEmitter& e) {
  const Node& n = e.node();
  const int w = e.param(n.name + ".conv.weight", {1, 2, 1, 1}, ParamRole::ConvWeight);
  const int z = e.input(0);
  return e.mul(z, e.sigmoid(e.conv(e.channel_mean_max(z), w, -1, 1, 1, 0)));
}

int max_pool(BlockEmitter& e) { return e.max_pool(e.input(0), e.node().k, e.node().p); }
int upsample(BlockEmitter& e) { return e.upsample(e.input(0), 2); }
int concat(BlockEmitter& e) {
  std::vector<int> xs;
  for (size_t i = 0; i < e.node().inputs.size(); ++i) xs.push_back(e.input(i));
  return e.concat(std::move(xs));
}
int add(BlockEmitter& e) { return e.add(e.input(0), e.input(1)); }

// Indexed by NodeKind, in AEROLITE_BLOCKS order (checked below).
struct Entry {
  NodeKind kind;
  BlockDef def;
};
constexpr std::array<Entry, static_cast<size_t>(NodeKind::count)> kBlocks{{
    {NodeKind::Input, {"Input", input_block}},
    {NodeKind::ConvBnAct, {"Conv", conv_bn_act}},
    {NodeKind::ConvBias, {"Conv2d", conv_bias}},
    {NodeKind::DeformBnAct, {"DeformConv", deform_bn_act}},
    {NodeKind::ChannelAttn, {"ChannelAttention", channel_attn}},
    {NodeKind::SpatialAttn, {"SpatialAttention", spatial_attn}},
    {NodeKind::MaxPool, {"MaxPool", max_pool}},
    {NodeKind::Upsample, {"Upsample", upsample}},
    {NodeKind::Concat, {"Concat", concat}},
    {NodeKind::Add, {"Add", add}},
}};

constexpr bool table_in_order() {
  for (size_t i = 0; i < kBlocks.size(); ++i)
    if (static_cast<size_t>(kBlocks[i].kind) != i || kBlocks[i].def.lower == nullptr) return false;
  return true;
}
static_assert(table_in_order(), "kBlocks: one entry per NodeKind, in AEROLITE_BLOCKS order");

}  // namespace

const BlockDef& block_def(NodeKind k) {
  const auto i = static_cast<size_t>(k);
  NN_CHECK(i < kBlocks.size(), "block_def: no block kind " + std::to_string(i));
  return kBlocks[i].def;
}

const char* node_kind_name(NodeKind k) {
  const auto i = static_cast<size_t>(k);
  return i < kBlocks.size() ? kBlocks[i].def.name : "?";
}

}  // namespace aerolite
