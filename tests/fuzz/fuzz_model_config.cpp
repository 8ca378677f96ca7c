// libFuzzer harness: aerolite::ModelConfig::from_json_text. Contract: nn::Error or a valid config, which must survive
// a round trip through to_json_text (a config the parser accepts is one it writes back and accepts again).
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "aerolite/model_config.h"
#include "nn/tensor.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  aerolite::ModelConfig c;
  try {
    c = aerolite::ModelConfig::from_json_text(text, "fuzz.json");
  } catch (const nn::Error&) {
    return 0;
  }
  (void)c.channels();
  (void)c.repeats();
  (void)c.variant_tag();
  const std::string back = c.to_json_text();
  const aerolite::ModelConfig again = aerolite::ModelConfig::from_json_text(back, "round trip");  // must not throw
  if (again.to_json_text() != back) std::abort();
  return 0;
}
