#include "nn/op_id.h"
#include "nn/ops.h"

namespace nn {

namespace {
constexpr const char* kOpNames[] = {
#define NN_OP(name, desc) #name,
#include "nn/ops.def"
#undef NN_OP
};
// Both tables come from ops.def; this ties their lengths together at compile time.
static_assert(sizeof(kOpNames) / sizeof(kOpNames[0]) == static_cast<size_t>(OpId::count),
              "the op name table and OpId disagree: both must be generated from nn/ops.def");
}  // namespace

const char* op_name(OpId op) {
  const int i = static_cast<int>(op);
  return i >= 0 && i < kOpCount ? kOpNames[i] : "?";
}

const std::vector<OpInfo>& op_registry() {
  static const std::vector<OpInfo> ops = {
#define NN_OP(name, desc) {#name, desc},
#include "nn/ops.def"
#undef NN_OP
  };
  return ops;
}

}  // namespace nn
