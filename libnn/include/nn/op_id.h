// The op table: one OpId per line of nn/ops.def (X-macro), with its name. Every recorded tape
// entry carries its OpId, so a tape can be profiled or dumped by op name.
#pragma once

#include <cstdint>

namespace nn {

enum class OpId : uint16_t {
#define NN_OP(name, desc) name,
#include "nn/ops.def"
#undef NN_OP
  count
};
constexpr int kOpCount = static_cast<int>(OpId::count);

// The op's name as in ops.def ("conv2d"); "?" for a value out of range.
const char* op_name(OpId op);

}  // namespace nn
