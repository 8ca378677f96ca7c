// dtype dispatch and strided iteration helpers shared by kernels.
#pragma once

#include <array>

#include "nn/tensor.h"

namespace nn {

template <class T>
struct TypeTag {
  using type = T;
};

// dispatch(dt, [&](auto tag) { using T = typename decltype(tag)::type; ... }): run the body with T
// bound to float or double. A lambda rather than a macro so that OpenMP pragmas work inside.
template <class F>
void dispatch(DType dt, F&& f) {
  if (dt == DType::F32) f(TypeTag<float>{});
  else f(TypeTag<double>{});
}
#define NN_TYPE(tag) typename decltype(tag)::type

// NN_DISPATCH(dt, T, body): macro form for bodies without pragmas.
#define NN_DISPATCH(dt, T, ...)                \
  do {                                         \
    switch (dt) {                              \
      case ::nn::DType::F32: {                 \
        using T = float;                       \
        __VA_ARGS__;                           \
        break;                                 \
      }                                        \
      case ::nn::DType::F64: {                 \
        using T = double;                      \
        __VA_ARGS__;                           \
        break;                                 \
      }                                        \
    }                                          \
  } while (0)

// Walk every index of `shape` for N operands with their own strides, calling
// fn(offsets, inner_n, inner_strides) once per run of the innermost dimension.
// Offsets are element offsets relative to each operand's base pointer.
template <size_t N, class Fn>
void strided_for_each(const Shape& shape, const std::array<const Shape*, N>& strides, Fn&& fn) {
  const int64_t nd = static_cast<int64_t>(shape.size());
  std::array<int64_t, N> off{};
  std::array<int64_t, N> inner{};
  if (nd == 0) {
    for (size_t k = 0; k < N; ++k) inner[k] = 0;
    fn(off, int64_t(1), inner);
    return;
  }
  for (int64_t d = 0; d < nd; ++d)
    if (shape[d] == 0) return;
  const int64_t n_inner = shape[nd - 1];
  for (size_t k = 0; k < N; ++k) inner[k] = (*strides[k])[nd - 1];
  std::vector<int64_t> idx(nd, 0);
  while (true) {
    fn(off, n_inner, inner);
    int64_t d = nd - 2;
    for (; d >= 0; --d) {
      idx[d]++;
      for (size_t k = 0; k < N; ++k) off[k] += (*strides[k])[d];
      if (idx[d] < shape[d]) break;
      for (size_t k = 0; k < N; ++k) off[k] -= (*strides[k])[d] * shape[d];
      idx[d] = 0;
    }
    if (d < 0) return;
  }
}

}  // namespace nn
