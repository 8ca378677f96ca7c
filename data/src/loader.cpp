// Multithreaded prefetching batch loader (see loader.h).
#include "aerolite/data/loader.h"

#include <algorithm>
#include <cstring>
#include <numeric>

#include <sys/mman.h>

#include <opencv2/core/utility.hpp>

namespace aerolite::data {

namespace {

// Writes one sample into row b of the batch tensors.
void write_sample(const Sample& s, int num_classes, int64_t S, float* images, float* masks, int64_t b) {
  if (s.image.rows != S || s.image.cols != S || s.image.type() != CV_8UC3)
    throw DataError("sample of '" + s.path + "' is " + std::to_string(s.image.cols) + "x" + std::to_string(s.image.rows) +
                    ", expected " + std::to_string(S) + "x" + std::to_string(S) + " RGB");
  const int64_t plane = S * S;
  float* r = images + b * 3 * plane;
  float* g = r + plane;
  float* bl = g + plane;
  const float k = 1.0f / 255.0f;
  for (int64_t y = 0; y < S; ++y) {
    const uint8_t* p = s.image.ptr<uint8_t>(static_cast<int>(y));
    const int64_t o = y * S;
    for (int64_t x = 0; x < S; ++x) {
      r[o + x] = p[3 * x] * k;
      g[o + x] = p[3 * x + 1] * k;
      bl[o + x] = p[3 * x + 2] * k;
    }
  }
  float* m = masks + b * num_classes * plane;
  for (int c = 0; c < num_classes; ++c) {
    float* dst = m + c * plane;
    if (c >= static_cast<int>(s.class_masks.size()) || s.class_masks[c].empty()) {
      std::memset(dst, 0, sizeof(float) * plane);
      continue;
    }
    const cv::Mat& cm = s.class_masks[c];
    for (int64_t y = 0; y < S; ++y) {
      const uint8_t* p = cm.ptr<uint8_t>(static_cast<int>(y));
      for (int64_t x = 0; x < S; ++x) dst[y * S + x] = p[x] ? 1.0f : 0.0f;
    }
  }
}

// Fresh batch buffers are large (B*(3+nc)*S*S floats); first-touch page faults on them cost more
// than building the samples on some VMs. Ask for transparent huge pages on the page-aligned interior.
nn::Tensor big_tensor(const nn::Shape& shape) {
  nn::Tensor t = nn::Tensor::empty(shape);
  const size_t bytes = static_cast<size_t>(t.numel()) * sizeof(float);
  const uintptr_t huge = uintptr_t(2) << 20;
  const uintptr_t a = reinterpret_cast<uintptr_t>(t.raw_data());
  const uintptr_t lo = (a + huge - 1) & ~(huge - 1), hi = (a + bytes) & ~(huge - 1);
  if (hi > lo) ::madvise(reinterpret_cast<void*>(lo), hi - lo, MADV_HUGEPAGE);
  return t;
}

nn::Tensor make_targets(const std::vector<std::vector<Box>>& boxes, int64_t S) {
  int64_t n = 0;
  for (auto& v : boxes) n += static_cast<int64_t>(v.size());
  nn::Tensor t = nn::Tensor::zeros({n, 6});
  float* p = t.data<float>();
  const float inv = 1.0f / static_cast<float>(S);
  for (size_t b = 0; b < boxes.size(); ++b)
    for (const Box& bx : boxes[b]) {
      p[0] = static_cast<float>(b);
      p[1] = static_cast<float>(bx.class_id);
      p[2] = 0.5f * (bx.x1 + bx.x2) * inv;
      p[3] = 0.5f * (bx.y1 + bx.y2) * inv;
      p[4] = (bx.x2 - bx.x1) * inv;
      p[5] = (bx.y2 - bx.y1) * inv;
      p += 6;
    }
  return t;
}

}  // namespace

Batch collate(const std::vector<Sample>& samples, int num_classes) {
  Batch b;
  const int64_t B = static_cast<int64_t>(samples.size());
  const int64_t S = B ? samples[0].image.rows : 0;
  b.images = nn::Tensor::empty({B, 3, S, S});
  b.masks = nn::Tensor::empty({B, num_classes, S, S});
  std::vector<std::vector<Box>> boxes;
  for (int64_t i = 0; i < B; ++i) {
    write_sample(samples[i], num_classes, S, b.images.data<float>(), b.masks.data<float>(), i);
    boxes.push_back(samples[i].boxes);
    b.image_ids.push_back(samples[i].image_id);
    b.paths.push_back(samples[i].path);
  }
  b.targets = make_targets(boxes, S);
  return b;
}

std::vector<size_t> epoch_order(size_t n, uint64_t seed, int64_t epoch, bool shuffle) {
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), size_t(0));
  if (!shuffle) return order;
  Rng rng(Rng::mix(seed ^ 0x53485546464C45ull, epoch, 0xFFFFFFFFull));  // distinct from sample streams
  for (size_t i = n; i > 1; --i) std::swap(order[i - 1], order[static_cast<size_t>(rng.randint(static_cast<int64_t>(i)))]);
  return order;
}

