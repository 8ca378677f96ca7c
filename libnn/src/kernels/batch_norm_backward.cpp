// batch_norm2d backward. With xhat = (x - mean) * invstd and M = B*H*W values per channel:
//   training: gx = gamma*invstd/M * (M*gy - sum(gy) - xhat*sum(gy*xhat))   (mean/var depend on x)
//   eval:     gx = gamma*invstd * gy                                         (constant statistics)
//   ggamma = sum(gy*xhat), gbeta = sum(gy)
#include <vector>

#include "batch_norm_inl.h"
#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/kernels.h"

namespace nn::kernels {

namespace {

// Channel c's sums over its B planes: a = sum(gz), bsum = sum(gz * xhat).
template <class T>
void bn_channel_sums(const T* px, const T* gz, int64_t B, int64_t C, int64_t HW, int64_t c, double mc, double ic,
                     double& a, double& bsum) {
  a = 0, bsum = 0;
  for (int64_t b = 0; b < B; ++b) {
    const T* xi = px + (b * C + c) * HW;
    const T* gi = gz + (b * C + c) * HW;
    a += lane_sum(HW, [gi](int64_t i) { return static_cast<double>(gi[i]); });
    bsum += lane_sum(HW, [gi, xi, mc, ic](int64_t i) { return gi[i] * ((xi[i] - mc) * ic); });
  }
}

// Channel c's input gradient, training mode: gx = k/M * (M*gz - a - xhat*bsum), k = gamma*invstd.
// gz may be the output itself (the fused backward computes gz in place).
template <class T>
void bn_train_input_grad(const T* px, const T* gz, T* po, int64_t B, int64_t C, int64_t HW, int64_t c, double k,
                         double M, double mc, double ic, double a, double bsum) {
  const double kM = k / M;
  for (int64_t b = 0; b < B; ++b) {
    const T* xi = px + (b * C + c) * HW;
    const T* gi = gz + (b * C + c) * HW;
    T* oi = po + (b * C + c) * HW;
    for (int64_t i = 0; i < HW; ++i) {
      const double xh = (xi[i] - mc) * ic;
      oi[i] = static_cast<T>(kM * (M * gi[i] - a - xh * bsum));
    }
  }
}

// ggamma = sum(gy*xhat), gbeta = sum(gy) per channel, in gamma's dtype.
void write_affine_grads(BatchNormGrads& r, const Tensor& gamma, const std::vector<double>& sg,
                        const std::vector<double>& sgx) {
  const int64_t C = static_cast<int64_t>(sg.size());
  r.gamma = Tensor::empty({C}, gamma.dtype());
  r.beta = Tensor::empty({C}, gamma.dtype());
  dispatch(gamma.dtype(), [&](auto tag_G) {
    using G = NN_TYPE(tag_G);
    for (int64_t c = 0; c < C; ++c) {
      r.gamma.data<G>()[c] = static_cast<G>(sgx[c]);
      r.beta.data<G>()[c] = static_cast<G>(sg[c]);
    }
  });
}

// Synchronized BN (a context with a stat reducer): the input gradient needs the channel sums and the
// count over all processes' batches, as the forward's statistics were; gamma's and beta's gradients
// stay this process's sums (the data-parallel gradient reduction sums them over the processes).
// Returns the global count; sg/sgx (local) are left as they are, gsg/gsgx get the global sums.
double reduce_grad_sums(Context& ctx, const std::vector<double>& sg, const std::vector<double>& sgx, double M,
                        std::vector<double>& gsg, std::vector<double>& gsgx) {
  const size_t C = sg.size();
  std::vector<double> buf(2 * C + 1);  // (C sums of gz, C sums of gz * xhat, count)
  std::copy(sg.begin(), sg.end(), buf.begin());
  std::copy(sgx.begin(), sgx.end(), buf.begin() + C);
  buf[2 * C] = M;
  ctx.stat_reducer()(buf.data(), static_cast<int64_t>(buf.size()));
  gsg.assign(buf.begin(), buf.begin() + C);
  gsgx.assign(buf.begin() + C, buf.begin() + 2 * C);
  return buf[2 * C];
}

// The synchronized training-mode input gradient of every channel from gz (gy, or the fused backward's
// gz already in po): local sums, their reduction over the processes, then gx.
template <class T>
void synced_train_input_grad(Context& ctx, const T* px, const T* gz, T* po, int64_t B, int64_t C, int64_t HW,
                             const std::vector<double>& g, const std::vector<double>& mean,
                             const std::vector<double>& inv, std::vector<double>& sg, std::vector<double>& sgx) {
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
  for (int64_t c = 0; c < C; ++c) bn_channel_sums(px, gz, B, C, HW, c, mean[c], inv[c], sg[c], sgx[c]);
  std::vector<double> gsg, gsgx;
  const double Mg = reduce_grad_sums(ctx, sg, sgx, static_cast<double>(B * HW), gsg, gsgx);
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
  for (int64_t c = 0; c < C; ++c)
    bn_train_input_grad(px, gz, po, B, C, HW, c, g[c] * inv[c], Mg, mean[c], inv[c], gsg[c], gsgx[c]);
}

}  // namespace

BatchNormGrads batch_norm2d_backward(Context& ctx, const Tensor& x_in, const Tensor& gamma, const Tensor& mean_t,
                                     const Tensor& invstd_t, const Tensor& gy_in, bool training) {
  Tensor x = x_in.contiguous(), gy = gy_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  const double M = static_cast<double>(B * HW);
  const std::vector<double> g = gamma.to_vector(), mean = mean_t.to_vector(), inv = invstd_t.to_vector();
  BatchNormGrads r;
  r.x = Tensor::empty(x.shape(), x.dtype());
  std::vector<double> sg(C), sgx(C);
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    const T* pg = gy.data<T>();
    T* po = r.x.data<T>();
    if (training && ctx.stat_reducer()) {
      synced_train_input_grad(ctx, px, pg, po, B, C, HW, g, mean, inv, sg, sgx);
      return;
    }
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
    for (int64_t c = 0; c < C; ++c) {
      bn_channel_sums(px, pg, B, C, HW, c, mean[c], inv[c], sg[c], sgx[c]);
      const double k = g[c] * inv[c];
      if (training) {
        bn_train_input_grad(px, pg, po, B, C, HW, c, k, M, mean[c], inv[c], sg[c], sgx[c]);
      } else {
        for (int64_t b = 0; b < B; ++b) {
          const T* gi = pg + (b * C + c) * HW;
          T* oi = po + (b * C + c) * HW;
          for (int64_t i = 0; i < HW; ++i) oi[i] = static_cast<T>(k * gi[i]);
        }
      }
    }
  });
  write_affine_grads(r, gamma, sg, sgx);
  return r;
}

