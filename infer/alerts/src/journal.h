// The alert journal's reader (the spool file re-read when an AlertDispatcher starts), apart from the dispatcher so
// that it can be tested and fuzzed on text (tests/fuzz/fuzz_alert_journal.cpp). Internal to aerolite_alerts.
#pragma once
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace aerolite::journal {

// One alert for one sink, as it is in the journal.
struct SpoolEntry {
  std::string sink;
  std::string id;     // alert_id: the same for every sink of one post() and across restarts
  std::string alert;  // compact JSON object
  std::string ack_of;  // an acknowledgement: the alert_id of the alert it acknowledges; "" for an alert
};

struct Scan {
  std::vector<SpoolEntry> pending;  // alerts without a "delivered" record, in file order, each (sink, id) once
  bool dirty = false;               // the file holds more than the pending alerts (compaction would change it)
  int64_t lines = 0;                // non-blank lines
};

// Reads journal text. Malformed lines are skipped and reported to log as "SOURCE:LINE: malformed spool line skipped
// (why)"; alert records of the old format (no alert_id) get new_id(). Never throws for any input (std::bad_alloc
// aside).
Scan scan(const std::string& data, const std::string& source, const std::function<std::string()>& new_id,
          const std::function<void(const std::string&)>& log);

}  // namespace aerolite::journal
