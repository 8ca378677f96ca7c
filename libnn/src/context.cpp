#include "nn/context.h"

#include "nn/dispatch.h"
#include "nn/gemm.h"

namespace nn {

void Context::set_gemm_precision(GemmPrecision p) {
  NN_CHECK(p != GemmPrecision::BF16 || gemm_bf16_available(),
           "bf16 GEMM precision needs a CPU with AVX-512F and AVX512_BF16 (vdpbf16ps); this CPU lacks them: "
           "use float32 (precision=fp32)");
  gemm_precision_ = p;
}

void* Arena::alloc_bytes(size_t bytes) {
  bytes = ((bytes + 63) / 64) * 64;
  if (blocks_.empty()) {
    blocks_.push_back({std::make_unique<Storage>(std::max<size_t>(bytes, 1 << 20)), 0});
    current_ = 0;
  }
  Block* b = &blocks_[current_];
  if (b->used + bytes > b->mem->bytes()) {
    // Move to the next block that fits, or add one; earlier pointers stay valid.
    size_t next = current_ + 1;
    while (next < blocks_.size() && blocks_[next].mem->bytes() < bytes) ++next;
    if (next >= blocks_.size()) {
      blocks_.push_back({std::make_unique<Storage>(std::max(bytes, 2 * b->mem->bytes())), 0});
      next = blocks_.size() - 1;
    }
    // Skipped blocks are left empty; release() rewinds over them.
    for (size_t i = current_ + 1; i <= next; ++i) blocks_[i].used = 0;
    current_ = next;
    b = &blocks_[current_];
  }
  void* p = static_cast<char*>(b->mem->data()) + b->used;
  b->used += bytes;
  return p;
}

void Arena::release(Mark m) {
  if (blocks_.empty()) return;
  for (size_t i = m.block + 1; i < blocks_.size(); ++i) blocks_[i].used = 0;
  current_ = m.block;
  blocks_[current_].used = m.used;
  // Once fully released, merge many blocks into one big one so the next pass needs no growth.
  if (m.block == 0 && m.used == 0 && blocks_.size() > 1) {
    size_t total = capacity();
    blocks_.clear();
    blocks_.push_back({std::make_unique<Storage>(total), 0});
  }
}

size_t Arena::capacity() const {
  size_t c = 0;
  for (auto& b : blocks_) c += b.mem->bytes();
  return c;
}

Context::Context(int threads, uint64_t seed)
    : threads_(threads < 1 ? 1 : threads), rng_(seed){}

Tensor Context::randn(const Shape& shape, DType dt, double stddev) {
  Tensor t = Tensor::empty(shape, dt);
  std::normal_distribution<double> nd(0.0, stddev);
  dispatch(dt, [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    T* p = t.data<T>();
    for (int64_t i = 0; i < t.numel(); ++i) p[i] = static_cast<T>(nd(rng_));
  });
  return t;
}

Tensor Context::uniform(const Shape& shape, double lo, double hi, DType dt) {
  Tensor t = Tensor::empty(shape, dt);
  std::uniform_real_distribution<double> ud(lo, hi);
  dispatch(dt, [&](auto tag_T) {
    using T = NN_TYPE(tag_T);
    T* p = t.data<T>();
    for (int64_t i = 0; i < t.numel(); ++i) p[i] = static_cast<T>(ud(rng_));
  });
  return t;
}

}  // namespace nn
