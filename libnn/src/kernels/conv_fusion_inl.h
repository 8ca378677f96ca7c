// Shared by conv2d and deform_conv2d: checks of a ConvFusion and its residual epilogue (internal header).
#pragma once

#include <algorithm>
#include <string>

#include "nn/gemm.h"

#include "nn/kernels.h"

namespace nn::kernels {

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

// y[0, n) += r[0, n): the residual epilogue on one output row of a tile.
template <class T>
inline void add_rows(T* y, const T* r, int64_t n) {
  for (int64_t i = 0; i < n; ++i) y[i] += r[i];
}

}  // namespace nn::kernels
