// Training executor of the AeroLite-MDNet graph: autograd ops, trainable Vars, BN buffers.
// Links nn_autograd; the inference runtime (infer/) runs the same graph without any of this.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "aerolite/graph.h"
#include "aerolite/weights.h"
#include "nn/autograd.h"

namespace aerolite {

class TrainModel {
 public:
  // dt: F32 for training; F64 for numerical cross-checks.
  TrainModel(Graph g, const Weights& w, nn::DType dt = nn::DType::F32);

  // Runs the network; returns the outputs in graph order (det.0, det.1, det.2[, seg]).
  // training: BatchNorm uses batch statistics and updates the running buffers.
  // node_ms: when given, each graph node's forward wall time in ms (indexed like graph().nodes).
  std::vector<nn::Var> forward(nn::Context& ctx, const nn::Var& x, bool training, std::vector<double>* node_ms = nullptr);

  const Graph& graph() const { return graph_; }
  // Trainable parameters by name (state_dict order), and running statistics.
  const std::vector<std::pair<std::string, nn::Var>>& parameters() const { return params_; }
  std::map<std::string, nn::Tensor>& buffers() { return buffers_; }
  const nn::Var& param(const std::string& name) const;
  // Current weights and buffers (shared tensors, not copies).
  Weights state() const;
  void load_state(const Weights& w);  // copies values in; shapes are checked

 private:
  Graph graph_;
  std::vector<std::pair<std::string, nn::Var>> params_;
  std::map<std::string, size_t> index_;
  std::map<std::string, nn::Tensor> buffers_;
};

}  // namespace aerolite
