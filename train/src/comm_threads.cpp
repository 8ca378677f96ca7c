// The ranks of one process: N threads, each training its own replica of the model (replicas=N), whose
// collectives meet in shared memory. What an mpirun run of N ranks computes, bit for bit: each element of
// a sum is added in rank order (rank 0's value + rank 1's + ...), which for two ranks is MPI's a + b.
//
// Why threads and not one model on more threads: a step whose kernels split over the cores still has
// single-threaded memory-bound passes and barriers between the kernels, which leave a core idle (1.5x
// from 1 to 2 threads, docs/PERFORMANCE.md); two independent one-thread steps keep both cores busy (1.9-2x).
#include <algorithm>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "aerolite/train/comm.h"
#include "nn/tensor.h"

namespace aerolite {

namespace {

// The collectives, for the check that every rank is in the same one.
enum class Op : int { SumF32, SumF64, Broadcast, Gather };
const char* op_name(Op op) {
  switch (op) {
    case Op::SumF32: return "allreduce_sum(float)";
    case Op::SumF64: return "allreduce_sum(double)";
    case Op::Broadcast: return "broadcast";
    case Op::Gather: return "gather";
  }
  return "?";
}

// What the ranks share: a reusable barrier and the buffers each rank posts for the collective in flight.
class ThreadWorld {
 public:
  explicit ThreadWorld(int n) : n_(n), posted_(static_cast<size_t>(n)) {}
  int size() const { return n_; }

  // Every rank waits until all have arrived (or one has failed: then it throws, so that no rank waits
  // forever for a rank that will never come).
  void barrier(int rank) {
    std::unique_lock<std::mutex> lock(m_);
    throw_if_failed(rank);
    const uint64_t gen = generation_;
    if (++arrived_ == n_) {
      arrived_ = 0, ++generation_;
      cv_.notify_all();
      return;
    }
    cv_.wait(lock, [&] { return generation_ != gen || failed_ >= 0; });
    if (generation_ == gen) throw_if_failed(rank);
  }
  // A rank that leaves with an exception: the others stop at their next collective.
  void fail(int rank) {
    std::lock_guard<std::mutex> lock(m_);
    if (failed_ < 0) failed_ = rank;
    cv_.notify_all();
  }
  // Before the first barrier of a collective: this rank's buffer, the collective and its size.
  void post(int rank, void* p, Op op, int64_t n) { posted_[static_cast<size_t>(rank)] = {p, op, n}; }
  void* posted(int rank) const { return posted_[static_cast<size_t>(rank)].p; }  // after it
  // After the first barrier: every rank called the same collective with the same size (a mismatch is a
  // programming error that would otherwise read and write past another thread's buffer).
  void check_same(int rank) const {
    const Posted& me = posted_[static_cast<size_t>(rank)];
    for (int k = 0; k < n_; ++k) {
      const Posted& o = posted_[static_cast<size_t>(k)];
      if (o.op != me.op || o.n != me.n)
        throw nn::Error(std::string("thread ranks out of step: rank ") + std::to_string(rank) + " in " + op_name(me.op) +
                        " of " + std::to_string(me.n) + ", rank " + std::to_string(k) + " in " + op_name(o.op) + " of " +
                        std::to_string(o.n));
    }
  }

