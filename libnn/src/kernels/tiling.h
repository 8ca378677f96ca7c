// The tiling and threading constants of the kernels, in one place: the size of a conv's column tile,
// the GEMM panel it is cut to, how many small images share a tile, the chunks of the loops that keep
// a table or an accumulator per chunk, and below which size a loop is not split over threads (the
// fork and join of an OpenMP region cost more than the work). Changing one changes speed only, never
// a result: every kernel's values are independent of its tiles and thread count (tests/test_tensor,
// the bit-exact fused-vs-unfused tests). Measured choices: docs/PERFORMANCE.md.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>

#include "nn/gemm.h"          // kGemmRowBlock: the row granularity of a split GEMM
#include "../sgemm_avx512.h"  // kSgemmPanelN: the AVX-512 micro-kernel's column panel (48)

namespace nn::kernels::tiling {

// ---- convolution column tiles (conv2d, deform_conv2d forward and backward) ----
// Columns per tile: about 256 KB of float columns (65536 values over the K = C*KH*KW rows), so they
// are still in L2 when the GEMM packs them, rounded down to whole panels, at least two panels.
constexpr int64_t kPanelCols = detail::kSgemmPanelN;
constexpr int64_t kColumnTileValues = 65536;
constexpr int64_t kMinTileCols = 2 * kPanelCols;
inline int64_t column_tile_cap(int64_t K) {
  return std::max<int64_t>(kMinTileCols, (kColumnTileValues / std::max<int64_t>(K, 1)) / kPanelCols * kPanelCols);
}
// Several whole small images may fill up to four panels in one tile even where the cache budget
// alone allows fewer (the 8x8 layers at 128 px: three images per tile instead of one in two panels).
constexpr int64_t kMultiImageColumns = 4 * kPanelCols;

// ---- chunked loops ----
constexpr int64_t kDeformChunk = 256;         // output positions per bilinear tap table (deform fwd / bwd)
constexpr int64_t kChannelReduceChunk = 512;  // positions per accumulator of the mean / max over channels
constexpr int64_t kChannelSumChunk = 1024;    // positions per accumulator of the sums over channels
constexpr size_t kCopyPieceBytes = 256 * 1024;  // largest memcpy job of concat / slice copies

// ---- when a loop is split over threads (below: one thread, the fork and join would cost more) ----
constexpr int64_t kElementwiseParallelMin = 262144;  // values: elementwise ops and their backward, losses, deform sampling
// (below, one thread is faster than waking the second: the tools use the passive OpenMP wait, and an
// int8 pass at 256 was 3 % faster with this bound than with 32768)
constexpr int64_t kCopyParallelMin = 262144;  // values: im2col, reductions, weight flips, upsampling, concat backward
// (65536 before: 262144 made the int8 pass at 256 about 2 % faster, training unchanged)
constexpr int64_t kPoolParallelMin = 1 << 18;  // values: max pooling (a cheap window per value)
constexpr size_t kConcatParallelMinBytes = 512 * 1024;  // bytes of a concat's output
constexpr double kConvParallelMinFlops = 4e6;  // a conv's (or deformable conv's) GEMM work over the batch
constexpr int64_t kOptimizerParallelMin = 16384;  // parameters of a tensor in Adam / EMA

}  // namespace nn::kernels::tiling
