// Layer ops: pooling, convolutions, batch norm, linear, matmul.
#include <cmath>

#include "nn/gemm.h"
#include "nn/dispatch.h"
#include "nn/ops.h"
#include "record_inl.h"

namespace nn {

Var max_pool2d(Context& ctx, const Var& x, const Pool2dParams& p) {
  auto argmax = std::make_shared<std::vector<int64_t>>();
  const bool need = needs_grad(ctx, {&x});
  Tensor y = kernels::max_pool2d(ctx, x.value(), p, need ? argmax.get() : nullptr);
  return record_op(ctx, OpId::max_pool2d, y, {&x}, [x, argmax](const Tensor& gy) mutable {
    acc_owned(x, kernels::max_pool2d_backward(gy, x.shape(), *argmax));
  });
}

Var conv2d(Context& ctx, const Var& x, const Var& w, const Var& bias, const Conv2dParams& p) {
  Tensor y = kernels::conv2d(ctx, x.value(), w.value(), bias.defined() ? bias.value() : Tensor(), p);
  return record_op(ctx, OpId::conv2d, y, {&x, &w, &bias}, [&ctx, x, w, bias, p](const Tensor& gy) mutable {
    auto g = kernels::conv2d_backward(ctx, x.value(), w.value(), gy, p, x.requires_grad(), w.requires_grad(),
                                      bias.requires_grad());
    acc_owned(x, g.x);
    acc_owned(w, g.w);
    if (bias.defined()) acc_owned(bias, g.bias);
  });
}

Var deform_conv2d(Context& ctx, const Var& x, const Var& offset, const Var& mask, const Var& w, const Var& bias,
                  const DeformConv2dParams& p) {
  Tensor y = kernels::deform_conv2d(ctx, x.value(), offset.value(), mask.defined() ? mask.value() : Tensor(),
                                    w.value(), bias.defined() ? bias.value() : Tensor(), p);
  return record_op(ctx, OpId::deform_conv2d, y, {&x, &offset, &mask, &w, &bias}, [&ctx, x, offset, mask, w, bias, p](const Tensor& gy) mutable {
    auto g = kernels::deform_conv2d_backward(ctx, x.value(), offset.value(), mask.defined() ? mask.value() : Tensor(),
                                             w.value(), gy, p, bias.requires_grad());
    acc_owned(x, g.x);
    acc_owned(offset, g.offset);
    if (mask.defined()) acc_owned(mask, g.mask);
    acc_owned(w, g.w);
    if (bias.defined()) acc_owned(bias, g.bias);
  });
}

Var batch_norm2d(Context& ctx, const Var& x, const Var& gamma, const Var& beta, Tensor& running_mean,
                 Tensor& running_var, const BatchNormParams& p, bool training) {
  Tensor mean, invstd, y;
  if (training) {
    y = kernels::batch_norm2d_train(ctx, x.value(), gamma.value(), beta.value(), running_mean, running_var, p, &mean,
                                    &invstd);
  } else {
    y = kernels::batch_norm2d_eval(ctx, x.value(), gamma.value(), beta.value(), running_mean, running_var, p);
    if (needs_grad(ctx, {&x, &gamma, &beta})) {
      // Constant statistics: save the running values the forward used.
      mean = running_mean.to(DType::F64).clone();
      invstd = Tensor::empty(mean.shape(), DType::F64);
      const auto rv = running_var.to_vector();
      for (size_t c = 0; c < rv.size(); ++c) invstd.data<double>()[c] = 1.0 / std::sqrt(rv[c] + p.eps);
    }
  }
  return record_op(ctx, OpId::batch_norm2d, y, {&x, &gamma, &beta}, [&ctx, x, gamma, beta, mean, invstd, training](const Tensor& gy) mutable {
    auto g = kernels::batch_norm2d_backward(ctx, x.value(), gamma.value(), mean, invstd, gy, training);
    acc_owned(x, g.x);
    acc_owned(gamma, g.gamma);
    acc_owned(beta, g.beta);
  });
}

Var batch_norm2d_silu(Context& ctx, const Var& x, const Var& gamma, const Var& beta, Tensor& running_mean,
                      Tensor& running_var, const BatchNormParams& p) {
  Tensor mean, invstd;
  Tensor y = kernels::batch_norm2d_train(ctx, x.value(), gamma.value(), beta.value(), running_mean, running_var, p, &mean,
                                         &invstd, /*silu=*/true);
  return record_op(ctx, OpId::batch_norm2d_silu, y, {&x, &gamma, &beta}, [&ctx, x, gamma, beta, mean, invstd](const Tensor& gy) mutable {
    auto g = kernels::batch_norm2d_silu_backward(ctx, x.value(), gamma.value(), beta.value(), mean, invstd, gy);
    acc_owned(x, g.x);
    acc_owned(gamma, g.gamma);
    acc_owned(beta, g.beta);
  });
}

Var matmul(Context& ctx, const Var& a, const Var& b) {
  Tensor y = kernels::matmul(ctx, a.value(), b.value());
  return record_op(ctx, OpId::matmul, y, {&a, &b}, [&ctx, a, b](const Tensor& gy) mutable {
    // dA = gy B^T, dB = A^T gy (per batch)
    const int64_t nd = a.dim();
    if (a.requires_grad()) acc_owned(a, kernels::matmul(ctx, gy, b.value().transpose(nd - 2, nd - 1)));
    if (b.requires_grad()) acc_owned(b, kernels::matmul(ctx, a.value().transpose(nd - 2, nd - 1), gy));
  });
}

Var linear(Context& ctx, const Var& x, const Var& w, const Var& bias) {
  Tensor y = kernels::linear(ctx, x.value(), w.value(), bias.defined() ? bias.value() : Tensor());
  return record_op(ctx, OpId::linear, y, {&x, &w, &bias}, [&ctx, x, w, bias](const Tensor& gy_in) mutable {
    // y (N,O) = x (N,K) W^T (K,O) + b:  dx = gy W,  dW = gy^T x,  db = sum_n gy
    Tensor gy = gy_in.contiguous();
    if (x.requires_grad()) acc_owned(x, kernels::matmul(ctx, gy, w.value()));
    if (w.requires_grad()) acc_owned(w, kernels::matmul(ctx, gy.transpose(0, 1), x.value()));
    if (bias.requires_grad()) acc_owned(bias, kernels::sum(gy, {0}, false));
  });
}

}  // namespace nn