 private:
  struct Posted {
    void* p = nullptr;
    Op op = Op::SumF32;
    int64_t n = 0;
  };
  // Once a rank has failed, every collective throws, the failed rank's own too (it must not pass a
  // barrier the others have left).
  void throw_if_failed(int rank) const {
    if (failed_ < 0) return;
    throw nn::Error("rank " + std::to_string(rank) + " of " + std::to_string(n_) + ": stopped, rank " +
                    std::to_string(failed_) + " failed");
  }
  const int n_;
  std::mutex m_;
  std::condition_variable cv_;
  int arrived_ = 0, failed_ = -1;
  uint64_t generation_ = 0;
  std::vector<Posted> posted_;
};

class ThreadComm final : public ReplicaComm {
 public:
  ThreadComm(std::shared_ptr<ThreadWorld> w, int rank) : w_(std::move(w)), rank_(rank) {}
  int rank() const override { return rank_; }
  int size() const override { return w_->size(); }
  void allreduce_sum(double* v, int64_t n) override { sum(v, n, Op::SumF64); }
  void allreduce_sum(float* v, int64_t n) override { sum(v, n, Op::SumF32); }
  void broadcast(double* v, int64_t n) override {
    w_->post(rank_, v, Op::Broadcast, n);
    w_->barrier(rank_);
    w_->check_same(rank_);
    if (rank_ != 0 && n > 0) std::memcpy(v, w_->posted(0), static_cast<size_t>(n) * sizeof(double));
    w_->barrier(rank_);  // rank 0's buffer stays valid until every rank has read it
  }
  void gather(const float* send, int64_t n, float* recv) override {
    w_->post(rank_, rank_ == 0 ? static_cast<void*>(recv) : const_cast<float*>(send), Op::Gather, n);
    w_->barrier(rank_);
    w_->check_same(rank_);
    if (n > 0) {
      float* dst = static_cast<float*>(w_->posted(0)) + static_cast<size_t>(rank_) * static_cast<size_t>(n);
      if (rank_ == 0) std::memmove(dst, send, static_cast<size_t>(n) * sizeof(float));
      else std::memcpy(dst, send, static_cast<size_t>(n) * sizeof(float));
    }
    w_->barrier(rank_);
  }
  [[noreturn]] void abort(int code) override {
    std::fflush(stdout);
    std::fflush(stderr);
    std::_Exit(code);  // as MPI_Abort: the whole job, every thread
  }
  void fail() override { w_->fail(rank_); }

 private:
  // Each rank sums one slice of the elements over all ranks' buffers (in rank order) and writes the sum
  // back into every buffer: no element is touched by two ranks, so no scratch and no lock.
  template <class T>
  void sum(T* v, int64_t n, Op op) {
    const int N = w_->size();
    std::vector<T*> p(static_cast<size_t>(N));  // before posting: nothing can throw between the barriers
    w_->post(rank_, v, op, n);
    w_->barrier(rank_);
    w_->check_same(rank_);
    const int64_t lo = n * rank_ / N, hi = n * (rank_ + 1) / N;
    for (int k = 0; k < N; ++k) p[static_cast<size_t>(k)] = static_cast<T*>(w_->posted(k));
    for (int64_t i = lo; i < hi; ++i) {
      T s = p[0][i];
      for (int k = 1; k < N; ++k) s += p[static_cast<size_t>(k)][i];
      for (int k = 0; k < N; ++k) p[static_cast<size_t>(k)][i] = s;
    }
    w_->barrier(rank_);  // every slice written before any rank reads its buffer
  }

  std::shared_ptr<ThreadWorld> w_;
  const int rank_;
};

}  // namespace

void run_ranks(const std::vector<std::unique_ptr<ReplicaComm>>& comms, const std::function<void(int)>& rank_main) {
  const int n = static_cast<int>(comms.size());
  std::vector<std::exception_ptr> errors(static_cast<size_t>(n));
  std::mutex first_m;
  int first = -1;
  auto failed = [&](int r, std::exception_ptr e) {
    errors[static_cast<size_t>(r)] = std::move(e);
    {
      std::lock_guard<std::mutex> lock(first_m);
      if (first < 0) first = r;
    }
    comms[static_cast<size_t>(r)]->fail();
  };
  auto guarded = [&](int r) {
    try {
      rank_main(r);
    } catch (...) {
      failed(r, std::current_exception());
    }
  };
  std::vector<std::thread> ts;
  try {
    for (int r = 1; r < n; ++r) ts.emplace_back(guarded, r);
  } catch (...) {  // a thread that could not start: the started ranks stop at their first collective
    failed(static_cast<int>(ts.size()) + 1, std::current_exception());
  }
  if (static_cast<int>(ts.size()) == n - 1) guarded(0);
  else comms[0]->fail();
  for (auto& t : ts) t.join();
  if (first >= 0) std::rethrow_exception(errors[static_cast<size_t>(first)]);
}

std::vector<std::unique_ptr<ReplicaComm>> thread_comms(int n) {
  if (n < 1) throw nn::Error("thread_comms: " + std::to_string(n) + " ranks (at least 1)");
  auto w = std::make_shared<ThreadWorld>(n);
  std::vector<std::unique_ptr<ReplicaComm>> out;
  for (int r = 0; r < n; ++r) out.push_back(std::make_unique<ThreadComm>(w, r));
  return out;
}

}  // namespace aerolite
