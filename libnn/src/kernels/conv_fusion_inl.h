// Shared by conv2d and deform_conv2d: checks of a ConvFusion, the work items of the tiled paths and
// the per-tile GEMM + epilogue (internal header).
#pragma once

#ifdef _OPENMP
#include <omp.h>
#endif

#include <algorithm>
#include <optional>
#include <string>
#include <type_traits>
#include <vector>

#include "math_inl.h"
#include "nn/gemm.h"

#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

// The calling thread's index in the current OpenMP team (0 without OpenMP): its scratch buffers.
inline int team_thread() {
#ifdef _OPENMP
  return omp_get_thread_num();
#else
  return 0;
#endif
}

// The fusion's packed weights and residual must belong to this call: same weights, output shape.
inline void check_conv_fusion(const char* op, const ConvFusion& f, const Tensor& w, int64_t groups,
                              const Shape& y_shape) {
  if (f.packed) {
    NN_CHECK(w.dtype() == DType::F32, std::string(op) + ": packed weights are float32 only, weight is " + w.str());
    NN_CHECK(f.packed->weight().shape() == w.shape() && f.packed->groups() == groups &&
                 f.packed->weight().contiguous().data<float>() == w.data<float>(),
             std::string(op) + ": the packed weights " + f.packed->weight().str() + " were not built from weight " +
                 w.str() + " with " + std::to_string(groups) + " group(s)");
  }
  if (f.residual)
    NN_CHECK(f.residual->shape() == y_shape && f.residual->dtype() == w.dtype(),
             std::string(op) + ": residual " + f.residual->str() + " must be " + shape_str(y_shape) + " " +
                 dtype_name(w.dtype()));
}

// Work items of the tiled conv paths: (tile, block of output-channel rows). With few tiles for the
// threads (the deep layers: a 20x20 output at 640 is 5 tiles) each tile's rows are
// cut into up to `threads` blocks of at least `min_rows`, multiples of the GEMM's row panel.
struct RowBlocks {
  int64_t step = 0, count = 1;
};
inline RowBlocks row_blocks(int threads, int64_t ntiles, int64_t rows, int64_t min_rows) {
  const int64_t want = threads > 1 && ntiles < 4 * threads ? std::max<int64_t>(1, std::min<int64_t>(threads, rows / min_rows)) : 1;
  RowBlocks r;
  r.step = ((rows + want - 1) / want + kGemmRowBlock - 1) / kGemmRowBlock * kGemmRowBlock;
  r.count = r.step > 0 ? (rows + r.step - 1) / r.step : 1;
  return r;
}

// The column blocks of the tiled conv paths over a batch of B images of N output positions each.
// A block is a cache-sized tile of one image's positions [n0, n0 + nt) (nb = 1), or, when a whole
// image has fewer positions than a tile holds (the deep layers at training sizes: 16-144
// positions against the GEMM's 48-column panels), nb >= 2 whole images side by side (n0 = 0,
// nt = N): one GEMM over nb * N columns instead of nb GEMMs that fill a third of their panels.
// The packed kernel's sums depend on K only, so a block's values equal the per-image products.
struct ColumnBlock {
  int64_t b0 = 0, nb = 1, n0 = 0, nt = 0;
  int64_t cols() const { return nb * nt; }
};
inline std::vector<ColumnBlock> column_blocks(int64_t B, int64_t N, int64_t cap) {
  std::vector<ColumnBlock> blocks;
  // Whole images may fill up to kMultiImageColumns (four 48-column panels) even where the cache
  // budget alone allows fewer (cap 96 for K >= 1366): the 8x8 layers at 128 px (N 64) then run
  // three images per tile, four full panels, instead of one image in two panels of which one
  // is a third empty.
  if (N < cap && B > 1) cap = std::max(cap, tiling::kMultiImageColumns);
  if (N >= cap || B == 1) {
    const int64_t tile = std::min(N, cap);
    for (int64_t b = 0; b < B; ++b)
      for (int64_t n0 = 0; n0 < N; n0 += tile) blocks.push_back({b, 1, n0, std::min(tile, N - n0)});
    return blocks;
  }
  // the fewest blocks that hold the images, the images spread evenly over them (B 7, 3 per block:
  // 3, 2, 2, the widest first, not 3, 3, 1)
  const int64_t fit = std::max<int64_t>(1, cap / N), count = (B + fit - 1) / fit;
  for (int64_t i = 0, b = 0; i < count; ++i) {
    const int64_t nb = B / count + (i < B % count ? 1 : 0);
    blocks.push_back({b, nb, 0, N});
    b += nb;
  }
  return blocks;
}

