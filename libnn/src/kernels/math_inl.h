// Small scalar helpers shared by kernels (internal header).
#pragma once

#include <cmath>

namespace nn::kernels {

template <class T>
inline T sigmoid_t(T x) {
  // Split by sign so exp never overflows.
  if (x >= 0) return T(1) / (T(1) + std::exp(-x));
  const T e = std::exp(x);
  return e / (T(1) + e);
}

// log(1 + exp(-|x|)) + max(-x, 0) = -log(sigmoid(x)), stable for any x.
template <class T>
inline T neg_log_sigmoid(T x) {
  return std::log1p(std::exp(-std::abs(x))) + (x < 0 ? -x : T(0));
}

}  // namespace nn::kernels
