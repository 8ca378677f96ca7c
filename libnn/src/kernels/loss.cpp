// Loss kernels: BCE with logits, YOLOv5 focal BCE, CIoU, Dice. Forward and backward together:
// losses only run in training, so all of this lives in nn_autograd.
#include <array>
#include <cmath>

#include "math_inl.h"
#include "nn/dispatch.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {
// Materialise an optional broadcast operand at x's shape (contiguous), or undefined.
Tensor expand_like(const Tensor& t, const Tensor& x, const char* what) {
  if (!t.defined()) return Tensor();
  broadcast_shapes(t.shape(), x.shape(), what);
  NN_CHECK(t.dtype() == x.dtype(), std::string(what) + ": dtype of " + t.str() + " differs from " + x.str());
  return t.expand(x.shape()).contiguous();
}
// Elementwise loss loops split over threads above this size (each element is independent: the
// values do not depend on the thread count).

// q^g for the focal modulating factor: the SPEC's gammas (2 for the seg loss, 1.5 for objectness
// and classes) and 0.5 and 1 (their derivatives) without a pow call, which was most of the losses'
// time over a 320x320 batch of masks; other gammas through pow.
template <class T>
inline T focal_power(T q, T g) {
  if (g == T(2)) return q * q;
  if (g == T(1.5)) return q * std::sqrt(q);
  if (g == T(1)) return q;
  if (g == T(0.5)) return std::sqrt(q);
  if (g == T(0)) return T(1);
  return std::pow(q, g);
}

void check_same(const Tensor& x, const Tensor& t, const char* what) {
  NN_CHECK(x.shape() == t.shape() && x.dtype() == t.dtype(),
           std::string(what) + ": logits " + x.str() + " and targets " + t.str() + " must match");
}
}  // namespace

Tensor bce_with_logits(Context& ctx, const Tensor& x_in, const Tensor& t_in, const Tensor& weight, const Tensor& pos_weight) {
  check_same(x_in, t_in, "bce_with_logits");
  Tensor x = x_in.contiguous(), t = t_in.contiguous();
  Tensor w = expand_like(weight, x, "bce_with_logits weight"), pw = expand_like(pos_weight, x, "bce_with_logits pos_weight");
  Tensor y = Tensor::empty(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T *px = x.data<T>(), *pt = t.data<T>();
    const T* pww = w.defined() ? w.data<T>() : nullptr;
    const T* ppw = pw.defined() ? pw.data<T>() : nullptr;
    T* py = y.data<T>();
    const int64_t n = x.numel();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
    for (int64_t i = 0; i < n; ++i) {
      const T lw = ppw ? (ppw[i] - T(1)) * pt[i] + T(1) : T(1);
      T l = (T(1) - pt[i]) * px[i] + lw * neg_log_sigmoid(px[i]);
      py[i] = pww ? l * pww[i] : l;
    }
  });
  return y;
}

Tensor bce_with_logits_backward(Context& ctx, const Tensor& x_in, const Tensor& t_in, const Tensor& weight, const Tensor& pos_weight,
                                const Tensor& gy_in) {
  Tensor x = x_in.contiguous(), t = t_in.contiguous(), gy = gy_in.contiguous();
  Tensor w = expand_like(weight, x, "bce_with_logits weight"), pw = expand_like(pos_weight, x, "bce_with_logits pos_weight");
  Tensor gx = Tensor::empty(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T *px = x.data<T>(), *pt = t.data<T>(), *pg = gy.data<T>();
    const T* pww = w.defined() ? w.data<T>() : nullptr;
    const T* ppw = pw.defined() ? pw.data<T>() : nullptr;
    T* po = gx.data<T>();
    const int64_t n = x.numel();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
    for (int64_t i = 0; i < n; ++i) {
      const T lw = ppw ? (ppw[i] - T(1)) * pt[i] + T(1) : T(1);
      // d/dx [(1-t) x - lw log s(x)] = (1 - t) - lw * s(-x)
      T d = (T(1) - pt[i]) - lw * sigmoid_fast(-px[i]);
      po[i] = pg[i] * (pww ? d * pww[i] : d);
    }
  });
  return gx;
}

