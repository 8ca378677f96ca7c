#include "nn/tensor.h"

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <cstring>
#if defined(__linux__)
#include <sys/mman.h>
#endif
#include <numeric>
#include <sstream>

#include "nn/dispatch.h"

namespace nn {

const char* dtype_name(DType t) {
  switch (t) {
    case DType::F32: return "F32";
    case DType::F64: return "F64";
  }
  return "?";
}

size_t dtype_size(DType t) { return t == DType::F32 ? 4 : 8; }

std::string shape_str(const Shape& s) {
  std::ostringstream o;
  o << "[";
  for (size_t i = 0; i < s.size(); ++i) o << (i ? "," : "") << s[i];
  o << "]";
  return o.str();
}

int64_t shape_numel(const Shape& s) {
  int64_t n = 1;
  for (auto v : s) n *= v;
  return n;
}

Shape contiguous_strides(const Shape& s) {
  Shape st(s.size());
  int64_t acc = 1;
  for (int64_t i = static_cast<int64_t>(s.size()) - 1; i >= 0; --i) {
    st[i] = acc;
    acc *= std::max<int64_t>(s[i], 1);
  }
  return st;
}

int64_t wrap_axis(int64_t axis, int64_t ndim, const char* what) {
  int64_t a = axis < 0 ? axis + ndim : axis;
  if (a < 0 || a >= ndim)
    throw Error(std::string(what) + ": axis " + std::to_string(axis) + " out of range for " +
                std::to_string(ndim) + "-d tensor");
  return a;
}

Shape broadcast_shapes(const Shape& a, const Shape& b, const char* what) {
  size_t n = std::max(a.size(), b.size());
  Shape out(n);
  for (size_t i = 0; i < n; ++i) {
    int64_t da = i < n - a.size() ? 1 : a[i - (n - a.size())];
    int64_t db = i < n - b.size() ? 1 : b[i - (n - b.size())];
    if (da != db && da != 1 && db != 1)
      throw Error(std::string(what) + ": shapes " + shape_str(a) + " and " + shape_str(b) +
                  " do not broadcast");
    out[i] = da == 1 ? db : da;
  }
  return out;
}

namespace {
std::atomic<bool> g_huge_pages{false};
}  // namespace

void use_huge_pages_for_big_buffers(bool on) { g_huge_pages = on; }

Storage::Storage(size_t bytes) : bytes_(bytes) {
  size_t alloc = ((bytes + 63) / 64) * 64;
  if (alloc == 0) alloc = 64;
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  // See use_huge_pages_for_big_buffers: 2 MiB aligned so the whole buffer can be huge pages.
  constexpr size_t kHuge = size_t(2) << 20;
  if (alloc >= 2 * kHuge && g_huge_pages.load(std::memory_order_relaxed)) {
    alloc = (alloc + kHuge - 1) / kHuge * kHuge;
    data_ = std::aligned_alloc(kHuge, alloc);
    if (data_) madvise(data_, alloc, MADV_HUGEPAGE);
  } else {
    data_ = std::aligned_alloc(64, alloc);
  }
#else
  data_ = std::aligned_alloc(64, alloc);
#endif
  if (!data_) throw Error("out of memory allocating " + std::to_string(bytes) + " bytes");
}

Storage::~Storage() { std::free(data_); }

Tensor Tensor::empty(const Shape& shape, DType dt) {
  int64_t n = 1;
  for (auto v : shape) {
    NN_CHECK(v >= 0, "Tensor::empty: negative dimension in " + shape_str(shape));
    NN_CHECK(v == 0 || n <= (int64_t(1) << 40) / v, "Tensor::empty: shape " + shape_str(shape) + " is too large");
    n *= v;
  }
  Tensor t;
  t.storage_ = std::make_shared<Storage>(shape_numel(shape) * dtype_size(dt));
  t.dtype_ = dt;
  t.shape_ = shape;
  t.strides_ = contiguous_strides(shape);
  return t;
}

Tensor Tensor::zeros(const Shape& shape, DType dt) {
  Tensor t = empty(shape, dt);
  std::memset(t.raw_data(), 0, t.numel() * dtype_size(dt));
  return t;
}

Tensor Tensor::full(const Shape& shape, double value, DType dt) {
  Tensor t = empty(shape, dt);
  t.fill(value);
  return t;
}

Tensor Tensor::from_data(const Shape& shape, const std::vector<float>& v) {
  NN_CHECK(static_cast<int64_t>(v.size()) == shape_numel(shape),
           "Tensor::from_data: " + std::to_string(v.size()) + " values for shape " + shape_str(shape));
  Tensor t = empty(shape, DType::F32);
  std::memcpy(t.raw_data(), v.data(), v.size() * sizeof(float));
  return t;
}

Tensor Tensor::from_data(const Shape& shape, const std::vector<double>& v) {
  NN_CHECK(static_cast<int64_t>(v.size()) == shape_numel(shape),
           "Tensor::from_data: " + std::to_string(v.size()) + " values for shape " + shape_str(shape));
  Tensor t = empty(shape, DType::F64);
  std::memcpy(t.raw_data(), v.data(), v.size() * sizeof(double));
  return t;
}

int64_t Tensor::size(int64_t d) const { return shape_[wrap_axis(d, dim(), "Tensor::size")]; }
int64_t Tensor::stride(int64_t d) const { return strides_[wrap_axis(d, dim(), "Tensor::stride")]; }

void* Tensor::raw_data() const {
  NN_CHECK(defined(), "raw_data(): undefined tensor");
  return static_cast<char*>(storage_->data()) + offset_ * dtype_size(dtype_);
}

bool Tensor::is_contiguous() const {
  if (numel() == 0) return true;
  int64_t acc = 1;
  for (int64_t i = dim() - 1; i >= 0; --i) {
    if (shape_[i] == 1) continue;
    if (strides_[i] != acc) return false;
    acc *= shape_[i];
  }
  return true;
}

Tensor Tensor::contiguous() const {
  if (!defined() || is_contiguous()) return *this;
  return clone();
}

Tensor Tensor::clone() const {
  Tensor t = empty(shape_, dtype_);
  t.copy_from(*this);
  return t;
}

Tensor Tensor::view(Shape shape) const {
  NN_CHECK(is_contiguous(), "view: tensor " + str() + " is not contiguous (use reshape)");
  int64_t infer = -1, known = 1;
  for (size_t i = 0; i < shape.size(); ++i) {
    if (shape[i] == -1) {
      NN_CHECK(infer < 0, "view: more than one -1 in " + shape_str(shape));
      infer = static_cast<int64_t>(i);
    } else {
      known *= shape[i];
    }
  }
  if (infer >= 0) {
    NN_CHECK(known > 0 && numel() % known == 0, "view: cannot infer -1 in " + shape_str(shape) + " for " + str());
    shape[infer] = numel() / known;
  }
  NN_CHECK(shape_numel(shape) == numel(), "view: " + str() + " cannot be viewed as " + shape_str(shape));
  Tensor t = *this;
  t.shape_ = shape;
  t.strides_ = contiguous_strides(shape);
  return t;
}

Tensor Tensor::reshape(Shape shape) const { return contiguous().view(std::move(shape)); }

Tensor Tensor::permute(const std::vector<int64_t>& order) const {
  NN_CHECK(static_cast<int64_t>(order.size()) == dim(),
           "permute: order has " + std::to_string(order.size()) + " axes for " + str());
  Tensor t = *this;
  std::vector<bool> seen(dim(), false);
  for (size_t i = 0; i < order.size(); ++i) {
    int64_t a = wrap_axis(order[i], dim(), "permute");
    NN_CHECK(!seen[a], "permute: repeated axis");
    seen[a] = true;
    t.shape_[i] = shape_[a];
    t.strides_[i] = strides_[a];
  }
  return t;
}

Tensor Tensor::transpose(int64_t a, int64_t b) const {
  std::vector<int64_t> order(dim());
  std::iota(order.begin(), order.end(), 0);
  std::swap(order[wrap_axis(a, dim(), "transpose")], order[wrap_axis(b, dim(), "transpose")]);
  return permute(order);
}

Tensor Tensor::slice(int64_t axis, int64_t start, int64_t end, int64_t step) const {
  int64_t a = wrap_axis(axis, dim(), "slice");
  NN_CHECK(step > 0, "slice: step must be positive");
  int64_t n = shape_[a];
  if (start < 0) start += n;
  if (end < 0) end += n;
  start = std::max<int64_t>(0, std::min(start, n));
  end = std::max<int64_t>(start, std::min(end, n));
  Tensor t = *this;
  t.offset_ += start * strides_[a];
  t.shape_[a] = (end - start + step - 1) / step;
  t.strides_[a] = strides_[a] * step;
  return t;
}

Tensor Tensor::expand(const Shape& shape) const {
  NN_CHECK(shape.size() >= shape_.size(), "expand: cannot expand " + str() + " to " + shape_str(shape));
  Tensor t = *this;
  size_t lead = shape.size() - shape_.size();
  t.shape_ = shape;
  t.strides_.assign(shape.size(), 0);
  for (size_t i = 0; i < shape_.size(); ++i) {
    if (shape_[i] == shape[lead + i]) {
      t.strides_[lead + i] = strides_[i];
    } else {
      NN_CHECK(shape_[i] == 1 && shape[lead + i] >= 0, "expand: cannot expand " + str() + " to " + shape_str(shape));
      t.strides_[lead + i] = 0;
    }
  }
  return t;
}

Tensor Tensor::to(DType dt) const {
  if (dt == dtype_) return *this;
  Tensor t = empty(shape_, dt);
  t.copy_from(*this);
  return t;
}

void Tensor::fill(double v) {
  dispatch(dtype_, [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    T* p = data<T>();
    const T tv = static_cast<T>(v);
    strided_for_each<1>(shape_, {&strides_}, [&](const std::array<int64_t, 1>& o, int64_t n,
                                                 const std::array<int64_t, 1>& s) {
      for (int64_t i = 0; i < n; ++i) p[o[0] + i * s[0]] = tv;
    });
  });
}

namespace {
template <class D, class S>
void copy_typed(const Tensor& dst, const Tensor& src) {
  D* d = dst.data<D>();
  const S* s = src.data<S>();
  if (dst.is_contiguous() && src.is_contiguous()) {
    const int64_t n = dst.numel();
    for (int64_t i = 0; i < n; ++i) d[i] = static_cast<D>(s[i]);
    return;
  }
  strided_for_each<2>(dst.shape(), {&dst.strides(), &src.strides()},
                      [&](const std::array<int64_t, 2>& o, int64_t n, const std::array<int64_t, 2>& st) {
                        for (int64_t i = 0; i < n; ++i) d[o[0] + i * st[0]] = static_cast<D>(s[o[1] + i * st[1]]);
                      });
}
}  // namespace

void Tensor::copy_from(const Tensor& src) {
  NN_CHECK(src.shape() == shape_, "copy_from: shape " + src.str() + " into " + str());
  dispatch(dtype_, [&](auto tag_D) {
    using D = NN_TYPE(tag_D); NN_DISPATCH(src.dtype(), S, { copy_typed<D, S>(*this, src); }); });
}

void Tensor::add_(const Tensor& src) {
  NN_CHECK(src.shape() == shape_, "add_: shape " + src.str() + " into " + str());
  NN_CHECK(src.dtype() == dtype_, "add_: dtype " + src.str() + " into " + str());
  dispatch(dtype_, [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    T* d = data<T>();
    const T* s = src.data<T>();
    if (is_contiguous() && src.is_contiguous()) {
      const int64_t n = numel();
      for (int64_t i = 0; i < n; ++i) d[i] += s[i];
    } else {
      strided_for_each<2>(shape_, {&strides_, &src.strides()},
                          [&](const std::array<int64_t, 2>& o, int64_t n, const std::array<int64_t, 2>& st) {
                            for (int64_t i = 0; i < n; ++i) d[o[0] + i * st[0]] += s[o[1] + i * st[1]];
                          });
    }
  });
}

double Tensor::item() const {
  NN_CHECK(numel() == 1, "item(): tensor " + str() + " does not have exactly one element");
  double v = 0;
  dispatch(dtype_, [&](auto tag_T) {
    using T = NN_TYPE(tag_T); v = static_cast<double>(*data<T>()); });
  return v;
}

double Tensor::at(std::initializer_list<int64_t> idx) const {
  NN_CHECK(static_cast<int64_t>(idx.size()) == dim(), "at(): wrong number of indices for " + str());
  int64_t off = 0, d = 0;
  for (int64_t i : idx) {
    NN_CHECK(i >= 0 && i < shape_[d], "at(): index out of range for " + str());
    off += i * strides_[d++];
  }
  double v = 0;
  dispatch(dtype_, [&](auto tag_T) {
    using T = NN_TYPE(tag_T); v = static_cast<double>(data<T>()[off]); });
  return v;
}

std::vector<double> Tensor::to_vector() const {
  Tensor c = to(DType::F64).contiguous();
  const double* p = c.data<double>();
  return std::vector<double>(p, p + c.numel());
}

}  // namespace nn
