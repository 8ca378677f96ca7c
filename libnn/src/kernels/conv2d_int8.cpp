// The int8 conv of the int8 inference path (nn/kernels.h): the input quantized to u8 once, then
// per cache-sized tile of output positions (and block of output channels, when there are few tiles
// for the threads: row_blocks, as conv2d) the int8 im2col (1x1 stride-1 convs: the quantized plane
// is the column matrix), the int8 GEMM into int32 and the epilogue while the tile is in cache:
//   y = float(acc - zero * row_sum[o]) * (x_scale * w_scale[o]) + bias[o], SiLU, + residual.
// The int32 sums are exact, so the result does not depend on the kernel, tiles or thread count.
#include <algorithm>
#include <cmath>
#include <string>

#include "conv_fusion_inl.h"
#include "im2col_inl.h"
#include "int8_conv_inl.h"
#include "math_inl.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {
void check_int8_conv_args(const Tensor& x, const Int8ConvWeights& w, const Tensor& bias, const Conv2dParams& p,
                          const Tensor* residual, const Shape& y_shape) {
  const Shape& ws = w.shape();
  NN_CHECK(x.dim() == 4 && x.dtype() == DType::F32, "conv2d_int8: input must be float32 (B,C,H,W), got " + x.str());
  NN_CHECK(p.groups == 1, "conv2d_int8: groups must be 1, got " + std::to_string(p.groups));
  NN_CHECK(ws[1] == x.size(1), "conv2d_int8: weight " + shape_str(ws) + " expects " + std::to_string(ws[1]) +
                                   " input channels, input is " + x.str());
  NN_CHECK(!bias.defined() || (bias.dim() == 1 && bias.size(0) == ws[0] && bias.dtype() == DType::F32),
           "conv2d_int8: bias " + bias.str() + " does not match weight " + shape_str(ws));
  NN_CHECK(p.stride[0] >= 1 && p.stride[1] >= 1 && p.dilation[0] >= 1 && p.dilation[1] >= 1 && p.padding[0] >= 0 &&
               p.padding[1] >= 0,
           "conv2d_int8: stride and dilation must be >= 1, padding >= 0");
  if (residual)
    NN_CHECK(residual->shape() == y_shape && residual->dtype() == DType::F32,
             "conv2d_int8: residual " + residual->str() + " must be " + shape_str(y_shape) + " float32");
}

}  // namespace

Int8Quant int8_quant_of_range(double lo, double hi) {
  lo = std::min(lo, 0.0), hi = std::max(hi, 0.0);
  Int8Quant q;
  if (!(hi > lo)) return q;  // all zero (or NaN): scale 1, zero point 0
  q.scale = static_cast<float>((hi - lo) / 255.0);
  q.zero = static_cast<int32_t>(std::lround(-lo / q.scale));
  q.zero = std::min(255, std::max(0, q.zero));
  return q;
}

void quantize_u8(Context& ctx, const float* x, int64_t n, Int8Quant q, uint8_t* out) {
  const float inv = 1.f / q.scale, zero = static_cast<float>(q.zero);
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
  for (int64_t i = 0; i < n; ++i) out[i] = quantize_one(x[i], inv, zero);
}

namespace {
std::vector<int8_t> int8_values(const Tensor& q) {
  const std::vector<double> v = q.to_vector();
  std::vector<int8_t> out(v.size());
  for (size_t i = 0; i < v.size(); ++i) {
    NN_CHECK(v[i] == std::nearbyint(v[i]) && v[i] >= -127 && v[i] <= 127,
             "Int8ConvWeights: weight " + q.str() + " value " + std::to_string(v[i]) + " at " + std::to_string(i) +
                 " is not an integer in [-127, 127]");
    out[i] = static_cast<int8_t>(v[i]);
  }
  return out;
}
}  // namespace

Int8ConvWeights::Int8ConvWeights(const Tensor& q, const Tensor& scale, Int8Kernel kernel)
    : shape_(q.shape()),
      q_(int8_values(q)),
      scale_(),
      packed_(q.dim() == 4 ? q.size(0) : 0, q.dim() == 4 ? q.numel() / q.size(0) : 0, q_.data(),
              q.dim() == 4 ? q.numel() / q.size(0) : 0, kernel) {
  NN_CHECK(q.dim() == 4, "Int8ConvWeights: weight must be (OC,C,KH,KW), got " + q.str());
  NN_CHECK(scale.dim() == 1 && scale.size(0) == q.size(0),
           "Int8ConvWeights: scale " + scale.str() + " must be (" + std::to_string(q.size(0)) + ") for weight " + q.str());
  for (double s : scale.to_vector()) {
    NN_CHECK(s > 0 && std::isfinite(s), "Int8ConvWeights: scale " + std::to_string(s) + " of weight " + q.str() +
                                            " must be positive");
    scale_.push_back(static_cast<float>(s));
  }
}

void Int8ConvWeights::quantize(const Tensor& w, Tensor* q, Tensor* scale) {
  NN_CHECK(w.dim() >= 2, "Int8ConvWeights::quantize: weight must be (OC,...), got " + w.str());
  const int64_t oc = w.size(0), per = w.numel() / oc;
  const std::vector<double> v = w.to_vector();
  std::vector<double> qv(v.size()), sv(static_cast<size_t>(oc));
  for (int64_t o = 0; o < oc; ++o) {
    double m = 0;
    for (int64_t i = 0; i < per; ++i) m = std::max(m, std::abs(v[static_cast<size_t>(o * per + i)]));
    const float s = m > 0 ? static_cast<float>(m / 127.0) : 1.f;
    sv[static_cast<size_t>(o)] = s;
    for (int64_t i = 0; i < per; ++i) {
      const size_t at = static_cast<size_t>(o * per + i);
      qv[at] = std::min(127.0, std::max(-127.0, std::nearbyint(v[at] / s)));
    }
  }
  *q = Tensor::from_data(w.shape(), qv).to(DType::F32);
  *scale = Tensor::from_data({oc}, sv).to(DType::F32);
}

