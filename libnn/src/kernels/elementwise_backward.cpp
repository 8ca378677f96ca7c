// Backward of the unary elementwise kernels: gx = gy * f'(x).
#include <cmath>

#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

Tensor unary_backward(Context& ctx, const Tensor& x_in, const Tensor& y_in, const Tensor& gy_in, UnaryOp op,
                      UnaryArgs args) {
  Tensor x = x_in.contiguous(), y = y_in.contiguous(), gy = gy_in.contiguous();
  NN_CHECK(gy.shape() == x.shape(), "unary_backward: gradient " + gy.str() + " for input " + x.str());
  Tensor gx = Tensor::empty(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T a = static_cast<T>(args.a), b = static_cast<T>(args.b);
    const T* px = x.data<T>();
    const T* py = y.data<T>();
    const T* pg = gy.data<T>();
    T* po = gx.data<T>();
    const int64_t n = x.numel();
    if (op == UnaryOp::SiLU) {  // the training step's most frequent op: its own vectorisable loop
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
      for (int64_t i = 0; i < n; ++i) po[i] = silu_grad(pg[i], px[i]);
      return;
    }
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
    for (int64_t i = 0; i < n; ++i) {
      const T v = px[i], g = pg[i];
      T d = 0;
      switch (op) {
        case UnaryOp::Neg: d = -1; break;
        case UnaryOp::Exp: d = py[i]; break;
        case UnaryOp::Log: d = T(1) / v; break;
        case UnaryOp::Sigmoid: d = py[i] * (T(1) - py[i]); break;
        case UnaryOp::SiLU: {
          const T s = sigmoid_t(v);
          d = s * (T(1) + v * (T(1) - s));
          break;
        }
        case UnaryOp::ReLU: d = v > 0 ? T(1) : T(0); break;
        case UnaryOp::Atan: d = T(1) / (T(1) + v * v); break;
        case UnaryOp::Pow: d = a * std::pow(v, a - T(1)); break;
        // PyTorch convention: gradient passes where lo <= x <= hi.
        case UnaryOp::Clamp: d = (v >= a && v <= b) ? T(1) : T(0); break;
        case UnaryOp::Affine: d = a; break;
      }
      po[i] = g * d;
    }
  });
  return gx;
}

}  // namespace nn::kernels
