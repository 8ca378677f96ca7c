// Shared by batch_norm2d forward and the fused BN + SiLU backward (internal header): the normalised
// value is computed in one place, so the backward's recomputation equals the forward bit for bit.
#pragma once

#include <cmath>
#include <vector>

#include "math_inl.h"
#include "nn/tensor.h"

namespace nn::kernels {

// z = x * scale + shift, with one rounding (an explicit fma: the compiler's contraction choice
// cannot make the forward and the backward's recomputation differ).
template <class T>
inline T bn_affine(T x, T scale, T shift) {
  return std::fma(x, scale, shift);
}

// Per channel: scale = gamma * invstd, shift = beta - mean * scale (in double, from gamma and beta
// in the activations' dtype, as the forward has always computed them).
void batch_norm_scale_shift(const Tensor& gamma, const Tensor& beta, DType dt, const std::vector<double>& mean,
                            const std::vector<double>& invstd, std::vector<double>& scale, std::vector<double>& shift);

}  // namespace nn::kernels
