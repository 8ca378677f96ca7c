// Tensor kernels: the numerical work of every op, forward and backward, with no autograd.
//
// Forward kernels live in nn_core (the inference library links them); backward kernels live in
// nn_autograd. Kernels accept any layout (they call contiguous() where they need dense data) and
// return fresh contiguous tensors. All run in float32 and float64.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "nn/context.h"
#include "nn/gemm.h"
#include "nn/gemm_int8.h"
#include "nn/tensor.h"

namespace nn {

// ---- typed parameter structs ----------------------------------------------------------------
struct Conv2dParams {
  std::array<int64_t, 2> stride{1, 1};
  std::array<int64_t, 2> padding{0, 0};
  std::array<int64_t, 2> dilation{1, 1};
  int64_t groups = 1;
};

struct DeformConv2dParams {
  std::array<int64_t, 2> stride{1, 1};
  std::array<int64_t, 2> padding{0, 0};
  std::array<int64_t, 2> dilation{1, 1};
};

struct Pool2dParams {
  std::array<int64_t, 2> kernel{2, 2};
  std::array<int64_t, 2> stride{2, 2};
  std::array<int64_t, 2> padding{0, 0};
};

struct BatchNormParams {
  double eps = 1e-3;       // YOLOv5 / AeroLite default
  double momentum = 0.03;  // running = (1 - momentum) * running + momentum * batch
};

enum class UnaryOp { Neg, Exp, Log, Sigmoid, SiLU, ReLU, Atan, Pow, Clamp, Affine };
// Scalar arguments: Pow: a = exponent; Clamp: [a, b]; Affine: y = a * x + b.
struct UnaryArgs {
  double a = 0;
  double b = 0;
};

enum class BinaryOp { Add, Sub, Mul, Div };

namespace kernels {

// ---- elementwise ----------------------------------------------------------------------------
Tensor unary(Context& ctx, const Tensor& x, UnaryOp op, UnaryArgs args = {});
// gx = gy * d op(x) / dx; y is the forward output (used by sigmoid / exp).
Tensor unary_backward(Context& ctx, const Tensor& x, const Tensor& y, const Tensor& gy, UnaryOp op,
                      UnaryArgs args = {});
Tensor binary(Context& ctx, const Tensor& a, const Tensor& b, BinaryOp op);  // numpy broadcasting
// The attention backward's broadcasts without a full-size temporary. a, b (B,C,H,W) contiguous:
// sum of a*b over the dims where `shape` is 1, for shape (B,C,1,1) or (B,1,H,W) (float64 sums).
Tensor mul_sum_to(Context& ctx, const Tensor& a, const Tensor& b, const Shape& shape);
// x (B,C,1,1) or (B,1,H,W) broadcast to full (B,C,H,W), times scale. Both return an undefined
// Tensor for other shapes (the caller falls back to the general path).
Tensor broadcast_scaled(Context& ctx, const Tensor& x, const Shape& full, double scale);

// ---- reductions -------------------------------------------------------------------------------
// Empty `axes` reduces over all axes.
Tensor sum(const Tensor& x, std::vector<int64_t> axes, bool keepdim);
Tensor mean(const Tensor& x, std::vector<int64_t> axes, bool keepdim);
// Max over axes; when `argmax` is given it receives, for each output element, the flat index
// into x (row-major) of the first maximum, which the backward pass routes the gradient to.
Tensor max(const Tensor& x, std::vector<int64_t> axes, bool keepdim, std::vector<int64_t>* argmax = nullptr);
// inp (B,C,H,W) -> (B,2,H,W): channel 0 the mean over C, channel 1 the max over C, in one pass
// split over threads (spatial attention at inference); equal to concat(mean(x,{1}), max(x,{1})).
Tensor channel_mean_max(Context& ctx, const Tensor& x);
// inp (B,C,H,W) -> (B,C), the mean over H,W with the planes split over threads (channel
// attention at inference); equal to mean(x, {2,3}).
Tensor spatial_mean(Context& ctx, const Tensor& x);
Tensor softmax(const Tensor& x, int64_t axis);
Tensor log_softmax(const Tensor& x, int64_t axis);

// ---- shape ------------------------------------------------------------------------------------
Tensor concat(const std::vector<Tensor>& xs, int64_t axis);
// The same, with the copies split over the Context's threads (inference: concats of large maps).
Tensor concat(Context& ctx, const std::vector<Tensor>& xs, int64_t axis);
// x (N, ...) -> rows x[index[i]] (len(index), ...)
Tensor index_select(const Tensor& x, const std::vector<int64_t>& index);
// gx (N, ...) with gx[index[i]] += gy[i]
Tensor index_select_backward(const Tensor& gy, const Shape& x_shape, const std::vector<int64_t>& index);
// inp (B,C,H,W) -> (B,C,H*s,W*s)
Tensor upsample_nearest(const Tensor& x, int64_t scale);
Tensor upsample_nearest(Context& ctx, const Tensor& x, int64_t scale);  // rows split over threads
Tensor upsample_nearest_backward(const Tensor& gy, int64_t scale);
Tensor upsample_nearest_backward(Context& ctx, const Tensor& gy, int64_t scale);  // planes split over threads

// ---- pooling ------------------------------------------------------------------------------------
// inp (B,C,H,W); padding reads as -inf. `argmax` (optional) gets per-output flat input indices.
Tensor max_pool2d(Context& ctx, const Tensor& x, const Pool2dParams& p, std::vector<int64_t>* argmax = nullptr);
Tensor max_pool2d_backward(const Tensor& gy, const Shape& x_shape, const std::vector<int64_t>& argmax);

// ---- matmul / linear ------------------------------------------------------------------------------
// (M,K) x (K,N) or batched (B,M,K) x (B,K,N)
Tensor matmul(Context& ctx, const Tensor& a, const Tensor& b);
// x (N,in), w (out,in), bias (out) or undefined -> (N,out)
Tensor linear(Context& ctx, const Tensor& x, const Tensor& w, const Tensor& bias);

// ---- convolution ----------------------------------------------------------------------------------
// inp (B,C,H,W), weight (OC,C/G,KH,KW), bias (OC) or undefined -> (B,OC,OH,OW)
Tensor conv2d(Context& ctx, const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dParams& p);
// Inference epilogue fused into the conv: y = act(conv(x) + bias), applied to each output tile
// while it is still in cache (no second pass over the output, no extra tensor). No backward:
// the training path keeps the pre-activation for SiLU's gradient.
enum class ConvEpilogue { None, SiLU };

// Float conv (or deformable conv) weights packed for the GEMM kernel once, per group, when a model
// is loaded, instead of in every call (packing is a read and a write of every weight: a few ms per
// 640x640 frame). Keeps a reference to w, which must not change afterwards. Not copyable (the
// packed panels point into its own storage); hold it by pointer.
class PackedConvWeights {
 public:
  PackedConvWeights(const Tensor& w, int64_t groups);  // w (OC, C/G, KH, KW) float32
  PackedConvWeights(const PackedConvWeights&) = delete;
  PackedConvWeights& operator=(const PackedConvWeights&) = delete;
  const Tensor& weight() const { return w_; }
  int64_t groups() const { return static_cast<int64_t>(groups_.size()); }
  const PackedGemmA& group(int64_t g) const { return groups_[static_cast<size_t>(g)]; }

