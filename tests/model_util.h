// Helpers shared by the model tests (test_model.cpp, test_blocks.cpp).
#pragma once

#include <cmath>
#include <string>

#include "aerolite/graph.h"
#include "aerolite/weights.h"
#include "nn/context.h"

namespace testutil {

// Random weights that keep activations alive: non-trivial BN statistics and offsets.
inline aerolite::Weights lively_weights(const aerolite::Graph& g, nn::Context& ctx) {
  using aerolite::ParamRole;
  aerolite::Weights w = aerolite::init_weights(g, ctx);
  for (const aerolite::ParamSpec& p : g.params()) {
    nn::Tensor& t = w[p.name];
    switch (p.role) {
      case ParamRole::BnWeight: t = ctx.uniform(p.shape, 0.5, 1.5); break;
      case ParamRole::BnBias: t = ctx.uniform(p.shape, -0.2, 0.2); break;
      case ParamRole::RunningMean: t = ctx.uniform(p.shape, -0.2, 0.2); break;
      case ParamRole::RunningVar: t = ctx.uniform(p.shape, 0.5, 1.5); break;
      case ParamRole::ConvWeight:
        if (p.name.find(".offset.") != std::string::npos) t = ctx.uniform(p.shape, -0.02, 0.02);
        else t = ctx.randn(p.shape, nn::DType::F32, std::sqrt(2.0 / (nn::shape_numel(p.shape) / p.shape[0])));
        break;
      default: break;
    }
  }
  return w;
}

}  // namespace testutil
