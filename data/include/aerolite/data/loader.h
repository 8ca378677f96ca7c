// Multithreaded prefetching batch loader.
//
// N worker threads build samples (Pipeline::sample, a function of (seed, epoch, index) only) and write
// them straight into preallocated batch tensors; a bounded window of `prefetch` batches is in flight.
// Batches come out in order, so the stream is identical for any worker count. Epoch order is a
// shuffle seeded by (seed, epoch). Prefetching runs across epoch boundaries.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <exception>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "aerolite/data/pipeline.h"
#include "nn/tensor.h"

namespace aerolite::data {

struct Batch {
  nn::Tensor images;   // (B, 3, S, S) float32 RGB in [0, 1]
  nn::Tensor targets;  // (M, 6): batch_index, class, cx, cy, w, h, normalised to [0, 1] (YOLOv5)
  nn::Tensor masks;    // (B, nc, S, S) float32 0/1 per-class masks
  std::vector<int64_t> image_ids;
  std::vector<std::string> paths;
  int64_t epoch = 0;
  int64_t index = 0;  // batch index within the epoch
};

struct LoaderConfig {
  int batch_size = 16;
  int workers = 2;
  int prefetch = 3;       // batches built ahead of the consumer (>= 1)
  bool shuffle = true;
  bool drop_last = false;
  uint64_t seed = 0;
  int64_t start_epoch = 0;
  // Resume inside start_epoch: the first batch delivered is batch `start_batch` of that epoch, the
  // earlier ones are never built (samples depend only on (seed, epoch, index), so this is exact).
  int64_t start_batch = 0;
  // Distributed sampler (data-parallel training): batch_size is the global batch; this loader builds
  // rank `rank`'s slice of each global batch of the epoch order, which is the same for any world size.
  // Of a global batch of b images, rank r takes positions [r*b/world, (r+1)*b/world). A last batch
  // with fewer images than ranks is dropped (every rank needs an image).
  int rank = 0, world = 1;
  // OpenCV's own thread count inside the workers (cv::setNumThreads is process-wide): -1 leaves it
  // alone; the default 1 keeps OpenCV from competing with the workers and the training kernels.
  int opencv_threads = 1;
};

// Collates samples (all imgsz x imgsz) into a Batch.
Batch collate(const std::vector<Sample>& samples, int num_classes);

// Epoch order: identity, or a shuffle seeded by (seed, epoch).
std::vector<size_t> epoch_order(size_t n, uint64_t seed, int64_t epoch, bool shuffle);

class BatchLoader {
 public:
  BatchLoader(std::shared_ptr<const Pipeline> pipeline, LoaderConfig cfg);
  ~BatchLoader();
  BatchLoader(const BatchLoader&) = delete;
  BatchLoader& operator=(const BatchLoader&) = delete;

  // The next batch of the current epoch, or nullopt at the end of the epoch (the call after that
  // starts the next epoch). A worker's exception is rethrown here as DataError naming the image.
  std::optional<Batch> next();
  // Hands a consumed batch's image and mask buffers back for reuse by later batches. Optional, but
  // fresh buffers cost a page fault per 4 KiB on first touch (tens of ms a batch at 640 on a VM):
  // call it once nothing refers to the batch's tensors any more (e.g. after the training step).
  void recycle(Batch&& b);
  // Drops the rest of the current epoch without building it (prefetched batches are discarded): the
  // next call of next() returns nullopt, the one after it the first batch of the next epoch.
  void skip_rest_of_epoch();
  int64_t batches_per_epoch() const { return batches_per_epoch_; }
  int64_t epoch() const { return epoch_; }  // epoch of the next batch
  size_t size() const { return pipeline_->size(); }
  const LoaderConfig& config() const { return cfg_; }

 private:
  struct Slot;
  void worker_loop();
  int64_t global_batch_size_of(int64_t k) const;
  int64_t batch_size_of(int64_t k) const;  // this rank's slice
  int64_t slice_begin(int64_t k) const;    // of the slice within global batch k
  const std::vector<size_t>& order_for(int64_t epoch);  // under mu_

  std::shared_ptr<const Pipeline> pipeline_;
  LoaderConfig cfg_;
  int64_t batches_per_epoch_ = 0;
  int64_t epoch_ = 0;

  std::mutex mu_;
  std::condition_variable cv_work_, cv_done_;
  bool stop_ = false;
  int64_t next_global_ = 0;     // next global batch to hand out (global = epoch offset * nb + k)
  int64_t next_sample_ = 0;     // next sample within next_claim_batch_
  int64_t claim_batch_ = 0;     // global batch whose samples are being claimed
  int64_t deliver_ = 0;         // global batch the consumer gets next
  bool epoch_end_pending_ = false;
  std::map<int64_t, std::shared_ptr<Slot>> slots_;
  std::map<int64_t, std::vector<size_t>> orders_;
  std::vector<std::pair<nn::Tensor, nn::Tensor>> free_;  // recycled (images, masks) buffers
  std::vector<std::thread> threads_;
};

}  // namespace aerolite::data
