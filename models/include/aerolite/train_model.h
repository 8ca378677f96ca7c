// Training executor of the AeroLite-MDNet graph: runs its primitive program (aerolite/program.h) as
// autograd ops, with trainable Vars and BN buffers. Links nn_autograd; the inference runtime (infer/)
// runs the same program without any of this.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "aerolite/graph.h"
#include "aerolite/program.h"
#include "aerolite/weights.h"
#include "nn/autograd.h"

namespace aerolite {

class TrainModel {
 public:
  // dt: F32 for training; F64 for numerical cross-checks.
  TrainModel(Graph g, const Weights& w, nn::DType dt = nn::DType::F32);
  TrainModel(const TrainModel&) = delete;  // prog_buffers_ point into buffers_
  TrainModel& operator=(const TrainModel&) = delete;

  // Runs the network; returns the outputs in graph order (det.0, det.1, det.2[, seg]).
  // training: BatchNorm uses batch statistics and updates the running buffers.
  // node_ms: when given, each graph node's forward wall time in ms (indexed like graph().nodes).
  std::vector<nn::Var> forward(nn::Context& ctx, const nn::Var& x, bool training, std::vector<double>* node_ms = nullptr);

  const Graph& graph() const { return graph_; }
  const Program& program() const { return prog_; }
  // Trainable parameters by name (state_dict order), and running statistics.
  const std::vector<std::pair<std::string, nn::Var>>& parameters() const { return params_; }
  std::map<std::string, nn::Tensor>& buffers() { return buffers_; }
  const nn::Var& param(const std::string& name) const;
  // Current weights and buffers (shared tensors, not copies).
  Weights state() const;
  void load_state(const Weights& w);  // copies values in; shapes are checked

 private:
  // One primitive as an autograd op (v: the values computed so far).
  nn::Var run_prim(nn::Context& ctx, size_t i, const std::vector<nn::Var>& v, bool training) const;

  Graph graph_;
  Program prog_;
  std::vector<nn::Var> prog_vars_;        // per Program::params entry: the trainable Var (or undefined)
  std::vector<nn::Tensor*> prog_buffers_;  // per Program::params entry: the running statistic (or null)
  // Per prim: a BatchNorm whose only reader is a SiLU, which in training runs as one fused op
  // (batch_norm2d_silu: one pass, the normalised values not kept for backward); that SiLU then
  // passes its input on.
  std::vector<char> bn_silu_, silu_done_;
  std::vector<int> last_use_;
  std::vector<std::pair<std::string, nn::Var>> params_;
  std::map<std::string, size_t> index_;
  std::map<std::string, nn::Tensor> buffers_;
};

}  // namespace aerolite
