// The single-process Comm: rank 0 of 1, every collective a no-op or a copy.
#include "aerolite/train/comm.h"

#include <cstdlib>
#include <cstring>

namespace aerolite {

namespace {
class SingleComm final : public Comm {
 public:
  int rank() const override { return 0; }
  int size() const override { return 1; }
  void allreduce_sum(double*, int64_t) override {}
  void allreduce_sum(float*, int64_t) override {}
  void broadcast(double*, int64_t) override {}
  void gather(const float* send, int64_t n, float* recv) override {
    if (n > 0) std::memcpy(recv, send, static_cast<size_t>(n) * sizeof(float));
  }
  [[noreturn]] void abort(int code) override { std::exit(code); }
};
}  // namespace

std::unique_ptr<Comm> single_process_comm() { return std::make_unique<SingleComm>(); }

}  // namespace aerolite
