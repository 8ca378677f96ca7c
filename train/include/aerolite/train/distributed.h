// Data-parallel training over a Comm (comm.h): the gradient sum over the ranks in buckets, and the
// small per-batch agreement of all ranks (losses, a non-finite loss, a stop request, BN buffers).
// No MPI here: these work through the Comm interface, for one process as for many.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "aerolite/train/comm.h"
#include "nn/autograd.h"

namespace aerolite {

// Sums the parameters' gradients over the ranks, in place, one allreduce a bucket of about bucket_bytes
// (contiguous copies of consecutive parameters' gradients). Blocking calls: MPI_Iallreduce (libnbc) took
// about twice as long for the default model's 31 MB on the 2-core machine, and nothing would overlap it
// (the sum runs after the backward pass; docs/TRAINING.md says why).
// Why a sum and not a mean: every rank's loss is scaled by its own micro-batch size (YOLOv5's loss * bs),
// so the sum over the ranks is the gradient of one process that accumulated the ranks' micro-batches,
// and --batch stays the global batch with the single-process learning rate and weight decay. (DDP
// averages and YOLOv5 multiplies the loss by WORLD_SIZE: the same.)
class GradReducer {
 public:
  GradReducer(Comm& comm, std::vector<nn::Var> params, int64_t bucket_bytes);
  // A gradient undefined on every rank stays undefined (the optimiser skips it, as in one process);
  // undefined on some ranks only, it counts as zero there.
  void sum_grads();
  double seconds() const { return seconds_; }  // spent in sum_grads since the last reset
  // Of seconds(): in the first, tiny collective, i.e. waiting for the slowest rank to finish its backward
  // pass (load imbalance, not transfer).
  double wait_seconds() const { return wait_seconds_; }
  int64_t calls() const { return calls_; }
  void reset_stats() { seconds_ = wait_seconds_ = 0, calls_ = 0; }
  size_t buckets() const { return buckets_.size(); }

 private:
  Comm& comm_;
  std::vector<nn::Var> params_;
  std::vector<std::vector<size_t>> buckets_;  // parameter indices, in order
  std::vector<std::vector<float>> buffers_;   // one packed buffer a bucket
  double seconds_ = 0, wait_seconds_ = 0;
  int64_t calls_ = 0;
};

// 64-bit FNV-1a of the tensors' bytes in key order: equal on every rank when the ranks hold the same
// weights, buffers and optimiser state bit for bit.
uint64_t state_hash(const std::map<std::string, nn::Tensor>& tensors);
// True when every rank's hash equals rank 0's (a collective).
bool ranks_agree(Comm& comm, uint64_t hash);

// Float32 tensors through a collective of doubles: their values appended to v, and replaced by
// v[offset...] * scale (the same tensors in the same order).
void append_values(std::vector<double>& v, const std::vector<nn::Tensor*>& tensors);
void assign_scaled(const std::vector<double>& v, size_t offset, double scale, const std::vector<nn::Tensor*>& tensors);

}  // namespace aerolite
