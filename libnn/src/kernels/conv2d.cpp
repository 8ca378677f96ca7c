// conv2d forward: per image and group, y_g (OC/G, OH*OW) = W_g (OC/G, C/G*KH*KW) x col.
// 1x1 stride-1 unpadded convs skip im2col: the input plane already is the column matrix.
// The output is computed one tile of positions at a time (about 256 KB of columns, so they are
// still in cache when the GEMM packs them), bias, GEMM and epilogue on the tile while it is in
// cache, and the threads take whole tiles (no barrier in between); a tile's result does not depend
// on the thread count. For 1x1 convs the tile's columns are the input itself. When there are few
// tiles for the threads, each tile's output channels are also split into row blocks (equal values
// with the packed float kernel, whose sums depend on K only; Eigen's may round differently). Outputs
// too small for a tile per thread take the whole-matrix path with the GEMM split across threads.
#include <algorithm>
#include <optional>
#include <type_traits>

#include "conv_fusion_inl.h"
#include "im2col_inl.h"
#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {
void check_conv_args(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dParams& p) {
  NN_CHECK(x.dim() == 4, "conv2d: input must be (B,C,H,W), got " + x.str());
  NN_CHECK(w.dim() == 4, "conv2d: weight must be (OC,C/G,KH,KW), got " + w.str());
  NN_CHECK(x.dtype() == w.dtype(), "conv2d: input " + x.str() + " and weight " + w.str() + " differ in dtype");
  NN_CHECK(p.groups >= 1 && x.size(1) % p.groups == 0 && w.size(0) % p.groups == 0,
           "conv2d: groups " + std::to_string(p.groups) + " do not divide channels of " + x.str() + " / " + w.str());
  NN_CHECK(w.size(1) * p.groups == x.size(1),
           "conv2d: weight " + w.str() + " expects " + std::to_string(w.size(1) * p.groups) +
               " input channels, input is " + x.str());
  NN_CHECK(!bias.defined() || (bias.dim() == 1 && bias.size(0) == w.size(0)),
           "conv2d: bias " + bias.str() + " does not match weight " + w.str());
  NN_CHECK(p.stride[0] >= 1 && p.stride[1] >= 1 && p.dilation[0] >= 1 && p.dilation[1] >= 1 && p.padding[0] >= 0 &&
               p.padding[1] >= 0,
           "conv2d: stride and dilation must be >= 1, padding >= 0");
}
}  // namespace

PackedConvWeights::PackedConvWeights(const Tensor& w, int64_t groups) : w_(w.contiguous()) {
  NN_CHECK(w_.dim() == 4 && w_.dtype() == DType::F32, "PackedConvWeights: weight must be float32 (OC,C/G,KH,KW), got " + w_.str());
  NN_CHECK(groups >= 1 && w_.size(0) % groups == 0,
           "PackedConvWeights: " + std::to_string(groups) + " groups do not divide the " + std::to_string(w_.size(0)) +
               " output channels of " + w_.str());
  const int64_t OCg = w_.size(0) / groups, K = w_.numel() / w_.size(0);
  const int64_t per = PackedGemmA::floats(OCg, K);
  storage_.resize(static_cast<size_t>(per * groups));
  for (int64_t g = 0; g < groups; ++g)
    groups_.emplace_back(false, OCg, K, w_.data<float>() + g * OCg * K, K, per > 0 ? storage_.data() + g * per : nullptr);
}

Tensor conv2d(Context& ctx, const Tensor& x_in, const Tensor& w_in, const Tensor& bias, const Conv2dParams& p) {
  return conv2d(ctx, x_in, w_in, bias, p, ConvEpilogue::None);
}