struct BatchLoader::Slot {
  int64_t epoch = 0, k = 0, size = 0;
  int64_t remaining = 0;
  nn::Tensor images, masks;
  std::vector<std::vector<Box>> boxes;
  std::vector<int64_t> ids;
  std::vector<std::string> paths;
  std::exception_ptr error;
  std::string error_message;
};

BatchLoader::BatchLoader(std::shared_ptr<const Pipeline> pipeline, LoaderConfig cfg)
    : pipeline_(std::move(pipeline)), cfg_(cfg) {
  if (!pipeline_) throw DataError("BatchLoader: no pipeline");
  if (cfg_.batch_size < 1) throw DataError("BatchLoader: batch_size must be >= 1, got " + std::to_string(cfg_.batch_size));
  if (cfg_.workers < 1) cfg_.workers = 1;
  if (cfg_.prefetch < 1) cfg_.prefetch = 1;
  const int64_t n = static_cast<int64_t>(pipeline_->size());
  if (n == 0) throw DataError("BatchLoader: the dataset '" + pipeline_->dataset().source + "' has no usable images");
  if (cfg_.world < 1 || cfg_.rank < 0 || cfg_.rank >= cfg_.world)
    throw DataError("BatchLoader: rank " + std::to_string(cfg_.rank) + " outside a world of " + std::to_string(cfg_.world));
  if (cfg_.batch_size < cfg_.world)
    throw DataError("BatchLoader: a global batch of " + std::to_string(cfg_.batch_size) + " for " +
                    std::to_string(cfg_.world) + " ranks leaves ranks without images");
  batches_per_epoch_ = cfg_.drop_last ? n / cfg_.batch_size : (n + cfg_.batch_size - 1) / cfg_.batch_size;
  if (batches_per_epoch_ > 0 && global_batch_size_of(batches_per_epoch_ - 1) < cfg_.world) --batches_per_epoch_;
  if (batches_per_epoch_ == 0)
    throw DataError("BatchLoader: " + std::to_string(n) + " images are fewer than one batch of " + std::to_string(cfg_.batch_size) +
                    (cfg_.world > 1 ? " images for " + std::to_string(cfg_.world) + " ranks" : std::string(" with drop_last")));
  if (cfg_.start_batch < 0 || cfg_.start_batch >= batches_per_epoch_)
    throw DataError("BatchLoader: start_batch " + std::to_string(cfg_.start_batch) + " is outside the epoch's " +
                    std::to_string(batches_per_epoch_) + " batches");
  epoch_ = cfg_.start_epoch;
  deliver_ = claim_batch_ = cfg_.start_batch;
  if (cfg_.opencv_threads >= 0) cv::setNumThreads(cfg_.opencv_threads);
  threads_.reserve(cfg_.workers);
  for (int i = 0; i < cfg_.workers; ++i) threads_.emplace_back([this] { worker_loop(); });
}

BatchLoader::~BatchLoader() {
  {
    std::lock_guard<std::mutex> lk(mu_);
    stop_ = true;
  }
  cv_work_.notify_all();
  cv_done_.notify_all();
  for (auto& t : threads_)
    if (t.joinable()) t.join();
}

int64_t BatchLoader::global_batch_size_of(int64_t k) const {
  const int64_t n = static_cast<int64_t>(pipeline_->size());
  return std::min<int64_t>(cfg_.batch_size, n - k * cfg_.batch_size);
}

int64_t BatchLoader::slice_begin(int64_t k) const { return cfg_.rank * global_batch_size_of(k) / cfg_.world; }

int64_t BatchLoader::batch_size_of(int64_t k) const {
  return (cfg_.rank + 1) * global_batch_size_of(k) / cfg_.world - slice_begin(k);
}

const std::vector<size_t>& BatchLoader::order_for(int64_t epoch) {
  auto it = orders_.find(epoch);
  if (it == orders_.end()) {
    it = orders_.emplace(epoch, epoch_order(pipeline_->size(), cfg_.seed, epoch, cfg_.shuffle)).first;
    // Orders of epochs already delivered are no longer needed.
    const int64_t delivered_epoch = cfg_.start_epoch + deliver_ / batches_per_epoch_;
    while (!orders_.empty() && orders_.begin()->first < delivered_epoch) orders_.erase(orders_.begin());
    it = orders_.find(epoch);
  }
  return it->second;
}

