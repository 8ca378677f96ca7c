// Elementwise forward kernels: unary maps and broadcasting binary ops.
#include <algorithm>
#include <cmath>

#include "nn/dispatch.h"
#include "nn/kernels.h"
#include "math_inl.h"
#include "tiling.h"

namespace nn::kernels {

namespace {

template <class T>
inline T apply_unary(T x, UnaryOp op, T a, T b) {
  switch (op) {
    case UnaryOp::Neg: return -x;
    case UnaryOp::Exp: return std::exp(x);
    case UnaryOp::Log: return std::log(x);
    case UnaryOp::Sigmoid: return sigmoid_t(x);
    case UnaryOp::SiLU: return x * sigmoid_t(x);
    case UnaryOp::ReLU: return x > 0 ? x : T(0);
    case UnaryOp::Atan: return std::atan(x);
    case UnaryOp::Pow: return std::pow(x, a);
    case UnaryOp::Clamp: return x < a ? a : (x > b ? b : x);
    case UnaryOp::Affine: return a * x + b;
  }
  return x;
}

template <class T, class F>
void map_unary(Context& ctx, const T* x, T* y, int64_t n, F f) {
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
  for (int64_t i = 0; i < n; ++i) y[i] = f(x[i]);
}

// How a contiguous 4-D operand of a binary op maps onto the (B,C,H,W) output: the whole tensor, one
// value per plane (B,C,1,1: channel attention's scale) or one plane per image (B,1,H,W: spatial
// attention's map).
enum class PlaneBroadcast { Full, ValuePerPlane, PlanePerImage, None };

PlaneBroadcast plane_broadcast(const Tensor& t, const Shape& out) {
  if (!t.is_contiguous() || t.dim() != 4 || out.size() != 4 || t.size(0) != out[0]) return PlaneBroadcast::None;
  if (t.shape() == out) return PlaneBroadcast::Full;
  if (t.size(1) == out[1] && t.size(2) == 1 && t.size(3) == 1) return PlaneBroadcast::ValuePerPlane;
  if (t.size(1) == 1 && t.size(2) == out[2] && t.size(3) == out[3]) return PlaneBroadcast::PlanePerImage;
  return PlaneBroadcast::None;
}

// y (B,C,H,W) = f(a, b) plane by plane, planes split over threads; each operand read as its
// PlaneBroadcast says. The same single operation per element as the strided loop (equal values).
template <class T, class F>
void binary_planes(Context& ctx, const T* pa, PlaneBroadcast ka, const T* pb, PlaneBroadcast kb, T* py,
                   const Shape& out, F f) {
  const int64_t C = out[1], HW = out[2] * out[3], planes = out[0] * C;
  auto operand = [&](const T* p, PlaneBroadcast k, int64_t plane) {
    return k == PlaneBroadcast::Full ? p + plane * HW
                                     : k == PlaneBroadcast::ValuePerPlane ? p + plane : p + (plane / C) * HW;
  };
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (planes * HW > tiling::kElementwiseParallelMin)
  for (int64_t pc = 0; pc < planes; ++pc) {
    const T* xa = operand(pa, ka, pc);
    const T* xb = operand(pb, kb, pc);
    T* yo = py + pc * HW;
    if (ka == PlaneBroadcast::ValuePerPlane) {
      const T u = *xa;
      for (int64_t i = 0; i < HW; ++i) yo[i] = f(u, xb[i]);
    } else if (kb == PlaneBroadcast::ValuePerPlane) {
      const T v = *xb;
      for (int64_t i = 0; i < HW; ++i) yo[i] = f(xa[i], v);
    } else {
      for (int64_t i = 0; i < HW; ++i) yo[i] = f(xa[i], xb[i]);
    }
  }
}

}  // namespace

Tensor unary(Context& ctx, const Tensor& x_in, UnaryOp op, UnaryArgs args) {
  Tensor x = x_in.contiguous();
  Tensor y = Tensor::empty(x.shape(), x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T a = static_cast<T>(args.a), b = static_cast<T>(args.b);
    const T* px = x.data<T>();
    T* py = y.data<T>();
    // Switch outside the loop so each op gets its own vectorisable loop.
    switch (op) {
      case UnaryOp::SiLU: map_unary(ctx, px, py, x.numel(), [](T v) { return v * sigmoid_fast(v); }); break;
      case UnaryOp::Sigmoid: map_unary(ctx, px, py, x.numel(), [](T v) { return sigmoid_fast(v); }); break;
      case UnaryOp::ReLU: map_unary(ctx, px, py, x.numel(), [](T v) { return v > 0 ? v : T(0); }); break;
      case UnaryOp::Affine: map_unary(ctx, px, py, x.numel(), [a, b](T v) { return a * v + b; }); break;
      default: map_unary(ctx, px, py, x.numel(), [op, a, b](T v) { return apply_unary(v, op, a, b); }); break;
    }
  });
  return y;
}