 private:
  Tensor w_;
  std::vector<float> storage_;
  std::vector<PackedGemmA> groups_;
};

// ---- int8 convolution (the int8 inference path: docs/PERFORMANCE.md, "Int8 inference") ----------
// Activations as unsigned 8-bit with a zero point, one (scale, zero) per tensor:
//   q = clamp(round_half_up(x / scale) + zero, 0, 255), x ~ scale * (q - zero); 0 is exact (q = zero).
struct Int8Quant {
  float scale = 1.f;
  int32_t zero = 0;
};
// x (n) float -> out (n) u8 (NaN -> 0), split over the context's threads.
void quantize_u8(Context& ctx, const float* x, int64_t n, Int8Quant q, uint8_t* out);
// The (scale, zero) of the range [lo, hi] (widened to hold 0): scale (hi - lo) / 255.
Int8Quant int8_quant_of_range(double lo, double hi);

// Conv weights as per-output-channel symmetric int8 (w ~ scale[o] * q, q in [-127, 127]), packed
// once for the int8 GEMM (nn/gemm_int8.h) when a model is loaded. Not copyable; hold it by pointer.
class Int8ConvWeights {
 public:
  // q (OC,C,KH,KW) float32 holding integers in [-127, 127]; scale (OC), positive.
  Int8ConvWeights(const Tensor& q, const Tensor& scale, Int8Kernel kernel = Int8Kernel::Auto);
  Int8ConvWeights(const Int8ConvWeights&) = delete;
  Int8ConvWeights& operator=(const Int8ConvWeights&) = delete;
  // The symmetric per-channel quantization of float weights w (OC,...): scale = max|w[o]| / 127
  // (1 for an all-zero channel), q = round(w / scale). Writes q (as float32) and scale (OC).
  static void quantize(const Tensor& w, Tensor* q, Tensor* scale);
  const Shape& shape() const { return shape_; }
  const std::vector<float>& scales() const { return scale_; }
  const PackedS8A& packed() const { return packed_; }
  Tensor dequantized() const;  // scale[o] * q, float32 (OC,C,KH,KW)