Tensor focal_bce(Context& ctx, const Tensor& x_in, const Tensor& t_in, double gamma, double alpha) {
  check_same(x_in, t_in, "focal_bce");
  Tensor x = x_in.contiguous(), t = t_in.contiguous();
  Tensor y = Tensor::empty(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T *px = x.data<T>(), *pt = t.data<T>();
    T* py = y.data<T>();
    const T g = static_cast<T>(gamma), a = static_cast<T>(alpha);
    const int64_t n = x.numel();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
    for (int64_t i = 0; i < n; ++i) {
      const T v = px[i], tt = pt[i];
      const T bce = (T(1) - tt) * v + neg_log_sigmoid(v);
      const T p = sigmoid_fast(v);
      const T p_t = tt * p + (T(1) - tt) * (T(1) - p);
      const T af = tt * a + (T(1) - tt) * (T(1) - a);
      py[i] = bce * af * focal_power(T(1) - p_t, g);
    }
  });
  return y;
}

Tensor focal_bce_backward(Context& ctx, const Tensor& x_in, const Tensor& t_in, double gamma, double alpha, const Tensor& gy_in) {
  Tensor x = x_in.contiguous(), t = t_in.contiguous(), gy = gy_in.contiguous();
  Tensor gx = Tensor::empty(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T *px = x.data<T>(), *pt = t.data<T>(), *pg = gy.data<T>();
    T* po = gx.data<T>();
    const T g = static_cast<T>(gamma), a = static_cast<T>(alpha);
    const int64_t n = x.numel();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
    for (int64_t i = 0; i < n; ++i) {
      const T v = px[i], tt = pt[i];
      const T bce = (T(1) - tt) * v + neg_log_sigmoid(v);
      const T p = sigmoid_fast(v);
      const T q = T(1) - (tt * p + (T(1) - tt) * (T(1) - p));  // 1 - p_t
      const T af = tt * a + (T(1) - tt) * (T(1) - a);
      // d q / dx = -(2t - 1) p (1 - p);  d bce / dx = p - t
      const T dq = -(T(2) * tt - T(1)) * p * (T(1) - p);
      const T mod = focal_power(q, g);
      const T dmod = q > T(0) ? g * focal_power(q, g - T(1)) * dq : T(0);
      po[i] = pg[i] * af * ((p - tt) * mod + bce * dmod);
    }
  });
  return gx;
}

