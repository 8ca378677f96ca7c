// Gradient-check harness (after ggml's test-backend-ops): one small case struct per op variant,
// registered at static-init time; test_gradcheck.cpp runs them all in float64 with central
// differences, and fails if an op of nn/ops.def has no case.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "nn/autograd.h"
#include "nn/ops.h"

namespace gradcheck {

struct Case {
  std::string op;       // name in nn/ops.def
  std::string variant;  // what this case exercises
  // Builds float64 inputs; the ones with requires_grad are checked.
  std::function<std::vector<nn::Var>(nn::Context&)> inputs;
  std::function<nn::Var(nn::Context&, const std::vector<nn::Var>&)> forward;
  double eps = 1e-6;   // central-difference step
  double atol = 1e-7;  // |analytic - numeric| <= atol + rtol * |numeric|
  double rtol = 1e-5;
};

std::vector<Case>& registry();

struct Register {
  explicit Register(Case c) { registry().push_back(std::move(c)); }
};

// Pointer to element `flat` (row-major over the view's shape) of a float64 tensor of any layout.
double* element(const nn::Tensor& t, int64_t flat);

}  // namespace gradcheck

#define GC_CONCAT2(a, b) a##b
#define GC_CONCAT(a, b) GC_CONCAT2(a, b)
#define GRADCHECK(...) static ::gradcheck::Register GC_CONCAT(gc_reg_, __LINE__)(::gradcheck::Case{__VA_ARGS__})
