// The primitive program: the AeroLite-MDNet graph lowered to primitive ops, the one place that says
// what every block computes.
//
// A Graph is a list of blocks (ConvBnAct, DeformBnAct, ChannelAttn, ...). Each block kind is defined
// once, in models/src/blocks.cpp, by its parameters (names, shapes, roles, in PyTorch state_dict order)
// and the primitive ops it computes from them. lower() turns the graph into that list of primitives;
// both executors run it: the training model (models/train_model.h: one autograd op per primitive)
// and the inference model (infer/: one kernel per primitive, after load-time fusion passes such as
// BN folding, SiLU in the conv epilogue, the shortcut add in the conv epilogue and deferred
// upsampling). Shapes and FLOPs are computed per primitive, so a new block brings them for free.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "aerolite/graph.h"
#include "nn/tensor.h"

namespace aerolite {

// X(name, printable name). A new primitive needs its case in both executors (train_model.cpp,
// infer_model.cpp) and in Program::shapes / Program::flops; the switches there have no default, so
// the compiler names a forgotten one (-Wswitch).
#define AEROLITE_PRIMS(X)                                                                             \
  X(Input, "input")                 /* the image (B,3,H,W)                                        */ \
  X(Conv, "conv2d")                 /* x (B,C,H,W), weight (OC,C,k,k)[, bias (OC)]                */ \
  X(DeformConv, "deform_conv2d")    /* x, offset (B,2kk,OH,OW)[, mask (B,kk,OH,OW)], weight       */ \
  X(BatchNorm, "batch_norm2d")      /* x (B,C,H,W); weight, bias, running_mean, running_var (C)   */ \
  X(SiLU, "silu")                   /* elementwise                                                */ \
  X(Sigmoid, "sigmoid")             /* elementwise                                                */ \
  X(Slice, "slice")                 /* channels [start, end)                                      */ \
  X(GlobalAvgPool, "global_avg_pool") /* (B,C,H,W) -> (B,C): mean over H, W                       */ \
  X(Linear, "linear")               /* (B,C) -> (B,OC); weight (OC,C), bias (OC)                  */ \
  X(ScaleChannels, "scale_channels") /* x (B,C,H,W) * s (B,C) per channel                         */ \
  X(ChannelMeanMax, "channel_mean_max") /* (B,C,H,W) -> (B,2,H,W): cat(mean over C, max over C)   */ \
  X(Mul, "mul")                     /* x (B,C,H,W) * a (B,1,H,W), broadcast over channels         */ \
  X(MaxPool, "max_pool2d")          /* kernel k, stride 1, padding p                              */ \
  X(Upsample, "upsample_nearest")   /* nearest, by factor                                         */ \
  X(Concat, "concat")               /* along channels, inputs in order                            */ \
  X(Add, "add")                     /* elementwise, same shapes                                   */

enum class PrimKind : uint8_t {
#define AEROLITE_PRIM_ENUM(name, text) name,
  AEROLITE_PRIMS(AEROLITE_PRIM_ENUM)
#undef AEROLITE_PRIM_ENUM
      count
};
const char* prim_kind_name(PrimKind k);

// One primitive op. Value i of a program is the output of prims[i].
struct Prim {
  PrimKind kind = PrimKind::Input;
  std::vector<int> inputs;  // value indices, all < this prim's own
  std::vector<int> params;  // indices into Program::params: Conv {weight[, bias]}, DeformConv {weight},
                            // BatchNorm {weight, bias, running_mean, running_var}, Linear {weight, bias}
  int64_t k = 1, s = 1, p = 0;  // Conv, DeformConv, MaxPool: kernel, stride, padding
  int64_t start = 0, end = 0;   // Slice: channels [start, end)
  int64_t factor = 1;           // Upsample
  int node = -1;                // the graph node (block) this primitive belongs to
};

struct Program {
  std::vector<Prim> prims;             // topological order; prims[0] is the Input
  std::vector<ParamSpec> params;       // in declaration (per block: state_dict) order
  std::vector<int> node_value;         // per graph node, the value holding the node's output
  std::vector<std::vector<int>> node_params;  // per graph node, its params (indices into params)
  std::vector<int> outputs;            // values of the graph outputs (det.0, det.1, det.2[, seg])

  // Output shape of every value for an input of (batch, 3, h, w); h, w multiples of 32.
  std::vector<nn::Shape> shapes(int64_t batch, int64_t h, int64_t w) const;
  // Floating-point operations (multiply and add counted separately) of every primitive, given the
  // shapes above. Deformable conv counts bilinear sampling (8 per sampled value: 4 weights x 4 taps,
  // minus shared terms, plus the mask) and the GEMM; elementwise activations and slices count 0.
  std::vector<double> flops(const std::vector<nn::Shape>& shapes) const;
  // Per value, the prims that read it.
  std::vector<std::vector<int>> consumers() const;
  // Per value, the index of its last reader (outputs: prims.size(), so they are never released).
  std::vector<int> last_use() const;
};

// The graph lowered to primitives through each node's block definition (blocks.cpp).
Program lower(const Graph& g);

// Emits the primitives of one block: what a block definition uses. Parameters are declared first, in
// PyTorch's state_dict order (param(), bn()), then referenced by the ops.
class BlockEmitter {
 public:
  BlockEmitter(Program& prog, const Graph& g, int node) : prog_(prog), g_(g), node_(node) {}
  const Node& node() const;
  int input(size_t i) const;  // the value of the node's i-th input
  int image();                // the Input block's primitive

  int param(const std::string& name, nn::Shape shape, ParamRole role, bool zero_init = false);
  struct Bn {
    int weight, bias, mean, var;
  };
  Bn bn(const std::string& prefix, int64_t c);  // prefix.weight, .bias, .running_mean, .running_var

  int conv(int x, int weight, int bias, int64_t k, int64_t s, int64_t p);  // bias -1: none
  int deform_conv(int x, int offset, int mask, int weight, int64_t k, int64_t s, int64_t p);  // mask -1: none
  int batch_norm(int x, const Bn& bn);
  int silu(int x) { return unary(PrimKind::SiLU, x); }
  int sigmoid(int x) { return unary(PrimKind::Sigmoid, x); }
  int slice(int x, int64_t start, int64_t end);
  int global_avg_pool(int x) { return unary(PrimKind::GlobalAvgPool, x); }
  int linear(int x, int weight, int bias);
  int scale_channels(int x, int s) { return binary(PrimKind::ScaleChannels, x, s); }
  int channel_mean_max(int x) { return unary(PrimKind::ChannelMeanMax, x); }
  int mul(int x, int a) { return binary(PrimKind::Mul, x, a); }
  int max_pool(int x, int64_t k, int64_t p);
  int upsample(int x, int64_t factor);
  int concat(std::vector<int> xs);
  int add(int a, int b) { return binary(PrimKind::Add, a, b); }

 private:
  int emit(Prim p);
  int unary(PrimKind k, int x);
  int binary(PrimKind k, int a, int b);
  Program& prog_;
  const Graph& g_;
  int node_;
};

// A block kind's definition (models/src/blocks.cpp): its name in layer tables, and the function that
// declares its parameters and emits its primitives, returning the block's output value.
struct BlockDef {
  const char* name;
  int (*lower)(BlockEmitter&);
};
const BlockDef& block_def(NodeKind k);

}  // namespace aerolite
