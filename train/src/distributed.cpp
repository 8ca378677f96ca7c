#include "aerolite/train/distributed.h"

#include <chrono>
#include <cstring>

namespace aerolite {

GradReducer::GradReducer(Comm& comm, std::vector<nn::Var> params, int64_t bucket_bytes)
    : comm_(comm), params_(std::move(params)) {
  int64_t bytes = 0;
  for (size_t i = 0; i < params_.size(); ++i) {
    NN_CHECK(params_[i].value().dtype() == nn::DType::F32, "data-parallel training needs float32 parameters");
    if (buckets_.empty() || bytes >= bucket_bytes) buckets_.emplace_back(), bytes = 0;
    buckets_.back().push_back(i);
    bytes += params_[i].value().numel() * static_cast<int64_t>(sizeof(float));
  }
  buffers_.resize(buckets_.size());
  for (size_t b = 0; b < buckets_.size(); ++b) {
    int64_t n = 0;
    for (size_t i : buckets_[b]) n += params_[i].value().numel();
    buffers_[b].resize(static_cast<size_t>(n));
  }
}

void GradReducer::sum_grads() {
  const auto t0 = std::chrono::steady_clock::now();
  // How many ranks have each gradient: 0 keeps it undefined everywhere.
  std::vector<double> defined(params_.size());
  for (size_t i = 0; i < params_.size(); ++i) defined[i] = params_[i].grad().defined() ? 1 : 0;
  comm_.allreduce_sum(defined.data(), static_cast<int64_t>(defined.size()));
  const auto t1 = std::chrono::steady_clock::now();
  wait_seconds_ += std::chrono::duration<double>(t1 - t0).count();
  for (size_t b = 0; b < buckets_.size(); ++b) {
    float* p = buffers_[b].data();
    for (size_t i : buckets_[b]) {
      const int64_t n = params_[i].value().numel();
      const nn::Tensor& g = params_[i].grad();
      if (g.defined()) std::memcpy(p, g.contiguous().data<float>(), static_cast<size_t>(n) * sizeof(float));
      else std::memset(p, 0, static_cast<size_t>(n) * sizeof(float));
      p += n;
    }
    comm_.allreduce_sum(buffers_[b].data(), static_cast<int64_t>(buffers_[b].size()));
  }
  for (size_t b = 0; b < buckets_.size(); ++b) {
    const float* p = buffers_[b].data();
    for (size_t i : buckets_[b]) {
      const nn::Var& v = params_[i];
      const int64_t n = v.value().numel();
      if (defined[i] > 0) {
        nn::Tensor& g = v.mutable_grad();
        if (!g.defined() || !g.is_contiguous()) g = nn::Tensor::empty(v.value().shape(), nn::DType::F32);
        std::memcpy(g.data<float>(), p, static_cast<size_t>(n) * sizeof(float));
      }
      p += n;
    }
  }
  seconds_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ++calls_;
}

uint64_t state_hash(const std::map<std::string, nn::Tensor>& tensors) {
  uint64_t h = 1469598103934665603ull;
  for (const auto& [name, t] : tensors) {
    const nn::Tensor c = t.contiguous();
    const auto* p = static_cast<const unsigned char*>(c.raw_data());
    const size_t bytes = static_cast<size_t>(c.numel()) * nn::dtype_size(c.dtype());
    for (size_t i = 0; i < bytes; ++i) h = (h ^ p[i]) * 1099511628211ull;
  }
  return h;
}

bool ranks_agree(Comm& comm, uint64_t hash) {
  // Two 32-bit halves: a double holds them exactly.
  double v[2] = {static_cast<double>(hash >> 32), static_cast<double>(hash & 0xFFFFFFFFu)};
  double root[2] = {v[0], v[1]};
  comm.broadcast(root, 2);
  double differ = (root[0] != v[0] || root[1] != v[1]) ? 1 : 0;
  comm.allreduce_sum(&differ, 1);
  return differ == 0;
}

void append_values(std::vector<double>& v, const std::vector<nn::Tensor*>& tensors) {
  for (const nn::Tensor* t : tensors) {
    NN_CHECK(t->dtype() == nn::DType::F32 && t->is_contiguous(), "append_values: float32 contiguous tensors only");
    v.insert(v.end(), t->data<float>(), t->data<float>() + t->numel());
  }
}

void assign_scaled(const std::vector<double>& v, size_t offset, double scale, const std::vector<nn::Tensor*>& tensors) {
  for (nn::Tensor* t : tensors)
    for (int64_t i = 0; i < t->numel(); ++i) t->data<float>()[i] = static_cast<float>(v[offset++] * scale);
}

}  // namespace aerolite
