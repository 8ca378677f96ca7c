// Differentiable ops on Vars. Each one runs its forward kernel (nn/kernels.h) and, when gradients
// are needed, records its backward on the context's tape. The list of ops is nn/ops.def.
#pragma once

#include <string>
#include <vector>

#include "nn/autograd.h"
#include "nn/kernels.h"

namespace nn {

enum class Reduction { None, Mean, Sum };

// ---- elementwise (broadcasting for binary ops) ----
Var add(Context& ctx, const Var& a, const Var& b);
Var sub(Context& ctx, const Var& a, const Var& b);
Var mul(Context& ctx, const Var& a, const Var& b);
Var div(Context& ctx, const Var& a, const Var& b);
Var neg(Context& ctx, const Var& x);
Var exp(Context& ctx, const Var& x);
Var log(Context& ctx, const Var& x);
Var pow(Context& ctx, const Var& x, double p);
Var clamp(Context& ctx, const Var& x, double lo, double hi);
Var atan(Context& ctx, const Var& x);
Var affine(Context& ctx, const Var& x, double scale, double shift);  // scale * x + shift
Var sigmoid(Context& ctx, const Var& x);
Var silu(Context& ctx, const Var& x);
Var relu(Context& ctx, const Var& x);

// ---- reductions (empty axes: all) ----
Var sum(Context& ctx, const Var& x, std::vector<int64_t> axes = {}, bool keepdim = false);
Var mean(Context& ctx, const Var& x, std::vector<int64_t> axes = {}, bool keepdim = false);
Var max(Context& ctx, const Var& x, std::vector<int64_t> axes = {}, bool keepdim = false);
Var softmax(Context& ctx, const Var& x, int64_t axis);
Var log_softmax(Context& ctx, const Var& x, int64_t axis);

// ---- shape ----
Var reshape(Context& ctx, const Var& x, Shape shape);
Var permute(Context& ctx, const Var& x, std::vector<int64_t> order);
Var slice(Context& ctx, const Var& x, int64_t axis, int64_t start, int64_t end, int64_t step = 1);
Var concat(Context& ctx, const std::vector<Var>& xs, int64_t axis);
// x (N, ...) -> (len(index), ...); repeated indices accumulate in backward.
Var index_select(Context& ctx, const Var& x, const std::vector<int64_t>& index);
Var upsample_nearest(Context& ctx, const Var& x, int64_t scale);

// ---- layers ----
Var max_pool2d(Context& ctx, const Var& x, const Pool2dParams& p);
// inp (B,C,H,W), weight (OC,C/G,KH,KW), bias (OC) or undefined Var
Var conv2d(Context& ctx, const Var& x, const Var& w, const Var& bias, const Conv2dParams& p);
// offset (B,2*KH*KW,OH,OW), mask (B,KH*KW,OH,OW) or undefined Var for DCNv1
Var deform_conv2d(Context& ctx, const Var& x, const Var& offset, const Var& mask, const Var& w, const Var& bias,
                  const DeformConv2dParams& p);
// training: batch statistics, running stats updated in place; eval: running statistics.
Var batch_norm2d(Context& ctx, const Var& x, const Var& gamma, const Var& beta, Tensor& running_mean,
                 Tensor& running_var, const BatchNormParams& p, bool training);
// silu(batch_norm2d(..., training = true)) in one pass; backward recomputes the normalised values
// from x, so neither they nor the BN output are kept for it (one activation less per layer).
Var batch_norm2d_silu(Context& ctx, const Var& x, const Var& gamma, const Var& beta, Tensor& running_mean,
                      Tensor& running_var, const BatchNormParams& p);
Var linear(Context& ctx, const Var& x, const Var& w, const Var& bias);
Var matmul(Context& ctx, const Var& a, const Var& b);

// ---- losses (targets are constants) ----
// weight / pos_weight broadcast against x; undefined tensors mean 1.
Var bce_with_logits(Context& ctx, const Var& x, const Tensor& target, const Tensor& weight = Tensor(),
                    const Tensor& pos_weight = Tensor(), Reduction r = Reduction::Mean);
Var focal_bce(Context& ctx, const Var& x, const Tensor& target, double gamma = 1.5, double alpha = 0.25,
              Reduction r = Reduction::Mean);
// (N,4) x,y,w,h boxes -> (N) CIoU. detach_alpha = true is YOLOv5's (and the SPEC's) definition.
Var ciou(Context& ctx, const Var& box1, const Var& box2, bool detach_alpha = true);
Var dice_loss(Context& ctx, const Var& logits, const Tensor& targets);

// ---- registry ----
struct OpInfo {
  const char* name;
  const char* description;
};
const std::vector<OpInfo>& op_registry();

}  // namespace nn