// ---- CIoU: the formula is written once, on a forward-mode dual number over the 8 box inputs, so the
// backward is exact by construction; alpha's derivative is dropped when it is detached (YOLOv5).
namespace {
struct Dual {
  double v = 0;
  std::array<double, 8> d{};
};
inline Dual cst(double v) { return Dual{v, {}}; }
inline Dual operator+(const Dual& a, const Dual& b) {
  Dual r{a.v + b.v, {}};
  for (int i = 0; i < 8; ++i) r.d[i] = a.d[i] + b.d[i];
  return r;
}
inline Dual operator-(const Dual& a, const Dual& b) {
  Dual r{a.v - b.v, {}};
  for (int i = 0; i < 8; ++i) r.d[i] = a.d[i] - b.d[i];
  return r;
}
inline Dual operator*(const Dual& a, const Dual& b) {
  Dual r{a.v * b.v, {}};
  for (int i = 0; i < 8; ++i) r.d[i] = a.d[i] * b.v + a.v * b.d[i];
  return r;
}
inline Dual operator/(const Dual& a, const Dual& b) {
  Dual r{a.v / b.v, {}};
  for (int i = 0; i < 8; ++i) r.d[i] = (a.d[i] * b.v - a.v * b.d[i]) / (b.v * b.v);
  return r;
}
inline Dual dmin(const Dual& a, const Dual& b) { return a.v <= b.v ? a : b; }
inline Dual dmax(const Dual& a, const Dual& b) { return a.v >= b.v ? a : b; }
inline Dual clamp0(const Dual& a) { return a.v > 0 ? a : cst(0); }
inline Dual datan(const Dual& a) {
  Dual r{std::atan(a.v), {}};
  const double k = 1.0 / (1.0 + a.v * a.v);
  for (int i = 0; i < 8; ++i) r.d[i] = a.d[i] * k;
  return r;
}

// YOLOv5 v7 bbox_iou(xywh=True, CIoU=True), eps 1e-7.
Dual ciou_dual(const double* b1, const double* b2, bool detach_alpha) {
  Dual in[8];
  for (int i = 0; i < 8; ++i) {
    in[i].v = i < 4 ? b1[i] : b2[i - 4];
    in[i].d[i] = 1;
  }
  const Dual half = cst(0.5), eps = cst(1e-7);
  const Dual &x1 = in[0], &y1 = in[1], &w1 = in[2], &h1 = in[3], &x2 = in[4], &y2 = in[5], &w2 = in[6], &h2 = in[7];
  const Dual b1x1 = x1 - w1 * half, b1x2 = x1 + w1 * half, b1y1 = y1 - h1 * half, b1y2 = y1 + h1 * half;
  const Dual b2x1 = x2 - w2 * half, b2x2 = x2 + w2 * half, b2y1 = y2 - h2 * half, b2y2 = y2 + h2 * half;
  const Dual inter = clamp0(dmin(b1x2, b2x2) - dmax(b1x1, b2x1)) * clamp0(dmin(b1y2, b2y2) - dmax(b1y1, b2y1));
  const Dual uni = w1 * h1 + w2 * h2 - inter + eps;
  const Dual iou = inter / uni;
  const Dual cw = dmax(b1x2, b2x2) - dmin(b1x1, b2x1);
  const Dual ch = dmax(b1y2, b2y2) - dmin(b1y1, b2y1);
  const Dual c2 = cw * cw + ch * ch + eps;
  const Dual dx = b2x1 + b2x2 - b1x1 - b1x2, dy = b2y1 + b2y2 - b1y1 - b1y2;
  const Dual rho2 = (dx * dx + dy * dy) * cst(0.25);
  const Dual da = datan(w2 / h2) - datan(w1 / h1);
  const Dual v = cst(4.0 / (M_PI * M_PI)) * da * da;
  Dual alpha = v / (v - iou + cst(1.0 + 1e-7));
  if (detach_alpha) alpha = cst(alpha.v);
  return iou - (rho2 / c2 + v * alpha);
}

void check_boxes(const Tensor& a, const Tensor& b) {
  NN_CHECK(a.dim() == 2 && a.size(1) == 4 && a.shape() == b.shape(),
           "ciou: boxes must both be (N,4) as x,y,w,h, got " + a.str() + " and " + b.str());
}
}  // namespace

Tensor ciou(const Tensor& box1, const Tensor& box2) {
  check_boxes(box1, box2);
  const std::vector<double> a = box1.to_vector(), b = box2.to_vector();
  const int64_t n = box1.size(0);
  std::vector<double> out(n);
  for (int64_t i = 0; i < n; ++i) out[i] = ciou_dual(&a[4 * i], &b[4 * i], true).v;
  return Tensor::from_data({n}, out).to(box1.dtype());
}

void ciou_backward(const Tensor& box1, const Tensor& box2, const Tensor& gy, bool detach_alpha, Tensor* g1, Tensor* g2) {
  check_boxes(box1, box2);
  const std::vector<double> a = box1.to_vector(), b = box2.to_vector(), g = gy.to_vector();
  const int64_t n = box1.size(0);
  std::vector<double> ga(4 * n), gb(4 * n);
  for (int64_t i = 0; i < n; ++i) {
    const Dual r = ciou_dual(&a[4 * i], &b[4 * i], detach_alpha);
    for (int k = 0; k < 4; ++k) {
      ga[4 * i + k] = g[i] * r.d[k];
      gb[4 * i + k] = g[i] * r.d[4 + k];
    }
  }
  if (g1) *g1 = Tensor::from_data({n, 4}, ga).to(box1.dtype());
  if (g2) *g2 = Tensor::from_data({n, 4}, gb).to(box2.dtype());
}

