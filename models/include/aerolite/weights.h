// Named weights of a model (PyTorch state_dict naming): initialisation, validation, file I/O.
#pragma once

#include <map>
#include <set>
#include <string>

#include "aerolite/graph.h"
#include "nn/context.h"
#include "nn/safetensors.h"

namespace aerolite {

using Weights = std::map<std::string, nn::Tensor>;

// PyTorch default initialisation (Conv2d / Linear: kaiming_uniform(a = sqrt 5), bias U(+-1/sqrt fan_in);
// BatchNorm 1 / 0, running stats 0 / 1), DCN offset convs zero, detection biases as YOLOv5
// (obj += log(8 / (640/s)^2), cls += log(0.6 / (nc - 0.99999))). float32.
Weights init_weights(const Graph& g, nn::Context& ctx);

// Throws nn::Error naming `source` and the tensor on a missing tensor or a shape mismatch; extra
// tensors are an error too unless allow_extra (e.g. a file holding several variants' weights).
// may_be_absent: tensors that need not be there (an int8 model's quantized convs, aerolite/quant.h).
void check_weights(const Graph& g, const Weights& w, const std::string& source, bool allow_extra = false,
                   const std::set<std::string>& may_be_absent = {});

// Loads the graph's tensors (as float32) from a safetensors file and checks them.
Weights load_weights(const Graph& g, const std::string& path, bool allow_extra = false);

// Writes atomically; the model config goes into the metadata under "config".
void save_weights(const std::string& path, const Graph& g, const Weights& w,
                  nn::StoreType store = nn::StoreType::F32);

}  // namespace aerolite
