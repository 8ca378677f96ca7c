// Inference executor of the AeroLite-MDNet graph: runs its primitive program (aerolite/program.h)
// with plain nn_core kernels, no tape, no gradient buffers. The plan is built once, at load: the
// program's primitives as steps with their weights, rewritten by fusion passes (BatchNorm folded into
// the conv or deformable conv before it, SiLU into the conv's epilogue, float32 weights packed for the
// GEMM kernel, a bottleneck's shortcut add into the conv before it; for an int8 model the convs of its
// table on the int8 path). run() only executes that plan;
// it is const and keeps no state, so one InferModel may serve several threads at once.
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "aerolite/graph.h"
#include "aerolite/program.h"
#include "aerolite/quant.h"
#include "aerolite/weights.h"
#include "nn/context.h"
#include "nn/kernels.h"

namespace aerolite {

struct InferOptions {
  bool fuse_bn = true;  // false: run BatchNorm in eval mode as its own step (for cross-checks)
  // With fuse_bn: float32 conv weights packed for the GEMM kernel at load time, each bottleneck's
  // shortcut add done in the epilogue of the conv before it (bit-identical), and 1x1 convs run before
  // the nearest upsamplings that precede them (equal up to float rounding: the seg branch). false is
  // the reference executor: one kernel per primitive left after BN folding and SiLU-in-epilogue.
  bool fuse_layers = true;
  nn::DType dtype = nn::DType::F32;  // F64 for numerical cross-checks
  // An int8 model (aerolite/quant.h): the convs of the table run on the int8 path (needs fuse_bn and
  // float32); their float weights and BatchNorms need not be in the weights.
  std::shared_ptr<const QuantTable> int8;
  nn::Int8Kernel int8_kernel = nn::Int8Kernel::Auto;  // the int8 GEMM kernel (tests pin one)
};

// A conv the int8 path may run (aerolite-quantize calibrates and quantizes these): a conv or
// deformable conv with a BatchNorm folded in and SiLU in its epilogue, or the conv that predicts a
// deformable conv's offsets and mask (conv + bias). w, b: its folded float weights.
struct Int8Candidate {
  int step = -1;
  std::string weight;  // the conv's weight name
  nn::Tensor w, b;
  bool deformable = false;  // a deformable conv: only its GEMM can run on int8
  bool offsets = false;     // the conv that predicts a deformable conv's offsets and mask (no activation)
};
// Called with each candidate conv's input before it runs (calibration).
using StepInputObserver = std::function<void(int step, const nn::Tensor& x)>;

// What one run measured (returned, not kept in the model).
struct InferStats {
  std::vector<double> node_ms;         // wall time of every graph node in ms (nodes that did not run: 0)
  size_t peak_activation_bytes = 0;    // peak bytes of live activations (an estimate where views alias)
  int deferred_upsamplings = 0;        // upsamplings moved after the 1x1 convs that follow them
  // Per graph node, by how much its input was still to be upsampled (1: not at all): such a 1x1 conv
  // did 1/scale^2 of its nominal work (benchmarks count the work actually done).
  std::vector<int64_t> input_scales;
};

class InferModel {
 public:
  InferModel(Graph g, const Weights& w, InferOptions opt = {});

  // x (B,3,H,W) float32 in [0,1], H and W multiples of 32. Outputs in graph order
  // (det.0, det.1, det.2[, seg]); names in graph().output_names. stats: when given, filled for this run
  // (per-node times for profiles such as `aerolite-bench infer --profile`).
  std::vector<nn::Tensor> run(nn::Context& ctx, const nn::Tensor& x, InferStats* stats = nullptr) const;
  // The outputs of the given nodes (graph().nodes indices); stops after the last one needed.
  std::vector<nn::Tensor> run_nodes(nn::Context& ctx, const nn::Tensor& x, const std::vector<int>& nodes,
                                    InferStats* stats = nullptr, const StepInputObserver* observer = nullptr) const;
  // run() that shows every int8 candidate's input to the observer (a float model).
  std::vector<nn::Tensor> run_observed(nn::Context& ctx, const nn::Tensor& x, const StepInputObserver& observer) const;
  std::vector<Int8Candidate> int8_candidates() const;
  // How many convs run on the int8 path (0: a float model).
  int int8_convs() const;

  const Graph& graph() const { return graph_; }
  // How many Add nodes the conv before them computes in its epilogue (0 without fuse_layers), and
  // per node the conv node that computes it (-1: none) when its own output is not requested.
  int fused_adds() const;
  std::vector<int> fused_add_producers() const;
  // The plan: how many steps it runs (primitives left after the fusion passes) of how many.
  size_t plan_steps() const { return steps_.size(); }
  size_t program_prims() const { return prims_; }

 private:
  // One primitive of the plan, with what load time prepared for it.
  struct Step {
    PrimKind kind = PrimKind::Input;
    std::vector<int> inputs;  // step indices
    int node = -1;            // the graph node it belongs to
    int64_t k = 1, s = 1, p = 0, start = 0, end = 0, factor = 1;
    nn::Tensor w, b;                    // Conv, DeformConv (BatchNorm folded in), Linear; b may be undefined
    nn::Tensor bn_g, bn_b, bn_m, bn_v;  // BatchNorm left unfolded
    nn::kernels::ConvEpilogue epilogue = nn::kernels::ConvEpilogue::None;
    std::shared_ptr<const nn::kernels::PackedConvWeights> packed;  // w packed at load time
    int fused_add = -1;  // Conv: the Add step whose shortcut this conv's epilogue adds, or -1
    std::string weight;  // Conv, DeformConv: the weight's name
    const QuantConv* quant = nullptr;  // Conv on the int8 path: its table entry (w undefined, b folded)
    std::shared_ptr<const nn::kernels::Int8ConvWeights> int8;  // its weights packed at load time
    bool offsets = false;  // Conv: predicts the offsets (and mask) of a DeformConv (mark_offset_convs)
  };
  // The fusion passes over the plan (each drops the steps it absorbs; see compact()).
  void fold_batch_norms();
  void silu_into_epilogues();
  void quantize_convs();  // the int8 table's convs: int8 weights packed, the folded bias from the table
  void pack_and_fuse_adds();
  // Drops the steps marked in `absorbed` (each replaced by its first input) and renumbers.
  void compact(const std::vector<char>& absorbed);
  std::vector<std::vector<int>> readers() const;
  bool is_output(int step) const;
  bool pointwise(const Step& s) const;  // a 1x1 stride-1 conv (+ bias, + SiLU): commutes with upsampling
  // The conv whose epilogue computed this Add (see Step::fused_add), or -1.
  int fused_producer(const Step& add, int add_index, const std::vector<char>& is_wanted) const;
  nn::Tensor run_step(nn::Context& ctx, size_t i, const std::vector<nn::Tensor>& act,
                      const std::vector<char>& is_wanted, const StepInputObserver* observer) const;
  bool int8_candidate(const Step& s) const;
  void load_steps(const Program& prog, const Weights& w);
  void mark_offset_convs();

  Graph graph_;
  InferOptions opt_;
  std::vector<Step> steps_;
  size_t prims_ = 0;
  std::vector<int> node_step_;   // per graph node, the step holding its output
  std::vector<int> output_steps_;
  std::vector<int> last_use_;
  std::vector<std::vector<int>> consumers_;  // per step, the steps that read it
};

// The model of a file load_model_file read: opt with the file's int8 table when it has one.
InferModel make_infer_model(const ModelFile& file, InferOptions opt = {});

}  // namespace aerolite
