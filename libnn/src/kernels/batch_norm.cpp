// batch_norm2d forward, training (batch statistics) and eval (running statistics).
// inp (B,C,H,W), gamma/beta/running_mean/running_var (C).
#include <cmath>

#include "batch_norm_inl.h"

#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/kernels.h"

namespace nn::kernels {

namespace {
void check_bn(const Tensor& x, const Tensor& gamma, const Tensor& beta, const Tensor& rm, const Tensor& rv) {
  NN_CHECK(x.dim() == 4, "batch_norm2d: input must be (B,C,H,W), got " + x.str());
  const Shape c{x.size(1)};
  NN_CHECK(gamma.shape() == c && beta.shape() == c && rm.shape() == c && rv.shape() == c,
           "batch_norm2d: weight " + gamma.str() + ", bias " + beta.str() + ", running_mean " + rm.str() +
               ", running_var " + rv.str() + " must all be " + shape_str(c) + " for input " + x.str());
}

// y = x * scale[c] + shift[c] (bn_affine), then silu(y) when asked
template <class T>
void apply_affine(Context& ctx, const T* x, T* y, int64_t B, int64_t C, int64_t HW, const std::vector<double>& scale,
                  const std::vector<double>& shift, bool silu) {
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
  for (int64_t bc = 0; bc < B * C; ++bc) {
    const int64_t c = bc % C;
    const T s = static_cast<T>(scale[c]), t = static_cast<T>(shift[c]);
    const T* in = x + bc * HW;
    T* out = y + bc * HW;
    if (silu) {
      for (int64_t i = 0; i < HW; ++i) {
        const T z = bn_affine(in[i], s, t);
        out[i] = z * sigmoid_fast(z);  // as the SiLU op's forward
      }
    } else {
      for (int64_t i = 0; i < HW; ++i) out[i] = bn_affine(in[i], s, t);
    }
  }
}

// Synchronized BN statistics: the per-channel sums and the value count summed over all processes by
// the context's reducer, then the squared deviations about that global mean likewise (the same
// two-pass formula as one process over the whole batch; only the order of the partial sums differs).
template <class Sum, class SqDev>
void synced_channel_stats(Context& ctx, int64_t C, double M, Sum channel_sum, SqDev channel_sq_dev,
                          std::vector<double>& mean, std::vector<double>& var, double& Mg) {
  std::vector<double> buf(C + 1);  // (C sums, count)
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
  for (int64_t c = 0; c < C; ++c) buf[c] = channel_sum(c);
  buf[C] = M;
  ctx.stat_reducer()(buf.data(), C + 1);
  Mg = buf[C];
  for (int64_t c = 0; c < C; ++c) mean[c] = buf[c] / Mg;
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
  for (int64_t c = 0; c < C; ++c) buf[c] = channel_sq_dev(c, mean[c]);
  ctx.stat_reducer()(buf.data(), C);
  for (int64_t c = 0; c < C; ++c) var[c] = buf[c] / Mg;
}
}  // namespace

void batch_norm_scale_shift(const Tensor& gamma, const Tensor& beta, DType dt, const std::vector<double>& mean,
                            const std::vector<double>& invstd, std::vector<double>& scale, std::vector<double>& shift) {
  const Tensor g = gamma.to(dt).contiguous(), bt = beta.to(dt).contiguous();
  const int64_t C = static_cast<int64_t>(mean.size());
  scale.resize(mean.size());
  shift.resize(mean.size());
  dispatch(dt, [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    for (int64_t c = 0; c < C; ++c) {
      scale[c] = g.data<T>()[c] * invstd[c];
      shift[c] = bt.data<T>()[c] - mean[c] * scale[c];
    }
  });
}

Tensor batch_norm2d_train(Context& ctx, const Tensor& x_in, const Tensor& gamma, const Tensor& beta,
                          Tensor& running_mean, Tensor& running_var, const BatchNormParams& p, Tensor* saved_mean,
                          Tensor* saved_invstd, bool silu) {
  check_bn(x_in, gamma, beta, running_mean, running_var);
  Tensor x = x_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3), M = B * HW;
  NN_CHECK(M > 1, "batch_norm2d: training needs more than one value per channel, input is " + x.str());
  Tensor y = Tensor::empty(x.shape(), x.dtype());
  std::vector<double> mean(C), var(C), invstd(C), scale(C), shift(C);
  double Mg = static_cast<double>(M);  // values per channel, over all processes with a stat reducer
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    auto channel_sum = [&](int64_t c) {
      double s = 0;
      for (int64_t b = 0; b < B; ++b) {
        const T* in = px + (b * C + c) * HW;
        s += lane_sum(HW, [in](int64_t i) { return static_cast<double>(in[i]); });
      }
      return s;
    };
    auto channel_sq_dev = [&](int64_t c, double m) {  // two-pass variance: exact enough in float32 for large activations
      double v = 0;
      for (int64_t b = 0; b < B; ++b) {
        const T* in = px + (b * C + c) * HW;
        v += lane_sum(HW, [in, m](int64_t i) {
          const double d = in[i] - m;
          return d * d;
        });
      }
      return v;
    };
    if (ctx.stat_reducer()) {
      synced_channel_stats(ctx, C, static_cast<double>(M), channel_sum, channel_sq_dev, mean, var, Mg);
    } else {
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
      for (int64_t c = 0; c < C; ++c) {
        mean[c] = channel_sum(c) / M;
        var[c] = channel_sq_dev(c, mean[c]) / M;
      }
    }
    for (int64_t c = 0; c < C; ++c) invstd[c] = 1.0 / std::sqrt(var[c] + p.eps);
    batch_norm_scale_shift(gamma, beta, x.dtype(), mean, invstd, scale, shift);
    apply_affine<T>(ctx, px, y.data<T>(), B, C, HW, scale, shift, silu);
  });
  // Running statistics (unbiased variance, as PyTorch), updated in place.
  dispatch(running_mean.dtype(), [&](auto tag_R) {
    using R = NN_TYPE(tag_R);
    R* rm = running_mean.data<R>();
    R* rv = running_var.data<R>();
    NN_CHECK(running_mean.is_contiguous() && running_var.is_contiguous(), "batch_norm2d: running stats must be contiguous");
    for (int64_t c = 0; c < C; ++c) {
      rm[c] = static_cast<R>((1 - p.momentum) * rm[c] + p.momentum * mean[c]);
      rv[c] = static_cast<R>((1 - p.momentum) * rv[c] + p.momentum * var[c] * Mg / (Mg - 1));
    }
  });
  if (saved_mean) {
    *saved_mean = Tensor::empty({C}, DType::F64);
    *saved_invstd = Tensor::empty({C}, DType::F64);
    for (int64_t c = 0; c < C; ++c) {
      saved_mean->data<double>()[c] = mean[c];
      saved_invstd->data<double>()[c] = invstd[c];
    }
  }
  return y;
}

Tensor batch_norm2d_eval(Context& ctx, const Tensor& x_in, const Tensor& gamma, const Tensor& beta,
                         const Tensor& running_mean, const Tensor& running_var, const BatchNormParams& p) {
  check_bn(x_in, gamma, beta, running_mean, running_var);
  Tensor x = x_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  Tensor y = Tensor::empty(x.shape(), x.dtype());
  const std::vector<double> g = gamma.to_vector(), bt = beta.to_vector(), rm = running_mean.to_vector(),
                            rv = running_var.to_vector();
  std::vector<double> scale(C), shift(C);
  for (int64_t c = 0; c < C; ++c) {
    scale[c] = g[c] / std::sqrt(rv[c] + p.eps);
    shift[c] = bt[c] - rm[c] * scale[c];
  }
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T); apply_affine<T>(ctx, x.data<T>(), y.data<T>(), B, C, HW, scale, shift, false); });
  return y;
}

}  // namespace nn::kernels
