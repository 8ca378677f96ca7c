// Deformable conv forward (torchvision.ops.deform_conv2d): per image,
//   col = deform_im2col(x, offset, mask)   (C*KH*KW, OH*OW)
//   y   = W (OC, C*KH*KW) x col + bias
#include <algorithm>

#include "deform_inl.h"
#include "im2col_inl.h"
#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"

namespace nn::kernels {

namespace {
DeformGeom check_deform_args(const Tensor& x, const Tensor& offset, const Tensor& mask, const Tensor& w,
                             const Tensor& bias, const DeformConv2dParams& p) {
  NN_CHECK(x.dim() == 4, "deform_conv2d: input must be (B,C,H,W), got " + x.str());
  NN_CHECK(w.dim() == 4 && w.size(1) == x.size(1),
           "deform_conv2d: weight " + w.str() + " must be (OC," + std::to_string(x.size(1)) + ",KH,KW)");
  DeformGeom g{x.size(1), x.size(2), x.size(3), w.size(2), w.size(3), 0, 0, p};
  g.OH = conv_out_size(g.H, g.KH, p.stride[0], p.padding[0], p.dilation[0]);
  g.OW = conv_out_size(g.W, g.KW, p.stride[1], p.padding[1], p.dilation[1]);
  NN_CHECK(g.OH > 0 && g.OW > 0, "deform_conv2d: output would be empty for input " + x.str());
  const Shape off_shape{x.size(0), 2 * g.KH * g.KW, g.OH, g.OW};
  NN_CHECK(offset.shape() == off_shape,
           "deform_conv2d: offset " + offset.str() + " must be " + shape_str(off_shape));
  if (mask.defined()) {
    const Shape m_shape{x.size(0), g.KH * g.KW, g.OH, g.OW};
    NN_CHECK(mask.shape() == m_shape, "deform_conv2d: mask " + mask.str() + " must be " + shape_str(m_shape));
  }
  NN_CHECK(!bias.defined() || (bias.dim() == 1 && bias.size(0) == w.size(0)),
           "deform_conv2d: bias " + bias.str() + " does not match weight " + w.str());
  NN_CHECK(x.dtype() == w.dtype() && x.dtype() == offset.dtype() && (!mask.defined() || mask.dtype() == x.dtype()),
           "deform_conv2d: input, offset, mask and weight must share a dtype");
  return g;
}
}  // namespace

Tensor deform_conv2d(Context& ctx, const Tensor& x_in, const Tensor& off_in, const Tensor& mask_in,
                     const Tensor& w_in, const Tensor& bias, const DeformConv2dParams& p, ConvEpilogue ep) {
  const DeformGeom g = check_deform_args(x_in, off_in, mask_in, w_in, bias, p);
  Tensor x = x_in.contiguous(), off = off_in.contiguous(), w = w_in.contiguous();
  Tensor mask = mask_in.defined() ? mask_in.contiguous() : Tensor();
  const int64_t B = x.size(0), OC = w.size(0), KK = g.KH * g.KW, K = g.C * KK, N = g.OH * g.OW;
  Tensor y = Tensor::empty({B, OC, g.OH, g.OW}, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    ScratchScope scratch(ctx.scratch());
    T* col = scratch.alloc<T>(K * N);
    const Tensor bias_c = bias.defined() ? bias.contiguous() : Tensor();
    const T* pb = bias.defined() ? bias_c.data<T>() : nullptr;
    for (int64_t b = 0; b < B; ++b) {
      deform_im2col<T>(ctx, g, x.data<T>() + b * g.C * g.H * g.W, off.data<T>() + b * 2 * KK * N,
                       mask.defined() ? mask.data<T>() + b * KK * N : nullptr, col);
      T* yb = y.data<T>() + b * OC * N;
      if (pb)
        for (int64_t o = 0; o < OC; ++o)
          for (int64_t i = 0; i < N; ++i) yb[o * N + i] = pb[o];
      gemm<T>(ctx, false, false, OC, N, K, T(1), w.data<T>(), K, col, N, pb ? T(1) : T(0), yb, N);
      if (ep == ConvEpilogue::SiLU) silu_inplace(ctx, yb, OC * N);
    }
  });
  return y;
}

}  // namespace nn::kernels