Tensor Int8ConvWeights::dequantized() const {
  const int64_t per = shape_numel(shape_) / shape_[0];
  std::vector<double> v(q_.size());
  for (size_t i = 0; i < q_.size(); ++i) v[i] = double(scale_[i / static_cast<size_t>(per)]) * q_[i];
  return Tensor::from_data(shape_, v).to(DType::F32);
}

// x (B,C,H,W) float32, w (OC,C,KH,KW) int8 packed, bias (OC), residual (B,OC,OH,OW) -> y (B,OC,OH,OW)
Tensor conv2d_int8(Context& ctx, const Tensor& x_in, const Int8ConvWeights& w, const Tensor& bias_in, Int8Quant xq,
                   const Conv2dParams& p, ConvEpilogue ep, const Tensor* residual) {
  const Shape& ws = w.shape();
  NN_CHECK(x_in.dim() == 4, "conv2d_int8: input must be (B,C,H,W), got " + x_in.str());
  const int64_t B = x_in.size(0), C = x_in.size(1), H = x_in.size(2), W = x_in.size(3);
  const int64_t OC = ws[0], KH = ws[2], KW = ws[3];
  const int64_t OH = conv_out_size(H, KH, p.stride[0], p.padding[0], p.dilation[0]);
  const int64_t OW = conv_out_size(W, KW, p.stride[1], p.padding[1], p.dilation[1]);
  NN_CHECK(OH > 0 && OW > 0, "conv2d_int8: output would be empty for input " + x_in.str() + " and weight " + shape_str(ws));
  const Shape y_shape{B, OC, OH, OW};
  check_int8_conv_args(x_in, w, bias_in, p, residual, y_shape);
  const Tensor x = x_in.contiguous();
  const Tensor bias = bias_in.defined() ? bias_in.contiguous() : Tensor();
  const Tensor res = residual ? residual->contiguous() : Tensor();
  const int64_t K = C * KH * KW, N = OH * OW;
  const bool direct = KH == 1 && KW == 1 && p.stride[0] == 1 && p.stride[1] == 1 && p.padding[0] == 0 &&
                      p.padding[1] == 0;
  Tensor y = Tensor::empty(y_shape, DType::F32);
  ScratchScope scratch(ctx.scratch());
  uint8_t* qx = scratch.alloc<uint8_t>(static_cast<size_t>(x.numel()));  // qx (B,C,H,W) u8
  quantize_u8(ctx, x.data<float>(), x.numel(), xq, qx);
  const float* pb = bias.defined() ? bias.data<float>() : nullptr;
  const float* pr = res.defined() ? res.data<float>() : nullptr;
  float* py = y.data<float>();
  const int threads = ctx.threads();
  // tiles of one image's positions (as conv2d's, by the float tile budget), then (tile, row block) items
  const int64_t tile_n = std::min(N, tiling::column_tile_cap(K)), tiles = (N + tile_n - 1) / tile_n;
  const RowBlocks rb = row_blocks(threads, B * tiles, OC, 32);
  const int64_t items = B * tiles * rb.count;
  uint8_t* colbufs = direct ? nullptr : scratch.alloc<uint8_t>(static_cast<size_t>(threads * K * tile_n));
  int32_t* accbufs = scratch.alloc<int32_t>(static_cast<size_t>(threads * rb.step * tile_n));
  const auto pad = static_cast<uint8_t>(xq.zero);
#pragma omp parallel num_threads(threads) if (items > 1 && 2.0 * OC * N * K * B > tiling::kConvParallelMinFlops)
  {
    const int tid = team_thread();
    uint8_t* colbuf = colbufs ? colbufs + tid * K * tile_n : nullptr;
    int32_t* acc = accbufs + tid * rb.step * tile_n;
#pragma omp for schedule(static)
    for (int64_t it = 0; it < items; ++it) {
      const int64_t tile = it / rb.count, b = tile / tiles, n0 = (tile % tiles) * tile_n;
      const int64_t nt = std::min(tile_n, N - n0);
      const int64_t m0 = (it % rb.count) * rb.step, m1 = std::min(OC, m0 + rb.step);
      const uint8_t* xin = qx + b * C * H * W;  // qx (C, H, W) of image b
      const uint8_t* cols = direct ? xin + n0 : colbuf;  // columns (K, nt), leading dimension ldb
      const int64_t ldb = direct ? N : nt;
      if (!direct) im2col_tile<uint8_t>(xin, C, H, W, KH, KW, p, OH, OW, n0, nt, colbuf, -1, pad);
      gemm_s8u8_packed_rows(w.packed(), m0, m1 - m0, nt, cols, ldb, acc, nt);  // acc: rows [m0, m1)
      const int64_t at = b * OC * N + n0;  // y (B, OC, N): image b, column n0
      int8_epilogue(w, xq, pb, ep, m0, m1, nt, acc, pr ? pr + at : nullptr, py + at, N);
    }
  }
  return y;
}

}  // namespace nn::kernels