// The scatter of a multi-image block's output rows [m0, m1) (ybuf (rows, nb * N)) to y (B, OC, N)
// of output-channel offset o0, plus the residual of the same layout when there is one (the add
// after the epilogue, as tile_rows does it).
template <class T>
void scatter_block_rows(const ColumnBlock& blk, int64_t N, int64_t OC, int64_t o0, int64_t m0, int64_t m1,
                        const T* ybuf, const T* res, T* y) {
  const int64_t ld = blk.cols();
  for (int64_t j = 0; j < blk.nb; ++j)
    for (int64_t o = m0; o < m1; ++o) {
      const T* src = ybuf + o * ld + j * N;
      const int64_t at = ((blk.b0 + j) * OC + o0 + o) * N;
      T* dst = y + at;
      if (res)
        for (int64_t i = 0; i < N; ++i) dst[i] = src[i] + res[at + i];
      else
        std::copy(src, src + N, dst);
    }
}

// The packed weights (M, K) of group g for the float GEMM kernel: packed at load time
// (fusion.packed, float32 products), or packed here from w into `storage` for ctx's GEMM precision
// and held by `local`. Null for other types, which multiply w as stored.
template <class T>
const PackedGemmA* group_weights(const Context& ctx, const ConvFusion& fusion, int64_t g, int64_t M, int64_t K,
                                 const T* w, float* storage, std::optional<PackedGemmA>& local) {
  if constexpr (std::is_same_v<T, float>) {
    NN_CHECK(!fusion.packed || ctx.gemm_precision() == GemmPrecision::F32,
             "conv: weights packed at load time are float32; bf16 precision packs per call");
    if (fusion.packed) return &fusion.packed->group(g);
    local.emplace(false, M, K, w, K, storage, ctx.gemm_precision());
    return &*local;
  } else {
    return nullptr;
  }
}

// Rows [m0, m1) of one output tile of nt columns while the tile is in cache:
//   y = epilogue(W cols + bias) + res
// cols (K, nt) with leading dimension ldb; y and res point at row 0, column n0 of the output block
// (leading dimension ldy); w (rows, K) and bias (rows) at the block's row 0. Float multiplies by wa
// (group_weights), other types by w.
template <class T>
void tile_rows(const PackedGemmA* wa, const T* w, int64_t K, int64_t m0, int64_t m1, const T* cols, int64_t ldb,
               int64_t nt, const T* bias, ConvEpilogue ep, const T* res, T* y, int64_t ldy) {
  if (bias)
    for (int64_t o = m0; o < m1; ++o) std::fill_n(y + o * ldy, nt, bias[o]);
  if constexpr (std::is_same_v<T, float>)
    gemm_serial_packed_a_rows(*wa, m0, m1 - m0, nt, cols, ldb, bias ? 1.f : 0.f, y, ldy);
  else
    gemm_serial<T>(false, false, m1 - m0, nt, K, T(1), w + m0 * K, K, cols, ldb, bias ? T(1) : T(0), y + m0 * ldy, ldy);
  if (ep == ConvEpilogue::SiLU)
    for (int64_t o = m0; o < m1; ++o) silu_inplace(y + o * ldy, nt);
  if (res)
    for (int64_t o = m0; o < m1; ++o)
      for (int64_t i = 0; i < nt; ++i) y[o * ldy + i] += res[o * ldy + i];
}

}  // namespace nn::kernels
