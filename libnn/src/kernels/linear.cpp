// matmul and linear on top of gemm.
#include "nn/dispatch.h"
#include "nn/gemm.h"
#include "nn/kernels.h"

namespace nn::kernels {

Tensor matmul(Context& ctx, const Tensor& a_in, const Tensor& b_in) {
  NN_CHECK(a_in.dtype() == b_in.dtype(), "matmul: dtypes differ: " + a_in.str() + " vs " + b_in.str());
  NN_CHECK((a_in.dim() == 2 && b_in.dim() == 2) || (a_in.dim() == 3 && b_in.dim() == 3),
           "matmul: expects (M,K)x(K,N) or (B,M,K)x(B,K,N), got " + a_in.str() + " x " + b_in.str());
  Tensor a = a_in.contiguous(), b = b_in.contiguous();
  const bool batched = a.dim() == 3;
  const int64_t Bn = batched ? a.size(0) : 1;
  NN_CHECK(!batched || b.size(0) == Bn, "matmul: batch sizes differ: " + a.str() + " x " + b.str());
  const int64_t M = a.size(-2), K = a.size(-1), N = b.size(-1);
  NN_CHECK(b.size(-2) == K, "matmul: inner sizes differ: " + a.str() + " x " + b.str());
  Tensor y = batched ? Tensor::empty({Bn, M, N}, a.dtype()) : Tensor::empty({M, N}, a.dtype());
  dispatch(a.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    for (int64_t i = 0; i < Bn; ++i)
      gemm<T>(ctx, false, false, M, N, K, T(1), a.data<T>() + i * M * K, K, b.data<T>() + i * K * N, N, T(0),
              y.data<T>() + i * M * N, N);
  });
  return y;
}

Tensor linear(Context& ctx, const Tensor& x_in, const Tensor& w_in, const Tensor& bias) {
  NN_CHECK(x_in.dim() == 2 && w_in.dim() == 2 && x_in.size(1) == w_in.size(1),
           "linear: input " + x_in.str() + " and weight " + w_in.str() + " do not fit (N,in) x (out,in)");
  NN_CHECK(!bias.defined() || (bias.dim() == 1 && bias.size(0) == w_in.size(0)),
           "linear: bias " + bias.str() + " for weight " + w_in.str());
  Tensor x = x_in.contiguous(), w = w_in.contiguous();
  const int64_t N = x.size(0), K = x.size(1), O = w.size(0);
  Tensor y = Tensor::empty({N, O}, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    T* py = y.data<T>();
    if (bias.defined()) {
      Tensor bc = bias.contiguous();
      const T* pb = bc.data<T>();
      for (int64_t n = 0; n < N; ++n)
        for (int64_t o = 0; o < O; ++o) py[n * O + o] = pb[o];
    }
    gemm<T>(ctx, false, true, N, O, K, T(1), x.data<T>(), K, w.data<T>(), K, bias.defined() ? T(1) : T(0), py, O);
  });
  return y;
}

}  // namespace nn::kernels
