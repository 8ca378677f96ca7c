// Inference executor of the AeroLite-MDNet graph: plain nn_core kernels, no tape, no gradient
// buffers. At load time BatchNorm is folded into the preceding conv (or deformable conv) weights
// and bias; activations are released as soon as their last consumer has run.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "aerolite/graph.h"
#include "aerolite/weights.h"
#include "nn/context.h"
#include "nn/kernels.h"

namespace aerolite {

struct InferOptions {
  bool fuse_bn = true;  // false: run BatchNorm in eval mode as its own step (for cross-checks)
  // With fuse_bn: float32 conv weights packed for the GEMM kernel at load time, each bottleneck's
  // shortcut add done in the epilogue of the conv before it (bit-identical), and 1x1 convs run before
  // the nearest upsamplings that precede them (equal up to float rounding: the seg branch). false is
  // the reference executor, one kernel per graph node.
  bool fuse_layers = true;
  nn::DType dtype = nn::DType::F32;  // F64 for numerical cross-checks
};

// run() and run_nodes() keep the last run's statistics in the object (peak bytes, deferred
// upsamplings, input scales): one InferModel must not run on two threads at once.
class InferModel {
 public:
  InferModel(Graph g, const Weights& w, InferOptions opt = {});

  // x (B,3,H,W) float32 in [0,1], H and W multiples of 32. Outputs in graph order
  // (det.0, det.1, det.2[, seg]); names in graph().output_names.
  // node_ms: when given, receives the wall time of every graph node in milliseconds (index = node;
  // nodes that did not run get 0), for profiles such as `aerolite-bench infer --profile`.
  std::vector<nn::Tensor> run(nn::Context& ctx, const nn::Tensor& x, std::vector<double>* node_ms = nullptr) const;
  // The outputs of the given nodes (graph().nodes indices); stops after the last one needed.
  std::vector<nn::Tensor> run_nodes(nn::Context& ctx, const nn::Tensor& x, const std::vector<int>& nodes,
                                    std::vector<double>* node_ms = nullptr) const;

  const Graph& graph() const { return graph_; }
  // Peak bytes of live activations in the last run (for memory reports).
  size_t last_peak_activation_bytes() const { return peak_bytes_; }
  // How many Add nodes the conv before them computes in its epilogue (0 without fuse_layers), and
  // per node the conv that computes it (-1: none) when its own output is not requested.
  int fused_adds() const;
  std::vector<int> fused_add_producers() const;
  // How many upsamplings the last run moved after the 1x1 convs that follow them.
  int last_deferred_upsamplings() const { return deferred_upsamplings_; }
  // Per node, by how much its input was still to be upsampled in the last run (1: not at all): such
  // a 1x1 conv did 1/scale^2 of its nominal work (benchmarks count the work actually done).
  const std::vector<int64_t>& last_input_scales() const { return input_scale_; }

 private:
  struct Layer {
    nn::Tensor w, b;            // folded conv (or deform) weight and bias; b may be undefined
    nn::Tensor ow, ob;          // deformable offset conv
    nn::Tensor bn_g, bn_b, bn_m, bn_v;  // unfused BatchNorm
    nn::Tensor fc_w, fc_b;      // channel attention
    std::shared_ptr<const nn::kernels::PackedConvWeights> packed_w, packed_ow;  // w, ow packed at load time
    int fused_add = -1;         // the Add node whose shortcut this conv's epilogue adds, or -1
  };
  static bool pointwise(const Node& n);  // a 1x1 stride-1 conv (+ bias, + SiLU): commutes with upsampling
  // The conv whose epilogue computed this Add (see Layer::fused_add), or -1.
  int fused_producer(const Node& add, int add_index, const std::vector<char>& is_wanted) const;
  Graph graph_;
  InferOptions opt_;
  std::vector<Layer> layers_;
  std::vector<int> last_use_;
  std::vector<std::vector<int>> consumers_;  // per node, the nodes that read it
  mutable size_t peak_bytes_ = 0;
  mutable int deferred_upsamplings_ = 0;
  mutable std::vector<int64_t> input_scale_;
};

}  // namespace aerolite