Tensor binary(Context& ctx, const Tensor& a, const Tensor& b, BinaryOp op) {
  NN_CHECK(a.dtype() == b.dtype(), std::string("binary op: dtypes differ: ") + a.str() + " vs " + b.str());
  const Shape out_shape = broadcast_shapes(a.shape(), b.shape(), "binary op");
  Tensor y = Tensor::empty(out_shape, a.dtype());
  dispatch(a.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    auto f = [op](T u, T v) -> T {
      switch (op) {
        case BinaryOp::Add: return u + v;
        case BinaryOp::Sub: return u - v;
        case BinaryOp::Mul: return u * v;
        case BinaryOp::Div: return u / v;
      }
      return u;
    };
    T* py = y.data<T>();
    const int64_t n = y.numel();
    const PlaneBroadcast ka = plane_broadcast(a, out_shape), kb = plane_broadcast(b, out_shape);
    const bool planes = ka != PlaneBroadcast::None && kb != PlaneBroadcast::None &&
                        (ka == PlaneBroadcast::Full || kb == PlaneBroadcast::Full) && ka != kb;
    if (planes) {
      // attention scales: threaded, one vectorisable loop per plane and op
      const T* pa = a.data<T>();
      const T* pb = b.data<T>();
      switch (op) {
        case BinaryOp::Add: binary_planes(ctx, pa, ka, pb, kb, py, out_shape, [](T u, T v) { return u + v; }); break;
        case BinaryOp::Sub: binary_planes(ctx, pa, ka, pb, kb, py, out_shape, [](T u, T v) { return u - v; }); break;
        case BinaryOp::Mul: binary_planes(ctx, pa, ka, pb, kb, py, out_shape, [](T u, T v) { return u * v; }); break;
        case BinaryOp::Div: binary_planes(ctx, pa, ka, pb, kb, py, out_shape, [](T u, T v) { return u / v; }); break;
      }
    } else if (a.shape() == b.shape() && a.is_contiguous() && b.is_contiguous()) {
      const T* pa = a.data<T>();
      const T* pb = b.data<T>();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (n > tiling::kElementwiseParallelMin)
      for (int64_t i = 0; i < n; ++i) py[i] = f(pa[i], pb[i]);
    } else {
      const Tensor ea = a.expand(out_shape), eb = b.expand(out_shape);
      const T* pa = ea.data<T>();
      const T* pb = eb.data<T>();
      const Shape ys = y.strides();
      strided_for_each<3>(out_shape, {&ys, &ea.strides(), &eb.strides()},
                          [&](const std::array<int64_t, 3>& o, int64_t cnt, const std::array<int64_t, 3>& s) {
                            for (int64_t i = 0; i < cnt; ++i)
                              py[o[0] + i * s[0]] = f(pa[o[1] + i * s[1]], pb[o[2] + i * s[2]]);
                          });
    }
  });
  return y;
}

Tensor mul_sum_to(Context& ctx, const Tensor& a, const Tensor& b, const Shape& shape) {
  if (a.shape() != b.shape() || a.dtype() != b.dtype() || !a.is_contiguous() || !b.is_contiguous()) return Tensor();
  const Tensor probe = Tensor::empty(shape, a.dtype());
  const PlaneBroadcast k = plane_broadcast(probe, a.shape());
  if (k != PlaneBroadcast::ValuePerPlane && k != PlaneBroadcast::PlanePerImage) return Tensor();
  const int64_t B = a.size(0), C = a.size(1), HW = a.size(2) * a.size(3);
  Tensor out = probe;
  dispatch(a.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* pa = a.data<T>();
    const T* pb = b.data<T>();
    T* po = out.data<T>();
    if (k == PlaneBroadcast::ValuePerPlane) {  // (B,C,1,1): one sum per plane
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (B * C * HW > tiling::kElementwiseParallelMin)
      for (int64_t pc = 0; pc < B * C; ++pc) {
        const T* xa = pa + pc * HW;
        const T* xb = pb + pc * HW;
        po[pc] = static_cast<T>(lane_sum(HW, [xa, xb](int64_t i) { return static_cast<double>(xa[i] * xb[i]); }));
      }
      return;
    }
    // (B,1,H,W): per image, sums over the channels position by position, in chunks of positions
    constexpr int64_t kChunk = tiling::kChannelSumChunk;
    const int64_t chunks = (HW + kChunk - 1) / kChunk;
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (B * C * HW > tiling::kElementwiseParallelMin)
    for (int64_t bc = 0; bc < B * chunks; ++bc) {
      const int64_t bi = bc / chunks, i0 = (bc % chunks) * kChunk, n = std::min(kChunk, HW - i0);
      double acc[kChunk] = {};
      for (int64_t c = 0; c < C; ++c) {
        const T* xa = pa + (bi * C + c) * HW + i0;
        const T* xb = pb + (bi * C + c) * HW + i0;
        for (int64_t i = 0; i < n; ++i) acc[i] += static_cast<double>(xa[i] * xb[i]);
      }
      for (int64_t i = 0; i < n; ++i) po[bi * HW + i0 + i] = static_cast<T>(acc[i]);
    }
  });
  return out;
}

Tensor broadcast_scaled(Context& ctx, const Tensor& x_in, const Shape& full, double scale) {
  const Tensor x = x_in.contiguous();
  const PlaneBroadcast k = plane_broadcast(x, full);
  if (k != PlaneBroadcast::ValuePerPlane && k != PlaneBroadcast::PlanePerImage) return Tensor();
  const int64_t C = full[1], HW = full[2] * full[3], planes = full[0] * C;
  Tensor y = Tensor::empty(full, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T s = static_cast<T>(scale);
    const T* px = x.data<T>();
    T* py = y.data<T>();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (planes * HW > tiling::kElementwiseParallelMin)
    for (int64_t pc = 0; pc < planes; ++pc) {
      T* yo = py + pc * HW;
      if (k == PlaneBroadcast::ValuePerPlane) {
        const T v = s * px[pc];
        for (int64_t i = 0; i < HW; ++i) yo[i] = v;
      } else {
        const T* xi = px + (pc / C) * HW;
        for (int64_t i = 0; i < HW; ++i) yo[i] = s * xi[i];
      }
    }
  });
  return y;
}

}  // namespace nn::kernels