 private:
  Shape shape_;
  std::vector<int8_t> q_;
  std::vector<float> scale_;
  PackedS8A packed_;
};

// Inference-only fusions of conv2d and deform_conv2d; results equal the unfused sequence bit for bit.
struct ConvFusion {
  const PackedConvWeights* packed = nullptr;  // w packed at load time (must be built from this call's w)
  // deform_conv2d, float32: the GEMM on int8 (the int8 inference path): the sampled columns quantized
  // with int8_input (bilinear weights and the mask are in [0, 1], so a sampled value stays in the
  // input's range and 0), times int8 (w's shape), with conv2d_int8's epilogue. The sampling stays float.
  const Int8ConvWeights* int8 = nullptr;
  Int8Quant int8_input;
  const Tensor* residual = nullptr;  // y = epilogue(conv(x) + bias) + residual, residual shaped as y
                                     // (a bottleneck's shortcut, added to each tile in cache)
};

Tensor conv2d(Context& ctx, const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dParams& p,
              ConvEpilogue ep, const ConvFusion& fusion = {});
// y (B,OC,OH,OW) float32 = epilogue(xq.scale * w.scale[o] * sum (qx - xq.zero) * qw + bias[o]) (+ residual):
// x (B,C,H,W) float32 quantized with xq (zero padding is qx = xq.zero), int8 im2col (1x1 stride-1
// convs: the quantized plane itself), the int8 GEMM on cache-sized tiles, and the dequantization,
// bias, SiLU and the residual add on each tile in cache. Groups 1. bias (OC) or undefined.
Tensor conv2d_int8(Context& ctx, const Tensor& x, const Int8ConvWeights& w, const Tensor& bias, Int8Quant xq,
                   const Conv2dParams& p, ConvEpilogue ep, const Tensor* residual = nullptr);

struct Conv2dGrads {
  Tensor x, w, bias;
};
Conv2dGrads conv2d_backward(Context& ctx, const Tensor& x, const Tensor& w, const Tensor& gy,
                            const Conv2dParams& p, bool need_x, bool need_w, bool need_bias);

// Deformable conv, torchvision.ops.deform_conv2d semantics (one offset group, no weight groups).
// inp (B,C,H,W), offset (B,2*KH*KW,OH,OW) [channel 2i = dy, 2i+1 = dx of kernel tap i = ky*KW+kx],
// mask (B,KH*KW,OH,OW) or undefined (DCNv1), weight (OC,C,KH,KW), bias (OC) or undefined.
Tensor deform_conv2d(Context& ctx, const Tensor& x, const Tensor& offset, const Tensor& mask, const Tensor& w,
                     const Tensor& bias, const DeformConv2dParams& p, ConvEpilogue ep = ConvEpilogue::None,
                     const ConvFusion& fusion = {});
struct DeformConv2dGrads {
  Tensor x, offset, mask, w, bias;
};
DeformConv2dGrads deform_conv2d_backward(Context& ctx, const Tensor& x, const Tensor& offset, const Tensor& mask,
                                         const Tensor& w, const Tensor& gy, const DeformConv2dParams& p,
                                         bool need_bias);

// ---- batch norm ------------------------------------------------------------------------------------
// inp (B,C,H,W), gamma/beta/running stats (C). Training mode normalises with the batch statistics,
// updates running_mean/running_var in place (unbiased variance, as PyTorch) and saves the batch mean
// and 1/sqrt(var+eps) for backward.
// silu: y = silu(normalised x) in the same pass (the training executor's BN + SiLU; its backward is
// batch_norm2d_silu_backward, which recomputes the normalised values from x instead of keeping them).
Tensor batch_norm2d_train(Context& ctx, const Tensor& x, const Tensor& gamma, const Tensor& beta,
                          Tensor& running_mean, Tensor& running_var, const BatchNormParams& p,
                          Tensor* saved_mean, Tensor* saved_invstd, bool silu = false);
Tensor batch_norm2d_eval(Context& ctx, const Tensor& x, const Tensor& gamma, const Tensor& beta,
                         const Tensor& running_mean, const Tensor& running_var, const BatchNormParams& p);
struct BatchNormGrads {
  Tensor x, gamma, beta;
};
// Training: mean/invstd are the saved batch statistics; eval: the running statistics' mean and
// 1/sqrt(running_var+eps) (the normalisation is then an affine map with constant coefficients).
BatchNormGrads batch_norm2d_backward(Context& ctx, const Tensor& x, const Tensor& gamma, const Tensor& mean,
                                     const Tensor& invstd, const Tensor& gy, bool training);
// Backward of batch_norm2d_train(..., silu = true) from its input and saved batch statistics: the
// normalised z is recomputed exactly as the forward computed it, gz = gy * silu'(z) as the SiLU
// backward computes it, then the training-mode formula above: the gradients of the unfused pair.
BatchNormGrads batch_norm2d_silu_backward(Context& ctx, const Tensor& x, const Tensor& gamma, const Tensor& beta,
                                          const Tensor& mean, const Tensor& invstd, const Tensor& gy);

// ---- losses (elementwise parts; reductions are done by the ops) --------------------------------------
// Elementwise BCE with logits: -(pw*t*log s(x) + (1-t)*log(1-s(x))) * w. weight and pos_weight
// broadcast against x and may be undefined.
Tensor bce_with_logits(Context& ctx, const Tensor& x, const Tensor& t, const Tensor& weight, const Tensor& pos_weight);
Tensor bce_with_logits_backward(Context& ctx, const Tensor& x, const Tensor& t, const Tensor& weight, const Tensor& pos_weight,
                                const Tensor& gy);
// YOLOv5 FocalLoss, elementwise: bce * alpha_factor * (1 - p_t)^gamma.
Tensor focal_bce(Context& ctx, const Tensor& x, const Tensor& t, double gamma, double alpha);
Tensor focal_bce_backward(Context& ctx, const Tensor& x, const Tensor& t, double gamma, double alpha, const Tensor& gy);
// CIoU of box pairs (N,4) as (x,y,w,h) -> (N). detach_alpha: YOLOv5's alpha computed without grad.
Tensor ciou(const Tensor& box1, const Tensor& box2);
void ciou_backward(const Tensor& box1, const Tensor& box2, const Tensor& gy, bool detach_alpha, Tensor* g1,
                   Tensor* g2);
// Dice loss over (B,C,H,W) logits and binary targets: mean over included classes of
// 1 - (2*sum(p*t)+1)/(sum(p)+sum(t)+1), p = sigmoid(logits); a class is included if it has target
// pixels or any p > 0.5. Returns a 0-d tensor.
Tensor dice_loss(Context& ctx, const Tensor& logits, const Tensor& targets);
Tensor dice_loss_backward(Context& ctx, const Tensor& logits, const Tensor& targets, double gy);

}  // namespace kernels
}  // namespace nn
