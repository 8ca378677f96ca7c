// The alert journal's reader: see journal.h and docs/ALERTS.md (the format).
#include "journal.h"

#include <unordered_map>
#include <utility>

#include <nlohmann/json.hpp>

namespace aerolite::journal {

namespace {

using json = nlohmann::json;

struct Record {
  bool delivered = false;  // a "delivered" record, else an alert record
  SpoolEntry entry;        // entry.id is empty for an alert record of the old format (no alert_id)
};

// Empty string on success, else the reason.
std::string parse_journal_line(const std::string& line, Record& out) {
  json j = json::parse(line, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return "not JSON";
  if (!j.is_object()) return "not a JSON object";
  auto sink = j.find("sink");
  if (sink == j.end() || !sink->is_string() || sink->get<std::string>().empty()) return "no \"sink\" name";
  auto done = j.find("delivered");
  if (done != j.end()) {
    if (!done->is_string() || done->get<std::string>().empty()) return "bad \"delivered\" alert_id";
    out.delivered = true;
    out.entry = {sink->get<std::string>(), done->get<std::string>(), "", ""};
    return "";
  }
  auto alert = j.find("alert");
  if (alert == j.end() || !alert->is_object()) return "no \"alert\" object";
  std::string id;
  auto id_it = j.find("alert_id");
  if (id_it != j.end()) {
    if (!id_it->is_string() || id_it->get<std::string>().empty()) return "bad \"alert_id\"";
    id = id_it->get<std::string>();
  }
  std::string ack_of;  // optional (acknowledgements only; journals written before it have none)
  auto ack_it = j.find("ack_of");
  if (ack_it != j.end()) {
    if (!ack_it->is_string() || ack_it->get<std::string>().empty()) return "bad \"ack_of\" alert_id";
    ack_of = ack_it->get<std::string>();
  }
  out.delivered = false;
  out.entry = {sink->get<std::string>(), std::move(id), alert->dump(), std::move(ack_of)};
  return "";
}

}  // namespace

Scan scan(const std::string& data, const std::string& source, const std::function<std::string()>& new_id,
          const std::function<void(const std::string&)>& log) {
  Scan out;
  std::vector<SpoolEntry> entries;
  std::vector<bool> pending;
  std::unordered_map<std::string, size_t> index;  // sink '\0' alert_id -> entries
  size_t pos = 0;
  for (int lineno = 1; pos < data.size(); ++lineno) {
    size_t nl = data.find('\n', pos);
    if (nl == std::string::npos) {
      nl = data.size();
      out.dirty = true;  // no final newline (a torn append): rewrite, so the next append starts on a line of its own
    }
    const std::string line = data.substr(pos, nl - pos);
    pos = nl + 1;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    ++out.lines;
    Record r;
    const std::string why = parse_journal_line(line, r);
    if (!why.empty()) {
      log(source + ":" + std::to_string(lineno) + ": malformed spool line skipped (" + why + ")");
      out.dirty = true;
      continue;
    }
    if (r.delivered) {
      out.dirty = true;
      auto it = index.find(r.entry.sink + '\0' + r.entry.id);
      if (it != index.end()) pending[it->second] = false;
      continue;
    }
    if (r.entry.id.empty()) {  // a spool file of the old format: give its alerts an id (kept by the rewrite)
      r.entry.id = new_id();
      out.dirty = true;
    }
    if (!index.emplace(r.entry.sink + '\0' + r.entry.id, entries.size()).second) {
      out.dirty = true;  // the same alert for the same sink twice: queue it once
      continue;
    }
    entries.push_back(std::move(r.entry));
    pending.push_back(true);
  }
  for (size_t i = 0; i < entries.size(); ++i)
    if (pending[i]) out.pending.push_back(std::move(entries[i]));
  return out;
}

}  // namespace aerolite::journal
