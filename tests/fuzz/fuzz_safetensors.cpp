// libFuzzer harness: nn::parse_safetensors, the parser under load_safetensors. Contract: nn::Error or a TensorFile.
#include <cstddef>
#include <cstdint>

#include "nn/safetensors.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  try {
    const nn::TensorFile tf = nn::parse_safetensors(data, size, "fuzz.safetensors");
    // Touch what the loader returned: every tensor owns numel elements of its dtype.
    double sum = 0;
    for (const auto& [name, t] : tf.tensors) {
      const nn::Tensor c = t.contiguous();
      if (c.numel() > 0) sum += c.dtype() == nn::DType::F64 ? c.data<double>()[c.numel() - 1] : c.data<float>()[c.numel() - 1];
      (void)tf.get(name, t.shape());
    }
    (void)sum;
  } catch (const nn::Error&) {
  }
  return 0;
}
