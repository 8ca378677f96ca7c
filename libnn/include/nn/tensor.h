// Tensor: a typed, strided view onto shared storage.
//
// A Tensor carries its dtype, shape, strides (in elements) and an element offset into a
// reference-counted Storage. Views (permute, slice, expand, view) share storage and never copy;
// `contiguous()` copies only when the layout is not already row-major dense.
// float32 is the working type; float64 exists so that every op can be gradient-checked by
// central differences without float32 round-off swamping the check.
#pragma once

#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace nn {

enum class DType : uint8_t { F32, F64 };

const char* dtype_name(DType t);
size_t dtype_size(DType t);

using Shape = std::vector<int64_t>;

std::string shape_str(const Shape& s);
int64_t shape_numel(const Shape& s);
Shape contiguous_strides(const Shape& s);

// Error type for all shape / dtype / argument problems; messages name the op and tensors.
struct Error : std::runtime_error {
  using std::runtime_error::runtime_error;
};

#define NN_CHECK(cond, msg)                                   \
  do {                                                        \
    if (!(cond)) throw ::nn::Error(std::string(msg));         \
  } while (0)

// 64-byte aligned, zero-initialised on request.
class Storage {
 public:
  explicit Storage(size_t bytes);
  ~Storage();
  Storage(const Storage&) = delete;
  Storage& operator=(const Storage&) = delete;
  void* data() { return data_; }
  size_t bytes() const { return bytes_; }

 private:
  void* data_ = nullptr;
  size_t bytes_ = 0;
};

template <class T> struct DTypeOf;
template <> struct DTypeOf<float> { static constexpr DType value = DType::F32; };
template <> struct DTypeOf<double> { static constexpr DType value = DType::F64; };

class Tensor {
 public:
  Tensor() = default;  // undefined tensor

  static Tensor empty(const Shape& shape, DType dt = DType::F32);
  static Tensor zeros(const Shape& shape, DType dt = DType::F32);
  static Tensor full(const Shape& shape, double value, DType dt = DType::F32);
  static Tensor scalar(double value, DType dt = DType::F32) { return full({}, value, dt); }
  static Tensor from_data(const Shape& shape, const std::vector<float>& v);
  static Tensor from_data(const Shape& shape, const std::vector<double>& v);

  bool defined() const { return storage_ != nullptr; }
  DType dtype() const { return dtype_; }
  const Shape& shape() const { return shape_; }
  const Shape& strides() const { return strides_; }
  int64_t dim() const { return static_cast<int64_t>(shape_.size()); }
  int64_t size(int64_t d) const;  // negative d counts from the end
  int64_t stride(int64_t d) const;
  int64_t numel() const { return shape_numel(shape_); }
  int64_t offset() const { return offset_; }
  bool is_contiguous() const;
  bool same_storage(const Tensor& o) const { return storage_ == o.storage_; }

  template <class T> T* data() const {
    NN_CHECK(defined(), "data(): undefined tensor");
    NN_CHECK(DTypeOf<T>::value == dtype_, std::string("data(): tensor is ") + dtype_name(dtype_) +
                                              ", asked for " + dtype_name(DTypeOf<T>::value));
    return static_cast<T*>(storage_->data()) + offset_;
  }
  void* raw_data() const;

  // Layout
  Tensor contiguous() const;  // self when already contiguous
  Tensor clone() const;       // always a fresh contiguous copy
  Tensor view(Shape shape) const;     // contiguous tensors only; one dim may be -1
  Tensor reshape(Shape shape) const;  // view of contiguous(), copying only if needed
  Tensor permute(const std::vector<int64_t>& order) const;
  Tensor transpose(int64_t a, int64_t b) const;
  Tensor slice(int64_t axis, int64_t start, int64_t end, int64_t step = 1) const;
  Tensor expand(const Shape& shape) const;  // broadcast view with zero strides
  Tensor to(DType dt) const;                // self when already dt

  void fill(double v);
  void zero() { fill(0.0); }
  void copy_from(const Tensor& src);  // same shape, any layouts and dtypes
  void add_(const Tensor& src);       // this += src, same shape (accumulation)

  double item() const;                                 // one-element tensors
  double at(std::initializer_list<int64_t> idx) const;  // slow; tests and debugging
  std::vector<double> to_vector() const;                // flattened, row-major
  std::string str() const { return std::string(dtype_name(dtype_)) + shape_str(shape_); }

 private:
  std::shared_ptr<Storage> storage_;
  DType dtype_ = DType::F32;
  Shape shape_;
  Shape strides_;
  int64_t offset_ = 0;
};

// Normalise a possibly negative axis; throws naming `what` when out of range.
int64_t wrap_axis(int64_t axis, int64_t ndim, const char* what);

// Broadcast two shapes numpy-style; throws naming `what`.
Shape broadcast_shapes(const Shape& a, const Shape& b, const char* what);

}  // namespace nn
