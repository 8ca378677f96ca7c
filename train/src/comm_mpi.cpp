// The MPI Comm (built only when CMake finds MPI: AEROLITE_MPI). The one file that includes mpi.h.
// Only the main thread calls MPI (the loader's worker threads never do): MPI_THREAD_FUNNELED.
#include <mpi.h>

#include <algorithm>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "aerolite/train/comm.h"
#include "nn/tensor.h"

namespace aerolite {

namespace {

void check(int rc, const char* what) {
  if (rc == MPI_SUCCESS) return;
  char msg[MPI_MAX_ERROR_STRING];
  int len = 0;
  MPI_Error_string(rc, msg, &len);
  throw nn::Error(std::string(what) + ": " + std::string(msg, static_cast<size_t>(len)));
}

// MPI counts are int: larger arrays go in pieces (never the case for gradient buckets of a few MB).
template <class F>
void in_chunks(int64_t n, F f) {
  for (int64_t off = 0; off < n; off += INT_MAX) f(off, static_cast<int>(std::min<int64_t>(INT_MAX, n - off)));
}

class MpiComm final : public Comm {
 public:
  MpiComm(int* argc, char*** argv) {
    int provided = 0;
    check(MPI_Init_thread(argc, argv, MPI_THREAD_FUNNELED, &provided), "MPI_Init_thread");
    MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
    MPI_Comm_size(MPI_COMM_WORLD, &size_);
    // Errors come back as codes (then exceptions naming the call) instead of aborting inside MPI.
    MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
  }
  ~MpiComm() override { MPI_Finalize(); }
  int rank() const override { return rank_; }
  int size() const override { return size_; }
  void allreduce_sum(double* v, int64_t n) override {
    in_chunks(n, [&](int64_t off, int c) {
      check(MPI_Allreduce(MPI_IN_PLACE, v + off, c, MPI_DOUBLE, MPI_SUM, MPI_COMM_WORLD), "MPI_Allreduce");
    });
  }
  void allreduce_sum(float* v, int64_t n) override {
    in_chunks(n, [&](int64_t off, int c) {
      check(MPI_Allreduce(MPI_IN_PLACE, v + off, c, MPI_FLOAT, MPI_SUM, MPI_COMM_WORLD), "MPI_Allreduce");
    });
  }
  void broadcast(double* v, int64_t n) override {
    in_chunks(n, [&](int64_t off, int c) { check(MPI_Bcast(v + off, c, MPI_DOUBLE, 0, MPI_COMM_WORLD), "MPI_Bcast"); });
  }
  void gather(const float* send, int64_t n, float* recv) override {
    if (n > INT_MAX) throw nn::Error("MPI gather: " + std::to_string(n) + " floats per rank, more than MPI's int count");
    check(MPI_Gather(send, static_cast<int>(n), MPI_FLOAT, recv, static_cast<int>(n), MPI_FLOAT, 0, MPI_COMM_WORLD),
          "MPI_Gather");
  }
  [[noreturn]] void abort(int code) override {
    std::fflush(stderr);
    MPI_Abort(MPI_COMM_WORLD, code);
    std::_Exit(code);  // MPI_Abort does not return; this satisfies [[noreturn]]
  }

 private:
  int rank_ = 0, size_ = 1;
};

bool under_mpi_launcher() {
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"})
    if (std::getenv(v)) return true;
  return false;
}

}  // namespace

std::unique_ptr<Comm> world_comm(int* argc, char*** argv) {
  if (!under_mpi_launcher()) return single_process_comm();
  return std::make_unique<MpiComm>(argc, argv);
}
bool comm_has_mpi() { return true; }

}  // namespace aerolite
