// Shared by conv2d and deform_conv2d: checks of a ConvFusion and its residual epilogue (internal header).
#pragma once

#include <string>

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

// y[0, n) += r[0, n): the residual epilogue on one output row of a tile.
template <class T>
inline void add_rows(T* y, const T* r, int64_t n) {
  for (int64_t i = 0; i < n; ++i) y[i] += r[i];
}

}  // namespace nn::kernels
