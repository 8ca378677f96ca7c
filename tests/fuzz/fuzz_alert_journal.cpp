// libFuzzer harness: the alert journal reader (aerolite::journal::scan, what AlertDispatcher reads at start).
// Contract: never throws; every pending entry names a sink and an id and holds a JSON object.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "journal.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  int n = 0;
  size_t logged = 0;
  const aerolite::journal::Scan s = aerolite::journal::scan(
      text, "fuzz.spool", [&n] { return "old-" + std::to_string(++n); },
      [&logged](const std::string& line) { logged += line.size(); });
  for (const auto& e : s.pending)
    if (e.sink.empty() || e.id.empty() || e.alert.empty() || e.alert.front() != '{') std::abort();
  if (s.pending.size() > static_cast<size_t>(s.lines)) std::abort();
  return 0;
}
