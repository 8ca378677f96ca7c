// The ranks of a data-parallel training run, as the trainer sees them: a rank in a world of size()
// ranks and the few collective operations it needs. Three implementations: a single process (every
// collective a no-op or a copy); MPI's, a rank a process (train/src/comm_mpi.cpp, built only when CMake
// finds MPI, so the trainer has no MPI code and the binary without MPI no MPI symbols); and threads of
// one process, a rank a model replica (train/src/comm_threads.cpp).
// Every collective must be called by every rank, in the same order, with the same sizes.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

namespace aerolite {

class Comm {
 public:
  virtual ~Comm() = default;
  virtual int rank() const = 0;
  virtual int size() const = 0;
  // In place: v becomes the element-wise sum of every rank's v (the same result on every rank).
  virtual void allreduce_sum(double* v, int64_t n) = 0;
  virtual void allreduce_sum(float* v, int64_t n) = 0;
  // Rank 0's v to every rank.
  virtual void broadcast(double* v, int64_t n) = 0;
  // Every rank's n floats to rank 0, rank after rank: recv holds size() * n floats there (ignored elsewhere).
  virtual void gather(const float* send, int64_t n, float* recv) = 0;
  // Stops every rank of the job (MPI_Abort): a failing rank's way out, so the others do not wait forever
  // in a collective it will never join.
  [[noreturn]] virtual void abort(int code) = 0;
};

// One process: rank 0 of 1.
std::unique_ptr<Comm> single_process_comm();

// A rank that is a thread of this process (the hyperparameter replicas=N, train/src/comm_threads.cpp).
class ReplicaComm : public Comm {
 public:
  // This rank leaves with an exception: every other rank's next (or current) collective throws
  // instead of waiting for it forever.
  virtual void fail() = 0;
};

// N ranks as N threads of one process, their collectives in shared memory, each sum added in rank order
// (the sums of an MPI run of N ranks, bit for bit for two). Give comms[r] to the thread of rank r.
std::vector<std::unique_ptr<ReplicaComm>> thread_comms(int n);

// Runs rank_main(r) for every rank of comms: rank 0 on the calling thread, the others on threads of their
// own. A rank that throws marks the world failed (the others throw out of their next collective instead of
// waiting for it); when all have returned, the first failing rank's exception is rethrown. A thread that
// cannot be started fails the world the same way.
void run_ranks(const std::vector<std::unique_ptr<ReplicaComm>>& comms, const std::function<void(int rank)>& rank_main);

// This process's world: MPI's when this binary was built with MPI and started by an MPI launcher
// (mpirun sets OMPI_COMM_WORLD_SIZE, PMI_SIZE or PMIX_RANK), else a single process, without
// initialising MPI at all. Call once, at the start of main; the Comm finalizes MPI when destroyed.
std::unique_ptr<Comm> world_comm(int* argc, char*** argv);

// Whether this binary can run data-parallel (was built with MPI).
bool comm_has_mpi();

}  // namespace aerolite
