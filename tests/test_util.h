// Helpers shared by the test files.
#pragma once

#include <algorithm>
#include <cmath>

#include "nn/tensor.h"

namespace testutil {

// max |ours - ref| / max |ref| over all elements (absolute error when ref is all zeros).
inline double rel_error(const nn::Tensor& ours, const nn::Tensor& ref) {
  if (ours.numel() != ref.numel()) return INFINITY;
  const auto a = ours.to_vector(), b = ref.to_vector();
  double num = 0, den = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    num = std::max(num, std::abs(a[i] - b[i]));
    den = std::max(den, std::abs(b[i]));
  }
  return den == 0 ? num : num / den;
}

}  // namespace testutil
