// Reductions over axes (sum, mean, max) and softmax / log-softmax along one axis.
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "nn/dispatch.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {

struct ReducePlan {
  std::vector<int64_t> order;  // kept axes first, then reduced axes
  Shape out_shape;             // with or without the reduced axes, per keepdim
  int64_t outer = 1, inner = 1;
};

ReducePlan plan_reduce(const Shape& shape, std::vector<int64_t> axes, bool keepdim, const char* what) {
  const int64_t nd = static_cast<int64_t>(shape.size());
  std::vector<bool> red(nd, axes.empty());
  for (auto a : axes) red[wrap_axis(a, nd, what)] = true;
  ReducePlan p;
  for (int64_t i = 0; i < nd; ++i)
    if (!red[i]) {
      p.order.push_back(i);
      p.outer *= shape[i];
      p.out_shape.push_back(shape[i]);
    }
  if (keepdim) {
    p.out_shape.clear();
    for (int64_t i = 0; i < nd; ++i) p.out_shape.push_back(red[i] ? 1 : shape[i]);
  }
  for (int64_t i = 0; i < nd; ++i)
    if (red[i]) {
      p.order.push_back(i);
      p.inner *= shape[i];
    }
  return p;
}

// Visit x in the plan's order: fn(out_index, value, flat_input_index) for each element, with all
// `inner` elements of one output visited consecutively.
template <class T, class Fn>
void visit_planned(const Tensor& x, const ReducePlan& p, Fn&& fn) {
  const Tensor xp = x.permute(p.order);
  const Shape flat = contiguous_strides(x.shape());
  Shape flat_p(p.order.size());
  for (size_t i = 0; i < p.order.size(); ++i) flat_p[i] = flat[p.order[i]];
  const T* base = x.data<T>();
  int64_t count = 0;
  const int64_t inner = std::max<int64_t>(p.inner, 1);
  strided_for_each<2>(xp.shape(), {&xp.strides(), &flat_p},
                      [&](const std::array<int64_t, 2>& o, int64_t n, const std::array<int64_t, 2>& s) {
                        for (int64_t i = 0; i < n; ++i, ++count)
                          fn(count / inner, base[o[0] + i * s[0]], o[1] + i * s[1]);
                      });
}

// The fast path of the reductions the model runs (spatial attention: mean / max over channels of
// (B,C,H,W); channel attention: mean over H,W): a contiguous input whose reduced axes are one run
// of adjacent dims, seen as (pre, red, post). fn(out_index, value, flat_input_index) is called in
// the same per-output order as visit_planned (reduced index ascending), so results are identical
// to the generic path bit for bit; the inner loop walks memory in order.
struct MiddleBlock {
  int64_t pre = 1, red = 1, post = 1;
};
bool middle_block(const Tensor& x, const std::vector<int64_t>& axes, MiddleBlock& mb) {
  if (!x.is_contiguous()) return false;
  const int64_t nd = x.dim();
  std::vector<bool> r(nd, axes.empty());
  for (auto a : axes) r[wrap_axis(a, nd, "reduce")] = true;
  int64_t first = -1, last = -1;
  for (int64_t i = 0; i < nd; ++i)
    if (r[i]) {
      if (first < 0) first = i;
      else if (last != i - 1) return false;  // not one run
      last = i;
    }
  if (first < 0) return false;
  for (int64_t i = 0; i < nd; ++i) (i < first ? mb.pre : i <= last ? mb.red : mb.post) *= x.size(i);
  return true;
}

template <class T, class Fn>
void visit_middle(const Tensor& x, const MiddleBlock& mb, Fn&& fn) {
  const T* base = x.data<T>();
  for (int64_t a = 0; a < mb.pre; ++a)
    for (int64_t r = 0; r < mb.red; ++r) {
      const int64_t in0 = (a * mb.red + r) * mb.post, out0 = a * mb.post;
      for (int64_t j = 0; j < mb.post; ++j) fn(out0 + j, base[in0 + j], in0 + j);
    }
}