BatchNormGrads batch_norm2d_silu_backward(Context& ctx, const Tensor& x_in, const Tensor& gamma, const Tensor& beta,
                                          const Tensor& mean_t, const Tensor& invstd_t, const Tensor& gy_in) {
  Tensor x = x_in.contiguous(), gy = gy_in.contiguous();
  NN_CHECK(gy.shape() == x.shape(), "batch_norm2d_silu_backward: gradient " + gy.str() + " for input " + x.str());
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  const double M = static_cast<double>(B * HW);
  const std::vector<double> g = gamma.to_vector(), mean = mean_t.to_vector(), inv = invstd_t.to_vector();
  std::vector<double> scale, shift, sg(C), sgx(C);
  batch_norm_scale_shift(gamma, beta, x.dtype(), mean, inv, scale, shift);
  BatchNormGrads r;
  r.x = Tensor::empty(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    const T* pg = gy.data<T>();
    T* po = r.x.data<T>();
    // gz = gy * silu'(z) of channel c into the output, z recomputed as the forward computed it.
    auto silu_gz = [&](int64_t c) {
      const T s = static_cast<T>(scale[c]), t = static_cast<T>(shift[c]);
      for (int64_t b = 0; b < B; ++b) {
        const T* xi = px + (b * C + c) * HW;
        const T* gi = pg + (b * C + c) * HW;
        T* oi = po + (b * C + c) * HW;
        for (int64_t i = 0; i < HW; ++i) oi[i] = silu_grad(gi[i], bn_affine(xi[i], s, t));
      }
    };
    if (ctx.stat_reducer()) {  // synchronized BN: all channels' gz, then the reduced sums and gx
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
      for (int64_t c = 0; c < C; ++c) silu_gz(c);
      synced_train_input_grad(ctx, px, static_cast<const T*>(po), po, B, C, HW, g, mean, inv, sg, sgx);
      return;
    }
    // Per channel (its B planes stay in cache between the passes): gz, then the sums and gx in place.
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
    for (int64_t c = 0; c < C; ++c) {
      silu_gz(c);
      bn_channel_sums(px, static_cast<const T*>(po), B, C, HW, c, mean[c], inv[c], sg[c], sgx[c]);
      bn_train_input_grad(px, static_cast<const T*>(po), po, B, C, HW, c, g[c] * inv[c], M, mean[c], inv[c], sg[c],
                          sgx[c]);
    }
  });
  write_affine_grads(r, gamma, sg, sgx);
  return r;
}

}  // namespace nn::kernels
