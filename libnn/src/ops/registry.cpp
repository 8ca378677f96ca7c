#include "nn/ops.h"

namespace nn {

const std::vector<OpInfo>& op_registry() {
  static const std::vector<OpInfo> ops = {
#define NN_OP(name, desc) {#name, desc},
#include "nn/ops.def"
#undef NN_OP
  };
  return ops;
}

}  // namespace nn