// Runs fn over x in per-output reduced order, by the fast path when it applies.
template <class T, class Fn>
void visit_reduce(const Tensor& x, const std::vector<int64_t>& axes, const ReducePlan& p, Fn&& fn) {
  MiddleBlock mb;
  if (middle_block(x, axes, mb)) visit_middle<T>(x, mb, fn);
  else visit_planned<T>(x, p, fn);
}

// acc[o] += sum over the reduced block, in reduced order (bitwise equal to the generic visit).
// With post == 1 (mean over H,W) the running sum stays in a register instead of acc[o].
template <class T>
void sum_into(const Tensor& x, const std::vector<int64_t>& axes, const ReducePlan& p, std::vector<double>& acc) {
  MiddleBlock mb;
  if (middle_block(x, axes, mb) && mb.post == 1) {
    const T* base = x.data<T>();
    for (int64_t a = 0; a < mb.pre; ++a) {
      double s = acc[a];
      const T* in = base + a * mb.red;
      for (int64_t r = 0; r < mb.red; ++r) s += in[r];
      acc[a] = s;
    }
    return;
  }
  visit_reduce<T>(x, axes, p, [&](int64_t o, T v, int64_t) { acc[o] += v; });
}

}  // namespace

Tensor sum(const Tensor& x, std::vector<int64_t> axes, bool keepdim) {
  ReducePlan p = plan_reduce(x.shape(), axes, keepdim, "sum");
  Tensor y = Tensor::zeros(p.out_shape, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    std::vector<double> acc(p.outer, 0.0);
    sum_into<T>(x, axes, p, acc);
    T* py = y.data<T>();
    for (int64_t i = 0; i < p.outer; ++i) py[i] = static_cast<T>(acc[i]);
  });
  return y;
}

Tensor mean(const Tensor& x, std::vector<int64_t> axes, bool keepdim) {
  ReducePlan p = plan_reduce(x.shape(), axes, keepdim, "mean");
  NN_CHECK(p.inner > 0, "mean: reducing over an empty axis of " + x.str());
  Tensor y = Tensor::zeros(p.out_shape, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    std::vector<double> acc(p.outer, 0.0);
    sum_into<T>(x, axes, p, acc);
    T* py = y.data<T>();
    for (int64_t i = 0; i < p.outer; ++i) py[i] = static_cast<T>(acc[i] / static_cast<double>(p.inner));
  });
  return y;
}

Tensor max(const Tensor& x, std::vector<int64_t> axes, bool keepdim, std::vector<int64_t>* argmax) {
  ReducePlan p = plan_reduce(x.shape(), axes, keepdim, "max");
  NN_CHECK(p.inner > 0, "max: reducing over an empty axis of " + x.str());
  Tensor y = Tensor::empty(p.out_shape, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    std::vector<T> best(p.outer, -std::numeric_limits<T>::infinity());
    std::vector<int64_t> idx(p.outer, -1);
    visit_reduce<T>(x, axes, p, [&](int64_t o, T v, int64_t flat) {
      // NaN propagates, as in PyTorch; otherwise the first maximum wins.
      if (idx[o] < 0 || v > best[o] || (std::isnan(v) && !std::isnan(best[o]))) {
        best[o] = v;
        idx[o] = flat;
      }
    });
    T* py = y.data<T>();
    for (int64_t i = 0; i < p.outer; ++i) py[i] = best[i];
    if (argmax) *argmax = std::move(idx);
  });
  return y;
}

// One plane per (image, channel), split over threads; the sum in float64 in memory order, as
// mean's fast path for a reduction over the last axes, so the values are equal bit for bit.
Tensor spatial_mean(Context& ctx, const Tensor& x_in) {
  NN_CHECK(x_in.dim() == 4 && x_in.size(2) * x_in.size(3) > 0,
           "spatial_mean: expects (B,C,H,W) with H*W > 0, got " + x_in.str());
  const Tensor x = x_in.contiguous();
  const int64_t BC = x.size(0) * x.size(1), HW = x.size(2) * x.size(3);
  Tensor y = Tensor::empty({x.size(0), x.size(1)}, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    T* py = y.data<T>();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (BC * HW > tiling::kCopyParallelMin)
    for (int64_t i = 0; i < BC; ++i) {
      double s = 0.0;
      const T* in = px + i * HW;
      for (int64_t j = 0; j < HW; ++j) s += in[j];
      py[i] = static_cast<T>(s / static_cast<double>(HW));
    }
  });
  return y;
}

