// Shared by batch_norm2d forward and the fused BN + SiLU backward (internal header): the normalised
// value is computed in one place, so the backward's recomputation equals the forward bit for bit.
#pragma once

#include <cmath>
#include <vector>

#include "math_inl.h"
#include "nn/tensor.h"

namespace nn::kernels {

// z = x * scale + shift, rounded the same way wherever it is computed, so the backward's
// recomputation equals the forward: one fma where the target has FMA (the compiler's contraction
// choice then cannot differ between the two), two roundings where it has none (no contraction is
// possible there, and a libm fma call per element would be slow).
template <class T>
inline T bn_affine(T x, T scale, T shift) {
#ifdef __FMA__
  return std::fma(x, scale, shift);
#else
  const T p = x * scale;
  return p + shift;
#endif
}

// Per channel: scale = gamma * invstd, shift = beta - mean * scale (in double, from gamma and beta
// in the activations' dtype, as the forward has always computed them).
void batch_norm_scale_shift(const Tensor& gamma, const Tensor& beta, DType dt, const std::vector<double>& mean,
                            const std::vector<double>& invstd, std::vector<double>& scale, std::vector<double>& shift);

}  // namespace nn::kernels