// ---- Dice ----
namespace {
struct DiceStats {
  std::vector<double> inter, psum, tsum;
  std::vector<bool> included;
  int64_t n_included = 0;
};
// Per (image, class) plane sums in parallel, then combined in plane order: the same values for any
// thread count.
template <class T>
DiceStats dice_stats(Context& ctx, const T* x, const T* t, int64_t B, int64_t C, int64_t HW) {
  DiceStats s{std::vector<double>(C), std::vector<double>(C), std::vector<double>(C), std::vector<bool>(C), 0};
  const int64_t planes = B * C;
  std::vector<double> inter(planes), psum(planes), tsum(planes);
  std::vector<char> predicted(planes, 0);
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (planes * HW > tiling::kElementwiseParallelMin)
  for (int64_t bc = 0; bc < planes; ++bc) {
    const T* xi = x + bc * HW;
    const T* ti = t + bc * HW;
    double in = 0, ps = 0, ts = 0;
    bool pred = false;
    for (int64_t i = 0; i < HW; ++i) {
      const double p = sigmoid_t(static_cast<double>(xi[i]));
      in += p * ti[i];
      ps += p;
      ts += ti[i];
      pred = pred || p > 0.5;
    }
    inter[bc] = in, psum[bc] = ps, tsum[bc] = ts, predicted[bc] = pred;
  }
  std::vector<bool> any_pred(C, false);
  for (int64_t bc = 0; bc < planes; ++bc) {
    const int64_t c = bc % C;
    s.inter[c] += inter[bc], s.psum[c] += psum[bc], s.tsum[c] += tsum[bc];
    if (predicted[bc]) any_pred[c] = true;
  }
  for (int64_t c = 0; c < C; ++c) {
    s.included[c] = s.tsum[c] > 0 || any_pred[c];
    s.n_included += s.included[c];
  }
  return s;
}
}  // namespace

Tensor dice_loss(Context& ctx, const Tensor& logits, const Tensor& targets) {
  check_same(logits, targets, "dice_loss");
  NN_CHECK(logits.dim() == 4, "dice_loss: expects (B,C,H,W), got " + logits.str());
  Tensor x = logits.contiguous(), t = targets.contiguous();
  double loss = 0;
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    DiceStats s = dice_stats(ctx, x.data<T>(), t.data<T>(), x.size(0), x.size(1), x.size(2) * x.size(3));
    for (int64_t c = 0; c < x.size(1); ++c)
      if (s.included[c]) loss += 1.0 - (2 * s.inter[c] + 1) / (s.psum[c] + s.tsum[c] + 1);
    if (s.n_included) loss /= s.n_included;
  });
  return Tensor::scalar(loss, logits.dtype());
}

Tensor dice_loss_backward(Context& ctx, const Tensor& logits, const Tensor& targets, double gy) {
  Tensor x = logits.contiguous(), t = targets.contiguous();
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  Tensor gx = Tensor::zeros(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    DiceStats s = dice_stats(ctx, x.data<T>(), t.data<T>(), B, C, HW);
    if (s.n_included == 0) return;
    const T* px = x.data<T>();
    const T* pt = t.data<T>();
    T* po = gx.data<T>();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (B * C * HW > tiling::kElementwiseParallelMin)
    for (int64_t bc = 0; bc < B * C; ++bc) {
      const int64_t c = bc % C;
      if (!s.included[c]) continue;
      const double den = s.psum[c] + s.tsum[c] + 1, num = 2 * s.inter[c] + 1;
      const double k = -gy / s.n_included / (den * den);
      for (int64_t i = 0; i < HW; ++i) {
        const int64_t o = bc * HW + i;
        const double p = sigmoid_t(static_cast<double>(px[o]));
        // d dice / dp = (2 t den - num) / den^2
        po[o] = static_cast<T>(k * (2 * pt[o] * den - num) * p * (1 - p));
      }
    }
  });
  return gx;
}

}  // namespace nn::kernels