// Per image, the H*W positions in chunks over the threads; per chunk the channel planes are read
// in order with the running sums (float64, as mean) and maxima (first maximum, NaN propagates, as
// max) in small arrays: the same sums in the same order, so equal to mean / max bit for bit.
Tensor channel_mean_max(Context& ctx, const Tensor& x_in) {
  NN_CHECK(x_in.dim() == 4 && x_in.size(1) > 0, "channel_mean_max: expects (B,C,H,W) with C > 0, got " + x_in.str());
  const Tensor x = x_in.contiguous();
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  Tensor y = Tensor::empty({B, 2, x.size(2), x.size(3)}, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    constexpr int64_t kChunk = tiling::kChannelReduceChunk;
    const int64_t nchunks = (HW + kChunk - 1) / kChunk;
    const T* px = x.data<T>();
    T* py = y.data<T>();
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) collapse(2) if (B * C * HW > tiling::kCopyParallelMin)
    for (int64_t b = 0; b < B; ++b)
      for (int64_t ch = 0; ch < nchunks; ++ch) {
        const int64_t p0 = ch * kChunk, np = std::min(kChunk, HW - p0);
        double acc[kChunk];
        T best[kChunk];
        const T* in = px + b * C * HW + p0;
        for (int64_t j = 0; j < np; ++j) acc[j] = 0.0 + in[j], best[j] = in[j];  // 0.0 + : -0.0 sums to +0, as in mean
        for (int64_t c = 1; c < C; ++c) {
          const T* row = in + c * HW;
          for (int64_t j = 0; j < np; ++j) {
            const T v = row[j];
            acc[j] += v;
            if (v > best[j] || (std::isnan(v) && !std::isnan(best[j]))) best[j] = v;
          }
        }
        T* mean_out = py + b * 2 * HW + p0;
        T* max_out = mean_out + HW;
        for (int64_t j = 0; j < np; ++j) {
          mean_out[j] = static_cast<T>(acc[j] / static_cast<double>(C));
          max_out[j] = best[j];
        }
      }
  });
  return y;
}

namespace {
Tensor softmax_impl(const Tensor& x, int64_t axis, bool log) {
  const int64_t a = wrap_axis(axis, x.dim(), log ? "log_softmax" : "softmax");
  std::vector<int64_t> order(x.dim());
  std::iota(order.begin(), order.end(), 0);
  std::swap(order[a], order.back());
  Tensor xp = x.permute(order).contiguous();
  Tensor yp = Tensor::empty(xp.shape(), x.dtype());
  const int64_t n = xp.dim() ? xp.size(-1) : 1;
  const int64_t rows = n ? xp.numel() / n : 0;
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = xp.data<T>();
    T* py = yp.data<T>();
    for (int64_t r = 0; r < rows; ++r) {
      const T* in = px + r * n;
      T* out = py + r * n;
      T m = *std::max_element(in, in + n);
      double s = 0;
      for (int64_t i = 0; i < n; ++i) s += std::exp(static_cast<double>(in[i] - m));
      if (log) {
        const T ls = static_cast<T>(std::log(s));
        for (int64_t i = 0; i < n; ++i) out[i] = in[i] - m - ls;
      } else {
        for (int64_t i = 0; i < n; ++i) out[i] = static_cast<T>(std::exp(static_cast<double>(in[i] - m)) / s);
      }
    }
  });
  return yp.permute(order).contiguous();  // the swap is its own inverse
}
}  // namespace

Tensor softmax(const Tensor& x, int64_t axis) { return softmax_impl(x, axis, false); }
Tensor log_softmax(const Tensor& x, int64_t axis) { return softmax_impl(x, axis, true); }

}  // namespace nn::kernels
