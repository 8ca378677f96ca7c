// libFuzzer harness: aerolite::TrainConfig::from_json_text (the hyperparameter file). Contract: nn::Error or a config
// that survives a round trip through to_json_text.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "aerolite/train/train_config.h"
#include "nn/tensor.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  aerolite::TrainConfig c;
  try {
    c = aerolite::TrainConfig::from_json_text(text, "fuzz.json");
  } catch (const nn::Error&) {
    return 0;
  }
  const std::string back = c.to_json_text();
  const aerolite::TrainConfig again = aerolite::TrainConfig::from_json_text(back, "round trip");  // must not throw
  if (again.to_json_text() != back) std::abort();
  return 0;
}
