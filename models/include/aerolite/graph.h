// The AeroLite-MDNet network as a flat graph of primitive layers.
//
// The architecture is defined once, here (build_graph), as a list of typed block nodes; what each
// block kind computes, and its PyTorch-style parameter names, is defined once in models/src/blocks.cpp
// (aerolite/program.h lowers the graph to primitive ops). Two executors run that program: the
// training model (models/train_model.h: autograd ops, BatchNorm with batch statistics) and the
// inference model (infer/: plain kernels, BatchNorm folded into the conv weights). Neither
// re-describes the network or a block.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "aerolite/model_config.h"
#include "nn/tensor.h"

namespace aerolite {

// The block kinds. Each is defined once in models/src/blocks.cpp (its parameters and the primitive
// ops it computes, see aerolite/program.h); the table there is checked against this enum at compile
// time, so a kind without a definition fails the build.
enum class NodeKind {
  Input,        // the image (B,3,H,W)
  ConvBnAct,    // Conv2d(no bias) -> BatchNorm2d -> SiLU
  ConvBias,     // Conv2d with bias, no activation
  DeformBnAct,  // offset conv -> deform_conv2d -> BN -> SiLU
  ChannelAttn,  // y * sigmoid(fc(GAP(y)))
  SpatialAttn,  // z * sigmoid(conv1x1(cat(mean_c z, max_c z)))
  MaxPool,      // max_pool2d(k, stride 1, pad k/2)
  Upsample,     // nearest x2
  Concat,       // along channels, inputs in order
  Add,          // elementwise sum of two inputs (bottleneck shortcut)
  count
};
// The kind's name in layer tables ("Conv", "DeformConv", ...).
const char* node_kind_name(NodeKind k);

struct Node {
  NodeKind kind = NodeKind::Input;
  std::string name;         // parameter prefix, e.g. "backbone.stage1.m.0.cv1"
  std::string module;       // top-level module for the layer table, e.g. "backbone.stage1"
  std::string module_type;  // e.g. "SCA_C3"
  std::vector<int> inputs;  // node indices
  int64_t c1 = 0, c2 = 0, k = 1, s = 1, p = 0;
  bool modulated = true;    // DeformBnAct
};

enum class ParamRole { ConvWeight, ConvBias, BnWeight, BnBias, RunningMean, RunningVar, LinearWeight, LinearBias };

struct ParamSpec {
  std::string name;
  nn::Shape shape;
  ParamRole role;
  bool zero_init = false;  // init_weights starts it at zero (deformable offsets: SPEC section 1)
  bool trainable() const { return role != ParamRole::RunningMean && role != ParamRole::RunningVar; }
  // Weight decay applies to conv and linear weights only (SPEC section 3).
  bool decays() const { return role == ParamRole::ConvWeight || role == ParamRole::LinearWeight; }
};

struct Graph {
  ModelConfig config;
  std::vector<Node> nodes;            // topological order; node 0 is the input
  std::vector<int> outputs;           // det.0, det.1, det.2[, seg]
  std::vector<std::string> output_names;

  // In PyTorch state_dict order (each block's own params as its definition declares them).
  std::vector<ParamSpec> params() const;
  int64_t trainable_parameters() const;
  // Output shape of every node for an input of (batch, 3, h, w).
  std::vector<nn::Shape> infer_shapes(int64_t batch, int64_t h, int64_t w) const;
  // Floating-point operations (multiply and add counted separately) of each node for that input:
  // the sum over its primitives (Program::flops).
  std::vector<double> node_flops(const std::vector<nn::Shape>& shapes) const;
};

Graph build_graph(const ModelConfig& cfg);

// Batch-norm epsilon and momentum of every BN in the network (SPEC: eps 1e-3, momentum 0.03).
constexpr double kBnEps = 1e-3;
constexpr double kBnMomentum = 0.03;
constexpr std::array<int64_t, 3> kStrides{8, 16, 32};

}  // namespace aerolite
