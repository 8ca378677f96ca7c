// Exponential moving average of model weights: YOLOv5 utils/torch_utils.py ModelEMA.
//
// Holds its own copy (clone) of a model's named tensors (weights and BatchNorm buffers), made at
// construction. update(current) does
//     updates += 1
//     d = decay * (1 - exp(-updates / tau))          // ramps up from 0: early EMA follows the model
//     ema = ema * d + (1 - d) * current              // every (floating) tensor
// computed in each tensor's dtype with d and 1 - d rounded to it, as torch does for
// `v *= d; v += (1 - d) * msd[k]`. (All libnn dtypes are floating; YOLOv5's integer buffers such
// as num_batches_tracked are not averaged and simply do not exist here.)
// The EMA tensors are what YOLOv5 evaluates and saves as the checkpoint's model.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "nn/tensor.h"

namespace nn {

class ModelEMA {
 public:
  using NamedTensors = std::vector<std::pair<std::string, Tensor>>;

  // Copies `model`. Names must be unique and tensors defined.
  explicit ModelEMA(const NamedTensors& model, double decay = 0.9999, double tau = 2000, int64_t updates = 0);
  explicit ModelEMA(const std::map<std::string, Tensor>& model, double decay = 0.9999, double tau = 2000,
                    int64_t updates = 0);

  // One EMA step towards `current`, which must hold exactly the EMA's names (any order) with the
  // same shapes (a different dtype is converted); throws nn::Error naming the offending tensor.
  void update(const NamedTensors& current);
  void update(const std::map<std::string, Tensor>& current);

  // d for a given update count: decay * (1 - exp(-updates / tau)).
  double decay_at(int64_t updates) const;
  double decay() const { return decay_; }
  double tau() const { return tau_; }
  int64_t updates() const { return updates_; }

  // The EMA tensors, in construction order.
  const NamedTensors& tensors() const { return ema_; }
  const Tensor& get(const std::string& name) const;  // throws when absent
  bool contains(const std::string& name) const { return index_.count(name) != 0; }
  std::map<std::string, Tensor> tensor_map() const;  // shares storage with the EMA

  // State as named tensors: "ema.<name>" (each EMA tensor, cloned) and "updates" (F64 scalar).
  // load_state_dict requires every "ema.<name>" of this EMA (same shape) and "updates"; it throws
  // nn::Error naming the missing or mismatched key, and changes nothing when it throws.
  std::map<std::string, Tensor> state_dict() const;
  void load_state_dict(const std::map<std::string, Tensor>& sd);

 private:
  void init(const NamedTensors& model);
  template <class Lookup> void update_impl(size_t n_current, Lookup&& lookup);

  NamedTensors ema_;
  std::map<std::string, size_t> index_;
  double decay_, tau_;
  int64_t updates_;
};

}  // namespace nn
