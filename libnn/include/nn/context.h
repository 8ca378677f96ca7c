// Context: everything an op needs that is not a tensor argument.
//
// The state of a computation is in a Context, not in globals: it holds the thread count used by
// the kernels' OpenMP regions, a seeded RNG, a scratch arena for temporaries (im2col buffers and
// the like), and the autograd tape. (The one process-wide setting is an allocator policy the
// command-line tools choose at start-up, nn/alloc_tuning.h: whether big buffers go on huge pages.
// It changes speed, never values.) One Context belongs to one calling thread; two threads that run ops at
// the same time each use their own Context.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <random>
#include <vector>

#include "nn/tensor.h"

namespace nn {

class Tape;

// The arithmetic of the float32 GEMMs (convolutions, deformable convolutions, linear layers): F32,
// or BF16: the operands rounded to bfloat16 as they are packed, float32 products and sums
// (AVX512_BF16; the bf16 training mode, `--set precision=bf16`). Everything else stays float32.
enum class GemmPrecision : uint8_t { F32, BF16 };

// Bump allocator for temporaries. mark() / release(mark) bracket a kernel's scratch use;
// pointers stay valid until the matching release. Memory is reused across calls, so the hot
// loop does not allocate once the arena has grown to the largest request.
class Arena {
 public:
  struct Mark {
    size_t block;
    size_t used;
  };
  Mark mark() const { return {current_, blocks_.empty() ? 0 : blocks_[current_].used}; }
  void release(Mark m);
  template <class T> T* alloc(size_t n) { return static_cast<T*>(alloc_bytes(n * sizeof(T))); }
  size_t capacity() const;

 private:
  struct Block {
    std::unique_ptr<Storage> mem;
    size_t used = 0;
  };
  void* alloc_bytes(size_t bytes);
  std::vector<Block> blocks_;
  size_t current_ = 0;
};

// RAII scratch scope: releases everything allocated inside it.
class ScratchScope {
 public:
  explicit ScratchScope(Arena& a) : arena_(a), mark_(a.mark()) {}
  ~ScratchScope() { arena_.release(mark_); }
  template <class T> T* alloc(size_t n) { return arena_.alloc<T>(n); }

 private:
  Arena& arena_;
  Arena::Mark mark_;
};

class Context {
 public:
  explicit Context(int threads = 1, uint64_t seed = 0);
  Context(const Context&) = delete;
  Context& operator=(const Context&) = delete;

  int threads() const { return threads_; }
  void set_threads(int t) { threads_ = t < 1 ? 1 : t; }

  GemmPrecision gemm_precision() const { return gemm_precision_; }
  // Throws (naming the CPU feature) when BF16 is asked for on a CPU without AVX512_BF16.
  void set_gemm_precision(GemmPrecision p);

  std::mt19937_64& rng() { return rng_; }
  void seed(uint64_t s) { rng_.seed(s); }
  Arena& scratch() { return arena_; }

  // Autograd: ops record onto the tape, when one is attached, only while grad mode is on.
  // The context does not own the tape, so inference code links no autograd at all
  // (see GradContext in nn/autograd.h for a context that carries its own tape).
  Tape* tape() const { return tape_; }
  void set_tape(Tape* t) { tape_ = t; }
  bool grad_enabled() const { return grad_enabled_ && tape_ != nullptr; }
  bool grad_mode() const { return grad_enabled_; }
  void set_grad_enabled(bool on) { grad_enabled_ = on; }

  // Synchronized BatchNorm (data-parallel training): when set, training-mode BN sums its per-channel
  // statistics (forward: sums and counts; backward: the gradient sums) over all processes by calling
  // this with the local values, which it replaces in place by their sum over the processes. Unset
  // (the default), BN uses this process's batch alone. Every process must run the same BN layers in
  // the same order, as a collective reduction requires.
  using StatReducer = std::function<void(double* values, int64_t n)>;
  void set_stat_reducer(StatReducer r) { stat_reducer_ = std::move(r); }
  const StatReducer& stat_reducer() const { return stat_reducer_; }

  // Random tensors (deterministic for a given seed and call order).
  Tensor randn(const Shape& shape, DType dt = DType::F32, double stddev = 1.0);
  Tensor uniform(const Shape& shape, double lo, double hi, DType dt = DType::F32);

 private:
  int threads_;
  std::mt19937_64 rng_;
  Arena arena_;
  Tape* tape_ = nullptr;
  bool grad_enabled_ = true;
  GemmPrecision gemm_precision_ = GemmPrecision::F32;
  StatReducer stat_reducer_;
};

// Disables gradient recording for a scope.
class NoGradGuard {
 public:
  explicit NoGradGuard(Context& c) : ctx_(c), prev_(c.grad_mode()) { c.set_grad_enabled(false); }
  ~NoGradGuard() { ctx_.set_grad_enabled(prev_); }

 private:
  Context& ctx_;
  bool prev_;
};

// Sets a GEMM precision for a scope (float32 validation inside a bf16 training run).
class GemmPrecisionGuard {
 public:
  GemmPrecisionGuard(Context& c, GemmPrecision p) : ctx_(c), prev_(c.gemm_precision()) { c.set_gemm_precision(p); }
  ~GemmPrecisionGuard() { ctx_.set_gemm_precision(prev_); }
  GemmPrecisionGuard(const GemmPrecisionGuard&) = delete;
  GemmPrecisionGuard& operator=(const GemmPrecisionGuard&) = delete;

 private:
  Context& ctx_;
  GemmPrecision prev_;
};

}  // namespace nn
