// No floating-point contraction: torch computes `v *= d; v += (1 - d) * msd[k]` unfused.
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

#include "nn/ema.h"

#include <cmath>

#include "nn/dispatch.h"

namespace nn {

namespace {

template <class T>
void ema_kernel(const Tensor& ema, const Tensor& cur, double d) {
  T* __restrict e = ema.data<T>();
  const T* __restrict c = cur.data<T>();
  const T td = static_cast<T>(d);
  const T omd = static_cast<T>(1 - d);
  const int64_t n = ema.numel();
  // an explicit SIMD loop (the ema and the model never share storage): same per-element values
#pragma omp simd
  for (int64_t j = 0; j < n; ++j) e[j] = e[j] * td + omd * c[j];  // v *= d; v += (1 - d) * msd[k]
}

}  // namespace

ModelEMA::ModelEMA(const NamedTensors& model, double decay, double tau, int64_t updates)
    : decay_(decay), tau_(tau), updates_(updates) {
  init(model);
}

ModelEMA::ModelEMA(const std::map<std::string, Tensor>& model, double decay, double tau, int64_t updates)
    : decay_(decay), tau_(tau), updates_(updates) {
  init(NamedTensors(model.begin(), model.end()));
}

void ModelEMA::init(const NamedTensors& model) {
  NN_CHECK(tau_ > 0, "ModelEMA: tau must be positive");
  NN_CHECK(decay_ >= 0 && decay_ <= 1, "ModelEMA: decay must be in [0, 1]");
  NN_CHECK(updates_ >= 0, "ModelEMA: updates must be >= 0");
  for (const auto& kv : model) {
    NN_CHECK(kv.second.defined(), "ModelEMA: tensor '" + kv.first + "' is undefined");
    NN_CHECK(!index_.count(kv.first), "ModelEMA: duplicate tensor name '" + kv.first + "'");
    index_[kv.first] = ema_.size();
    ema_.emplace_back(kv.first, kv.second.clone());  // clone(): own, contiguous storage
  }
}

double ModelEMA::decay_at(int64_t updates) const {
  // self.decay = lambda x: decay * (1 - math.exp(-x / tau))
  return decay_ * (1 - std::exp(-static_cast<double>(updates) / tau_));
}

template <class Lookup>
void ModelEMA::update_impl(size_t n_current, Lookup&& lookup) {
  NN_CHECK(n_current == ema_.size(), "ModelEMA::update: got " + std::to_string(n_current) + " tensors, the EMA has " +
                                         std::to_string(ema_.size()));
  // Validate everything before touching the EMA.
  std::vector<Tensor> cur(ema_.size());
  for (size_t i = 0; i < ema_.size(); ++i) {
    const std::string& name = ema_[i].first;
    const Tensor* t = lookup(name);
    NN_CHECK(t != nullptr, "ModelEMA::update: tensor '" + name + "' is missing");
    NN_CHECK(t->defined(), "ModelEMA::update: tensor '" + name + "' is undefined");
    NN_CHECK(t->shape() == ema_[i].second.shape(), "ModelEMA::update: tensor '" + name + "' is " + t->str() +
                                                       ", the EMA holds " + ema_[i].second.str());
    cur[i] = t->to(ema_[i].second.dtype()).contiguous();
  }
  updates_ += 1;
  const double d = decay_at(updates_);
  for (size_t i = 0; i < ema_.size(); ++i) {
    const Tensor& e = ema_[i].second;
    NN_DISPATCH(e.dtype(), T, ema_kernel<T>(e, cur[i], d));
  }
}

void ModelEMA::update(const NamedTensors& current) {
  std::map<std::string, const Tensor*> m;
  for (const auto& kv : current) {
    NN_CHECK(!m.count(kv.first), "ModelEMA::update: duplicate tensor name '" + kv.first + "'");
    NN_CHECK(index_.count(kv.first), "ModelEMA::update: unexpected tensor '" + kv.first + "' (not in the EMA)");
    m[kv.first] = &kv.second;
  }
  update_impl(current.size(), [&](const std::string& n) -> const Tensor* {
    auto it = m.find(n);
    return it == m.end() ? nullptr : it->second;
  });
}

void ModelEMA::update(const std::map<std::string, Tensor>& current) {
  for (const auto& kv : current)
    NN_CHECK(index_.count(kv.first), "ModelEMA::update: unexpected tensor '" + kv.first + "' (not in the EMA)");
  update_impl(current.size(), [&](const std::string& n) -> const Tensor* {
    auto it = current.find(n);
    return it == current.end() ? nullptr : &it->second;
  });
}

const Tensor& ModelEMA::get(const std::string& name) const {
  auto it = index_.find(name);
  NN_CHECK(it != index_.end(), "ModelEMA::get: no tensor '" + name + "'");
  return ema_[it->second].second;
}

std::map<std::string, Tensor> ModelEMA::tensor_map() const { return std::map<std::string, Tensor>(ema_.begin(), ema_.end()); }

std::map<std::string, Tensor> ModelEMA::state_dict() const {
  std::map<std::string, Tensor> sd;
  for (const auto& kv : ema_) sd["ema." + kv.first] = kv.second.clone();
  sd["updates"] = Tensor::scalar(static_cast<double>(updates_), DType::F64);
  return sd;
}

void ModelEMA::load_state_dict(const std::map<std::string, Tensor>& sd) {
  const std::string who = "ModelEMA::load_state_dict: ";
  auto it = sd.find("updates");
  NN_CHECK(it != sd.end() && it->second.defined(), who + "missing key 'updates'");
  NN_CHECK(it->second.numel() == 1, who + "key 'updates' should hold one value, got " + it->second.str());
  const double u = it->second.item();
  NN_CHECK(u >= 0 && u == std::floor(u) && u < 9007199254740992.0, who + "key 'updates' is not a non-negative integer");
  std::vector<Tensor> loaded(ema_.size());
  for (size_t i = 0; i < ema_.size(); ++i) {
    const std::string key = "ema." + ema_[i].first;
    auto jt = sd.find(key);
    NN_CHECK(jt != sd.end() && jt->second.defined(), who + "missing key '" + key + "'");
    NN_CHECK(jt->second.shape() == ema_[i].second.shape(),
             who + "key '" + key + "' is " + jt->second.str() + ", the EMA holds " + ema_[i].second.str());
    loaded[i] = jt->second;
  }
  for (const auto& kv : sd)
    if (kv.first != "updates") {
      NN_CHECK(kv.first.rfind("ema.", 0) == 0 && index_.count(kv.first.substr(4)),
               who + "unexpected key '" + kv.first + "'");
    }
  for (size_t i = 0; i < ema_.size(); ++i) ema_[i].second.copy_from(loaded[i]);
  updates_ = static_cast<int64_t>(u);
}

}  // namespace nn
