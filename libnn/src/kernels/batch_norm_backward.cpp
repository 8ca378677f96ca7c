// batch_norm2d backward. With xhat = (x - mean) * invstd and M = B*H*W values per channel:
//   training: gx = gamma*invstd/M * (M*gy - sum(gy) - xhat*sum(gy*xhat))   (mean/var depend on x)
//   eval:     gx = gamma*invstd * gy                                         (constant statistics)
//   ggamma = sum(gy*xhat), gbeta = sum(gy)
#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/kernels.h"

namespace nn::kernels {

BatchNormGrads batch_norm2d_backward(Context& ctx, const Tensor& x_in, const Tensor& gamma, const Tensor& mean_t,
                                     const Tensor& invstd_t, const Tensor& gy_in, bool training) {
  Tensor x = x_in.contiguous(), gy = gy_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  const double M = static_cast<double>(B * HW);
  const std::vector<double> g = gamma.to_vector(), mean = mean_t.to_vector(), inv = invstd_t.to_vector();
  BatchNormGrads r;
  r.x = Tensor::empty(x.shape(), x.dtype());
  r.gamma = Tensor::empty({C}, gamma.dtype());
  r.beta = Tensor::empty({C}, gamma.dtype());
  std::vector<double> sg(C), sgx(C);
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    const T* pg = gy.data<T>();
    T* po = r.x.data<T>();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static)
    for (int64_t c = 0; c < C; ++c) {
      double a = 0, bsum = 0;
      const double mc = mean[c], ic = inv[c];
      for (int64_t b = 0; b < B; ++b) {
        const T* xi = px + (b * C + c) * HW;
        const T* gi = pg + (b * C + c) * HW;
        a += lane_sum(HW, [gi](int64_t i) { return static_cast<double>(gi[i]); });
        bsum += lane_sum(HW, [gi, xi, mc, ic](int64_t i) { return gi[i] * ((xi[i] - mc) * ic); });
      }
      sg[c] = a;
      sgx[c] = bsum;
      const double k = g[c] * inv[c];
      for (int64_t b = 0; b < B; ++b) {
        const T* xi = px + (b * C + c) * HW;
        const T* gi = pg + (b * C + c) * HW;
        T* oi = po + (b * C + c) * HW;
        if (training) {
          const double kM = k / M;
          for (int64_t i = 0; i < HW; ++i) {
            const double xh = (xi[i] - mc) * ic;
            oi[i] = static_cast<T>(kM * (M * gi[i] - a - xh * bsum));
          }
        } else {
          for (int64_t i = 0; i < HW; ++i) oi[i] = static_cast<T>(k * gi[i]);
        }
      }
    }
  });
  dispatch(gamma.dtype(), [&](auto tag_G) {
    using G = NN_TYPE(tag_G);
    for (int64_t c = 0; c < C; ++c) {
      r.gamma.data<G>()[c] = static_cast<G>(sgx[c]);
      r.beta.data<G>()[c] = static_cast<G>(sg[c]);
    }
  });
  return r;
}

}  // namespace nn::kernels