Tensor conv2d(Context& ctx, const Tensor& x_in, const Tensor& w_in, const Tensor& bias, const Conv2dParams& p,
              ConvEpilogue ep, const ConvFusion& fusion) {
  check_conv_args(x_in, w_in, bias, p);
  Tensor x = x_in.contiguous(), w = w_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3);
  const int64_t OC = w.size(0), KH = w.size(2), KW = w.size(3), G = p.groups;
  const int64_t OH = conv_out_size(H, KH, p.stride[0], p.padding[0], p.dilation[0]);
  const int64_t OW = conv_out_size(W, KW, p.stride[1], p.padding[1], p.dilation[1]);
  NN_CHECK(OH > 0 && OW > 0, "conv2d: output would be empty for input " + x.str() + " and weight " + w.str());
  const int64_t Cg = C / G, OCg = OC / G, K = Cg * KH * KW, N = OH * OW;
  const bool direct = KH == 1 && KW == 1 && p.stride[0] == 1 && p.stride[1] == 1 && p.padding[0] == 0 &&
                      p.padding[1] == 0;
  Tensor y = Tensor::empty({B, OC, OH, OW}, x.dtype());
  check_conv_fusion("conv2d", fusion, w, G, y.shape());
  const Tensor res = fusion.residual ? fusion.residual->contiguous() : Tensor();
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    ScratchScope scratch(ctx.scratch());
    const T* px = x.data<T>();
    const T* pw = w.data<T>();
    T* py = y.data<T>();
    const Tensor bias_c = bias.defined() ? bias.contiguous() : Tensor();
    const T* pb = bias.defined() ? bias_c.data<T>() : nullptr;
    const T* pr = res.defined() ? res.data<T>() : nullptr;
    const int threads = ctx.threads();
    // ~256 KB of columns per tile, a multiple of the GEMM's panel width (48: AVX-512 kernel) with
    // at least two panels; small outputs put several whole images in one tile (column_blocks)
    const int64_t cap = tiling::column_tile_cap(K);
    const std::vector<ColumnBlock> blocks = column_blocks(B, N, cap);
    const bool multi = blocks.front().nb > 1;
    // Few tiles for the threads (the deep layers: 5 tiles of a 20x20 output on 2 threads leave
    // one thread a tile short): each tile's output channels are cut into blocks of rows as well,
    // and a work item is one (tile, row block); its columns are built once per item (cheap next
    // to a GEMM of >= 32 rows).
    const int64_t nblocks = static_cast<int64_t>(blocks.size());
    const RowBlocks rb = row_blocks(threads, nblocks, OCg, 32);
    const int64_t mstep8 = rb.step, mchunks = rb.count, items = nblocks * mchunks;
    if ((multi ? items : nblocks / B) >= threads) {
      const int64_t tile_n = std::min(N, cap);
      const int64_t ldcol = multi ? blocks.front().cols() : tile_n;  // the widest block's columns
      T* bufs = direct && !multi ? nullptr : scratch.alloc<T>(threads * K * ldcol);
      T* ybufs = multi ? scratch.alloc<T>(threads * OCg * ldcol) : nullptr;
      // Float weights are packed once per group for the GEMM kernel instead of once per tile (or
      // were packed at load time: fusion.packed).
      const int64_t packed_floats =
          std::is_same_v<T, float> && !fusion.packed ? PackedGemmA::floats(OCg, K) : 0;
      float* packed_w = packed_floats > 0 ? scratch.alloc<float>(packed_floats) : nullptr;
      for (int64_t g = 0; g < G; ++g) {
        std::optional<PackedGemmA> wg;
        const PackedGemmA* wa = group_weights(ctx, fusion, g, OCg, K, pw + g * OCg * K, packed_w, wg);
#pragma omp parallel num_threads(threads) if (items > 1 && 2.0 * OCg * N * K * B > tiling::kConvParallelMinFlops)
        {
          const int tid = team_thread();
          T* colbuf = bufs ? bufs + tid * K * ldcol : nullptr;
          T* ybuf = ybufs ? ybufs + tid * OCg * ldcol : nullptr;
#pragma omp for schedule(static)
          for (int64_t it = 0; it < items; ++it) {
            const ColumnBlock& blk = blocks[it / mchunks];
            const int64_t m0 = (it % mchunks) * mstep8, m1 = std::min(OCg, m0 + mstep8);
            const T* bias_g = pb ? pb + g * OCg : nullptr;
            if (blk.nb > 1) {
              // whole images side by side: columns (K, nb * N), output rows to ybuf, then scattered
              const int64_t ld = blk.cols();
              for (int64_t j = 0; j < blk.nb; ++j)
                im2col_tile<T>(px + ((blk.b0 + j) * C + g * Cg) * H * W, Cg, H, W, KH, KW, p, OH, OW, 0, N,
                               colbuf + j * N, ld);
              tile_rows(wa, pw + g * OCg * K, K, m0, m1, colbuf, ld, ld, bias_g, ep, static_cast<const T*>(nullptr),
                        ybuf, ld);
              scatter_block_rows(blk, N, OC, g * OCg, m0, m1, ybuf, pr, py);
              continue;
            }
            const T* xin = px + (blk.b0 * C + g * Cg) * H * W;
            T* yout = py + (blk.b0 * OC + g * OCg) * N;
            const T* rout = pr ? pr + (blk.b0 * OC + g * OCg) * N : nullptr;
            const T* colt = direct ? xin + blk.n0 : colbuf;  // columns (K, nt), leading dimension ldb
            const int64_t ldb = direct ? N : blk.nt;
            if (!direct) im2col_tile<T>(xin, Cg, H, W, KH, KW, p, OH, OW, blk.n0, blk.nt, colbuf);
            tile_rows(wa, pw + g * OCg * K, K, m0, m1, colt, ldb, blk.nt, bias_g, ep, rout ? rout + blk.n0 : nullptr,
                      yout + blk.n0, N);
          }
        }
      }
      return;
    }
    T* col = direct ? nullptr : scratch.alloc<T>(K * N);
    for (int64_t b = 0; b < B; ++b)
      for (int64_t g = 0; g < G; ++g) {
        const T* xin = px + (b * C + g * Cg) * H * W;
        const T* cols = xin;
        if (!direct) {
          im2col<T>(ctx, xin, Cg, H, W, KH, KW, p, OH, OW, col);
          cols = col;
        }
        T* yout = py + (b * OC + g * OCg) * N;
        T beta = T(0);
        if (pb) {
          for (int64_t o = 0; o < OCg; ++o) {
            T* row = yout + o * N;
            const T bv = pb[g * OCg + o];
            for (int64_t i = 0; i < N; ++i) row[i] = bv;
          }
          beta = T(1);
        }
        gemm<T>(ctx, false, false, OCg, N, K, T(1), pw + g * OCg * K, K, cols, N, beta, yout, N);
        if (ep == ConvEpilogue::SiLU) silu_inplace(ctx, yout, OCg * N);
        if (pr)
          for (int64_t i = 0; i < OCg * N; ++i) yout[i] += pr[(b * OC + g * OCg) * N + i];
      }
  });
  return y;
}

}  // namespace nn::kernels
