// Deformable conv forward (torchvision.ops.deform_conv2d): per image,
//   col = deform_im2col(x, offset, mask)   (C*KH*KW, OH*OW)
//   y   = W (OC, C*KH*KW) x col + bias
// As conv2d, large outputs are computed one cache-sized tile of positions at a time (sampling
// tables, columns, GEMM with the weights packed once, epilogue), threads taking whole tiles: the
// columns never go out to memory; small outputs with a batch put several whole images in one tile
// (column_blocks). A single small image takes the whole-matrix path.
#include <algorithm>
#include <optional>
#include <type_traits>
#include <vector>

#include "conv_fusion_inl.h"
#include "deform_inl.h"
#include "im2col_inl.h"
#include "int8_conv_inl.h"
#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {
// int8: channels sampled per pass into a float buffer before they are quantized (deform_gather's
// group: a vectorizable quantization, and the buffer stays in L2)
constexpr int64_t kGatherGroup = 4;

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
                     const Tensor& w_in, const Tensor& bias, const DeformConv2dParams& p, ConvEpilogue ep,
                     const ConvFusion& fusion) {
  const DeformGeom g = check_deform_args(x_in, off_in, mask_in, w_in, bias, p);
  Tensor x = x_in.contiguous(), off = off_in.contiguous(), w = w_in.contiguous();
  Tensor mask = mask_in.defined() ? mask_in.contiguous() : Tensor();
  const int64_t B = x.size(0), OC = w.size(0), KK = g.KH * g.KW, K = g.C * KK, N = g.OH * g.OW;
  Tensor y = Tensor::empty({B, OC, g.OH, g.OW}, x.dtype());
  check_conv_fusion("deform_conv2d", fusion, w, 1, y.shape());
  NN_CHECK(!fusion.int8 || (x.dtype() == DType::F32 && fusion.int8->shape() == w.shape()),
           "deform_conv2d: the int8 weights " + (fusion.int8 ? shape_str(fusion.int8->shape()) : std::string()) +
               " must have the shape of weight " + w.str() + ", input float32 " + x.str());
  const Tensor res = fusion.residual ? fusion.residual->contiguous() : Tensor();
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    ScratchScope scratch(ctx.scratch());
    const Tensor bias_c = bias.defined() ? bias.contiguous() : Tensor();
    const T* pb = bias.defined() ? bias_c.data<T>() : nullptr;
    const T* pr = res.defined() ? res.data<T>() : nullptr;
    const int threads = ctx.threads();
    const int64_t cap = tiling::column_tile_cap(K);
    const std::vector<ColumnBlock> blocks = column_blocks(B, N, cap);  // several small images per tile
    const bool multi = blocks.front().nb > 1;
    // few tiles for the threads (down4: 5 tiles of 20x20 on 2 threads): work items are (tile, block
    // of output channels), as in conv2d; the sampling is cheap next to a GEMM of >= 64 rows
    const int64_t nblocks = static_cast<int64_t>(blocks.size());
    const RowBlocks rb = row_blocks(threads, nblocks, OC, 64);
    const int64_t mstep8 = rb.step, mchunks = rb.count, items = nblocks * mchunks;
    // (the int8 GEMM runs on tiles only)
    if (fusion.int8 || (multi ? items >= threads : nblocks / B >= 2 * threads)) {
      const int64_t ldcol = multi ? blocks.front().cols() : std::min(N, cap);  // the widest block's columns
      // int8: the u8 columns, and per thread the float samples of kGatherGroup channels
      T* bufs = fusion.int8 ? nullptr : scratch.alloc<T>(threads * K * ldcol);
      T* gbufs = fusion.int8 ? scratch.alloc<T>(threads * kGatherGroup * KK * ldcol) : nullptr;
      T* ybufs = multi ? scratch.alloc<T>(threads * OC * ldcol) : nullptr;
      // int8: per thread the quantized columns and the int32 rows of a work item
      uint8_t* qbufs = fusion.int8 ? scratch.alloc<uint8_t>(threads * K * ldcol) : nullptr;
      int32_t* accbufs = fusion.int8 ? scratch.alloc<int32_t>(threads * mstep8 * ldcol) : nullptr;
      const int64_t packed_floats =
          std::is_same_v<T, float> && !fusion.packed && !fusion.int8 ? PackedGemmA::floats(OC, K) : 0;
      float* packed_w = packed_floats > 0 ? scratch.alloc<float>(packed_floats) : nullptr;
      std::optional<PackedGemmA> wp;
      const PackedGemmA* wa = group_weights(ctx, fusion, 0, OC, K, w.data<T>(), packed_w, wp);
#pragma omp parallel num_threads(threads) if (2.0 * OC * N * K * B > tiling::kConvParallelMinFlops)
      {
        const int tid = team_thread();
        T* colt = bufs ? bufs + tid * K * ldcol : nullptr;
        T* gbuf = gbufs ? gbufs + tid * kGatherGroup * KK * ldcol : nullptr;
        T* ybuf = ybufs ? ybufs + tid * OC * ldcol : nullptr;
        std::vector<int32_t> idx(static_cast<size_t>(KK * 4 * ldcol));
        std::vector<T> wt(static_cast<size_t>(KK * 4 * ldcol));
#pragma omp for schedule(static)
        for (int64_t it = 0; it < items; ++it) {
          const ColumnBlock& blk = blocks[it / mchunks];
          const int64_t m0 = (it % mchunks) * mstep8, m1 = std::min(OC, m0 + mstep8), ld = blk.cols();
          uint8_t* qt = qbufs ? qbufs + tid * K * ldcol : nullptr;
          for (int64_t j = 0; j < blk.nb; ++j) {  // the sampled columns of each image of the block
            const int64_t b = blk.b0 + j;
            deform_tap_tables(g, off.data<T>() + b * 2 * KK * N, mask.defined() ? mask.data<T>() + b * KK * N : nullptr,
                              blk.n0, blk.nt, blk.nt, idx.data(), wt.data());
            const T* xb = x.data<T>() + b * g.C * g.H * g.W;
            if constexpr (std::is_same_v<T, float>) {
              if (qt) {  // int8: four channels at a time sampled into gbuf (in L2), then quantized
                for (int64_t c0 = 0; c0 < g.C; c0 += kGatherGroup) {
                  const int64_t cn = std::min(kGatherGroup, g.C - c0);
                  deform_gather(g, xb + c0 * g.H * g.W, blk.nt, 0, cn, idx.data(), wt.data(), blk.nt, gbuf, blk.nt);
                  for (int64_t r = 0; r < cn * KK; ++r)
                    quantize_row(gbuf + r * blk.nt, blk.nt, fusion.int8_input, qt + (c0 * KK + r) * ld + j * N);
                }
                continue;
              }
            }
            deform_gather(g, xb, blk.nt, 0, g.C, idx.data(), wt.data(), blk.nt, colt + j * N, ld);
          }
          // y = epilogue(W col + bias) (+ residual) of rows [m0, m1): into ybuf (several images) or y
          T* yt = blk.nb > 1 ? ybuf : y.data<T>() + blk.b0 * OC * N + blk.n0;
          const int64_t ldy = blk.nb > 1 ? ld : N;
          const T* rt = pr && blk.nb == 1 ? pr + blk.b0 * OC * N + blk.n0 : nullptr;
          if constexpr (std::is_same_v<T, float>) {
            if (fusion.int8)
              int8_tile_rows_u8(*fusion.int8, fusion.int8_input, qt, ld, accbufs + tid * mstep8 * ldcol, m0, m1, pb, ep,
                                rt, yt, ldy);
          }
          if (!fusion.int8) tile_rows(wa, w.data<T>(), K, m0, m1, colt, ld, ld, pb, ep, rt, yt, ldy);
          if (blk.nb > 1) scatter_block_rows(blk, N, OC, 0, m0, m1, ybuf, pr, y.data<T>());
        }
      }
      return;
    }
    T* col = scratch.alloc<T>(K * N);
    for (int64_t b = 0; b < B; ++b) {
      deform_im2col<T>(ctx.threads(), g, x.data<T>() + b * g.C * g.H * g.W, off.data<T>() + b * 2 * KK * N,
                       mask.defined() ? mask.data<T>() + b * KK * N : nullptr, col);
      T* yb = y.data<T>() + b * OC * N;
      if (pb)
        for (int64_t o = 0; o < OC; ++o)
          for (int64_t i = 0; i < N; ++i) yb[o * N + i] = pb[o];
      gemm<T>(ctx, false, false, OC, N, K, T(1), w.data<T>(), K, col, N, pb ? T(1) : T(0), yb, N);
      if (ep == ConvEpilogue::SiLU) silu_inplace(ctx, yb, OC * N);
      if (pr)
        for (int64_t i = 0; i < OC * N; ++i) yb[i] += pr[b * OC * N + i];
    }
  });
  return y;
}

}  // namespace nn::kernels