void BatchLoader::worker_loop() {
  const int nc = pipeline_->num_classes();
  const int64_t S = pipeline_->config().imgsz;
  std::unique_lock<std::mutex> lk(mu_);
  while (true) {
    cv_work_.wait(lk, [&] { return stop_ || claim_batch_ < deliver_ + cfg_.prefetch; });
    if (stop_) return;
    const int64_t g = claim_batch_;
    const int64_t epoch = cfg_.start_epoch + g / batches_per_epoch_, k = g % batches_per_epoch_;
    const int64_t bs = batch_size_of(k);
    std::shared_ptr<Slot> slot;
    auto sit = slots_.find(g);
    if (sit == slots_.end()) {
      slot = std::make_shared<Slot>();
      slot->epoch = epoch;
      slot->k = k;
      slot->size = bs;
      slot->remaining = bs;
      // Buffers handed back by recycle() first: fresh ones cost a page fault per 4 KiB on first touch.
      auto fit = std::find_if(free_.begin(), free_.end(), [&](const std::pair<nn::Tensor, nn::Tensor>& f) {
        return f.first.shape() == nn::Shape{bs, 3, S, S} && f.second.shape() == nn::Shape{bs, nc, S, S};
      });
      if (fit != free_.end()) {
        slot->images = std::move(fit->first);
        slot->masks = std::move(fit->second);
        free_.erase(fit);
      } else {
        slot->images = big_tensor({bs, 3, S, S});
        slot->masks = big_tensor({bs, nc, S, S});
      }
      slot->boxes.resize(bs);
      slot->ids.resize(bs);
      slot->paths.resize(bs);
      slots_[g] = slot;
    } else {
      slot = sit->second;
    }
    const int64_t j = next_sample_;
    if (++next_sample_ == bs) {
      next_sample_ = 0;
      ++claim_batch_;
    }
    const size_t index = order_for(epoch)[static_cast<size_t>(k * cfg_.batch_size + slice_begin(k) + j)];
    lk.unlock();

    std::exception_ptr err;
    std::string msg;
    const ImageRecord& rec = pipeline_->dataset().images[index];
    try {
      Sample s = pipeline_->sample(cfg_.seed, epoch, index);
      write_sample(s, nc, S, slot->images.data<float>(), slot->masks.data<float>(), j);
      slot->boxes[j] = std::move(s.boxes);
      slot->ids[j] = s.image_id;
      slot->paths[j] = s.path;
    } catch (const std::exception& e) {
      err = std::current_exception();
      msg = std::string("data loader: sample ") + std::to_string(index) + " (image '" + rec.path + "', id " +
            std::to_string(rec.id) + ", epoch " + std::to_string(epoch) + "): " + e.what();
    } catch (...) {
      err = std::current_exception();
      msg = "data loader: sample " + std::to_string(index) + " (image '" + rec.path + "'): unknown exception";
    }

    lk.lock();
    if (err && !slot->error) {
      slot->error = err;
      slot->error_message = msg;
    }
    if (--slot->remaining == 0) cv_done_.notify_all();
  }
}

void BatchLoader::recycle(Batch&& b) {
  if (!b.images.defined() || !b.masks.defined()) return;
  std::lock_guard<std::mutex> lk(mu_);
  if (free_.size() >= static_cast<size_t>(cfg_.prefetch + 1)) return;
  free_.emplace_back(std::move(b.images), std::move(b.masks));
  b = Batch{};
}

void BatchLoader::skip_rest_of_epoch() {
  {
    std::lock_guard<std::mutex> lk(mu_);
    const int64_t next_epoch_start = (epoch_ - cfg_.start_epoch + 1) * batches_per_epoch_;
    if (deliver_ >= next_epoch_start) return;  // already at the end-of-epoch marker
    deliver_ = next_epoch_start;
    if (claim_batch_ < deliver_) {
      claim_batch_ = deliver_;
      next_sample_ = 0;
    }
    // Workers still building a dropped batch hold their own reference to it.
    slots_.erase(slots_.begin(), slots_.lower_bound(deliver_));
  }
  cv_work_.notify_all();
}

std::optional<Batch> BatchLoader::next() {
  std::unique_lock<std::mutex> lk(mu_);
  const int64_t e = cfg_.start_epoch + deliver_ / batches_per_epoch_;
  if (e != epoch_) {
    epoch_ = e;
    return std::nullopt;
  }
  const int64_t g = deliver_;
  cv_done_.wait(lk, [&] {
    if (stop_) return true;
    auto it = slots_.find(g);
    return it != slots_.end() && it->second->remaining == 0;
  });
  if (stop_) throw DataError("BatchLoader::next: the loader is shutting down");
  std::shared_ptr<Slot> slot = slots_[g];
  slots_.erase(g);
  ++deliver_;
  lk.unlock();
  cv_work_.notify_all();
  if (slot->error) throw DataError(slot->error_message);

  Batch b;
  b.images = slot->images;
  b.masks = slot->masks;
  b.targets = make_targets(slot->boxes, pipeline_->config().imgsz);
  b.image_ids = std::move(slot->ids);
  b.paths = std::move(slot->paths);
  b.epoch = slot->epoch;
  b.index = slot->k;
  return b;
}

}  // namespace aerolite::data
