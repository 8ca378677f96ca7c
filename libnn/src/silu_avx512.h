// SiLU over a float array with AVX-512 (internal header; see silu_avx512.cpp).
#pragma once

#include <cstdint>

namespace nn::detail {

bool silu_avx512_available();           // an x86-64 CPU with AVX-512F (checked once)
void silu_avx512(float* y, int64_t n);  // y[i] = y[i] * sigmoid(y[i]) in place; only if available
}  // namespace nn::detail
