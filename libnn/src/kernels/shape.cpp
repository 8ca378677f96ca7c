// Shape kernels that move data: concat and nearest upsampling.
#include <algorithm>
#include <cstring>

#include "nn/dispatch.h"
#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

namespace {
Shape concat_shape(const std::vector<Tensor>& xs, int64_t a) {
  const Tensor& first = xs[0];
  Shape out = first.shape();
  out[a] = 0;
  for (size_t i = 0; i < xs.size(); ++i) {
    const Tensor& t = xs[i];
    NN_CHECK(t.dim() == first.dim() && t.dtype() == first.dtype(),
             "concat: tensor " + std::to_string(i) + " is " + t.str() + ", first is " + first.str());
    for (int64_t d = 0; d < t.dim(); ++d)
      NN_CHECK(d == a || t.size(d) == first.size(d),
               "concat: tensor " + std::to_string(i) + " " + t.str() + " does not match " + first.str() +
                   " outside axis " + std::to_string(a));
    out[a] += t.size(a);
  }
  return out;
}
}  // namespace

// Contiguous inputs: output row o (the axes before `axis`) is the inputs' rows o one after the
// other, so the result is a list of memcpy jobs, cut into pieces of at most 256 KB for the threads.
Tensor concat(Context& ctx, const std::vector<Tensor>& xs_in, int64_t axis) {
  NN_CHECK(!xs_in.empty(), "concat: no tensors");
  const int64_t a = wrap_axis(axis, xs_in[0].dim(), "concat");
  const Shape out = concat_shape(xs_in, a);
  std::vector<Tensor> xs;
  for (const Tensor& t : xs_in) xs.push_back(t.contiguous());
  Tensor y = Tensor::empty(out, xs[0].dtype());
  const size_t es = dtype_size(y.dtype());
  int64_t outer = 1, inner = 1;
  for (int64_t d = 0; d < a; ++d) outer *= out[d];
  for (int64_t d = a + 1; d < static_cast<int64_t>(out.size()); ++d) inner *= out[d];
  struct Job { const char* src; char* dst; size_t bytes; };
  std::vector<Job> jobs;
  constexpr size_t kPiece = tiling::kCopyPieceBytes;
  char* py = static_cast<char*>(y.raw_data());
  for (int64_t o = 0; o < outer; ++o) {
    int64_t at = 0;
    for (const Tensor& t : xs) {
      const size_t row = static_cast<size_t>(t.size(a) * inner) * es;
      const char* src = static_cast<const char*>(t.raw_data()) + o * row;
      char* dst = py + (o * out[a] + at) * inner * es;
      for (size_t off = 0; off < row; off += kPiece) jobs.push_back({src + off, dst + off, std::min(kPiece, row - off)});
      at += t.size(a);
    }
  }
  const int64_t njobs = static_cast<int64_t>(jobs.size());
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (static_cast<size_t>(y.numel() * es) > tiling::kConcatParallelMinBytes)
  for (int64_t j = 0; j < njobs; ++j) std::memcpy(jobs[j].dst, jobs[j].src, jobs[j].bytes);
  return y;
}

Tensor concat(const std::vector<Tensor>& xs, int64_t axis) {
  NN_CHECK(!xs.empty(), "concat: no tensors");
  const int64_t a = wrap_axis(axis, xs[0].dim(), "concat");
  Tensor y = Tensor::empty(concat_shape(xs, a), xs[0].dtype());
  int64_t at = 0;
  for (const Tensor& t : xs) {
    y.slice(a, at, at + t.size(a)).copy_from(t);
    at += t.size(a);
  }
  return y;
}

Tensor index_select(const Tensor& x_in, const std::vector<int64_t>& index) {
  NN_CHECK(x_in.dim() >= 1, "index_select: needs at least 1-d input");
  Tensor x = x_in.contiguous();
  const int64_t n = x.size(0), row = n ? x.numel() / n : 0;
  Shape out = x.shape();
  out[0] = static_cast<int64_t>(index.size());
  Tensor y = Tensor::empty(out, x.dtype());
  const size_t bytes = row * dtype_size(x.dtype());
  for (size_t i = 0; i < index.size(); ++i) {
    NN_CHECK(index[i] >= 0 && index[i] < n,
             "index_select: index " + std::to_string(index[i]) + " out of range for " + x.str());
    std::memcpy(static_cast<char*>(y.raw_data()) + i * bytes, static_cast<char*>(x.raw_data()) + index[i] * bytes, bytes);
  }
  return y;
}

namespace {
// One widened output row per input row, then s-1 copies of it (no division per element); the
// B*C*H input rows are split over `threads`.
Tensor upsample_rows(int threads, const Tensor& x_in, int64_t s) {
  NN_CHECK(x_in.dim() == 4, "upsample_nearest: expects (B,C,H,W), got " + x_in.str());
  NN_CHECK(s >= 1, "upsample_nearest: scale must be >= 1");
  Tensor x = x_in.contiguous();
  const int64_t rows = x.size(0) * x.size(1) * x.size(2), W = x.size(3);
  Tensor y = Tensor::empty({x.size(0), x.size(1), x.size(2) * s, W * s}, x.dtype());
  dispatch(x.dtype(), [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    const T* px = x.data<T>();
    T* py = y.data<T>();
    const int64_t Wo = W * s;
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1 && rows * W * s * s > tiling::kCopyParallelMin)
    for (int64_t r = 0; r < rows; ++r) {
      const T* row = px + r * W;
      T* out = py + r * s * Wo;
      if (s == 2) {
        for (int64_t w = 0; w < W; ++w) out[2 * w] = out[2 * w + 1] = row[w];
      } else {
        for (int64_t w = 0; w < W; ++w)
          for (int64_t k = 0; k < s; ++k) out[w * s + k] = row[w];
      }
      for (int64_t k = 1; k < s; ++k) std::copy(out, out + Wo, out + k * Wo);
    }
  });
  return y;
}
}  // namespace

Tensor upsample_nearest(const Tensor& x, int64_t s) { return upsample_rows(1, x, s); }
Tensor upsample_nearest(Context& ctx, const Tensor& x, int64_t s) { return upsample_rows(ctx.threads(), x, s); }

}  // namespace nn::kernels
