// The AeroLite-MDNet network as a flat graph of primitive layers.
//
// The architecture is defined once, here (build_graph), as a list of typed nodes with
// PyTorch-style parameter names. Two executors run the same graph: the training model
// (models/train_model.h: autograd ops, BatchNorm with batch statistics) and the inference model
// (infer/: plain kernels, BatchNorm folded into the conv weights). Neither re-describes the network.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "aerolite/model_config.h"
#include "nn/tensor.h"

namespace aerolite {

enum class NodeKind {
  Input,         // the image (B,3,H,W)
  ConvBnAct,     // Conv2d(no bias) -> BatchNorm2d -> SiLU     params: name.conv.weight, name.bn.*
  ConvBias,      // Conv2d with bias, no activation             params: name.weight, name.bias
  DeformBnAct,   // offset conv -> deform_conv2d -> BN -> SiLU  params: name.weight, name.offset.*, name.bn.*
  ChannelAttn,   // y * sigmoid(fc(GAP(y)))                     params: name.fc.weight, name.fc.bias
  SpatialAttn,   // z * sigmoid(conv1x1(cat(mean_c z, max_c z))) params: name.conv.weight
  MaxPool,       // max_pool2d(k, stride 1, pad k/2)
  Upsample,      // nearest x2
  Concat,        // along channels, inputs in order
  Add,           // elementwise sum of two inputs (bottleneck shortcut)
};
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
  bool trainable() const { return role != ParamRole::RunningMean && role != ParamRole::RunningVar; }
  // Weight decay applies to conv and linear weights only (SPEC section 3).
  bool decays() const { return role == ParamRole::ConvWeight || role == ParamRole::LinearWeight; }
};

struct Graph {
  ModelConfig config;
  std::vector<Node> nodes;            // topological order; node 0 is the input
  std::vector<int> outputs;           // det.0, det.1, det.2[, seg]
  std::vector<std::string> output_names;

  std::vector<ParamSpec> params() const;  // in PyTorch state_dict order
  int64_t trainable_parameters() const;
  // Output shape of every node for an input of (batch, 3, h, w).
  std::vector<nn::Shape> infer_shapes(int64_t batch, int64_t h, int64_t w) const;
  // Floating-point operations (multiply and add counted separately) of each node for that input.
  // Deformable conv counts its offset conv, bilinear sampling (8 per sampled value: 4 weights x
  // 4 taps, minus shared terms, plus the mask) and the main GEMM.
  std::vector<double> node_flops(const std::vector<nn::Shape>& shapes) const;
};

Graph build_graph(const ModelConfig& cfg);

// Batch-norm epsilon and momentum of every BN in the network (SPEC: eps 1e-3, momentum 0.03).
constexpr double kBnEps = 1e-3;
constexpr double kBnMomentum = 0.03;
constexpr std::array<int64_t, 3> kStrides{8, 16, 32};

}  // namespace aerolite
