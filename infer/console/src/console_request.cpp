// The console's request checks: see console_request.h.
#include "aerolite/console_request.h"

#include <cctype>
#include <cstdint>
#include <stdexcept>

#include <nlohmann/json.hpp>

namespace aerolite::console {

namespace {

// Strict decimal 0..max with no sign, no spaces and no leading zeros (except "0"); -1 when it is not one.
long parse_decimal(const std::string& s, long max) {
  if (s.empty() || s.size() > 5 || (s.size() > 1 && s[0] == '0')) return -1;
  long v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return -1;
    v = v * 10 + (c - '0');
  }
  return v <= max ? v : -1;
}

// Dotted-quad IPv4 (four decimal octets); sets first to the first octet.
bool is_ipv4(const std::string& s, long& first) {
  size_t pos = 0;
  for (int i = 0; i < 4; ++i) {
    const size_t dot = i < 3 ? s.find('.', pos) : s.size();
    if (dot == std::string::npos) return false;
    const long octet = parse_decimal(s.substr(pos, dot - pos), 255);
    if (octet < 0) return false;
    if (i == 0) first = octet;
    pos = dot + 1;
  }
  return true;
}

// A bracketed IPv6 literal's inside: hex digits, ':' and '.' only (the socket layer validates the rest).
bool looks_ipv6(const std::string& s) {
  if (s.find(':') == std::string::npos || s.size() > 45) return false;
  for (char c : s)
    if (!std::isxdigit(static_cast<unsigned char>(c)) && c != ':' && c != '.') return false;
  return true;
}

struct RouteEntry {
  const char* path;
  const char* method;
  Route route;
};
constexpr RouteEntry kRoutes[] = {
    {"/", "GET", Route::Page},           {"/console.js", "GET", Route::Script},   {"/console.css", "GET", Route::Style},
    {"/stream.mjpg", "GET", Route::Stream}, {"/frame.jpg", "GET", Route::Frame}, {"/api/events", "GET", Route::Events},
    {"/api/state", "GET", Route::State},   {"/api/timeline", "GET", Route::Timeline}, {"/api/alerts", "GET", Route::Alerts},
    {"/api/ack", "POST", Route::Ack},
};

Verdict reject(int status, std::string why) { return Verdict{status, Route::Page, std::move(why)}; }

bool suspicious_path(const std::string& p) {
  if (p.empty() || p[0] != '/' || p.find("..") != std::string::npos || p.find('\\') != std::string::npos) return true;
  for (unsigned char c : p)
    if (c < 0x20 || c == 0x7f) return true;
  return false;
}

// "Bearer T" (the scheme case-insensitive, as RFC 7235 says); "" when it is not a bearer credential.
std::string bearer_token(const std::string& header) {
  static const std::string kScheme = "bearer ";
  if (header.size() <= kScheme.size()) return "";
  for (size_t i = 0; i < kScheme.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(header[i])) != kScheme[i]) return "";
  return header.substr(kScheme.size());
}

bool is_json_content_type(const std::string& ct) {
  // "application/json", optionally followed by parameters ("; charset=utf-8").
  static const std::string kJson = "application/json";
  if (ct.size() < kJson.size()) return false;
  for (size_t i = 0; i < kJson.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(ct[i])) != kJson[i]) return false;
  return ct.size() == kJson.size() || ct[kJson.size()] == ';' || ct[kJson.size()] == ' ';
}

}  // namespace

BindAddress parse_bind_address(const std::string& text) {
  BindAddress b;
  const size_t colon = text.rfind(':');
  if (colon == std::string::npos || colon == 0)
    throw std::invalid_argument("--serve " + text + ": expected HOST:PORT, e.g. 127.0.0.1:8080");
  const long port = parse_decimal(text.substr(colon + 1), 65535);
  if (port < 0) throw std::invalid_argument("--serve " + text + ": the port must be a number from 0 to 65535");
  b.port = static_cast<int>(port);
  std::string host = text.substr(0, colon);
  long first = -1;
  if (host.front() == '[') {
    if (host.size() < 3 || host.back() != ']' || !looks_ipv6(host.substr(1, host.size() - 2)))
      throw std::invalid_argument("--serve " + text + ": a bracketed host must be an IPv6 address, e.g. [::1]:8080");
    b.host = host.substr(1, host.size() - 2);
    b.loopback = b.host == "::1" || b.host == "0:0:0:0:0:0:0:1";
  } else if (host == "localhost") {
    b.host = "127.0.0.1";  // not the name: it may resolve to ::1 only, and the page would be on another address
    b.loopback = true;
  } else if (is_ipv4(host, first)) {
    b.host = host;
    b.loopback = first == 127;
  } else {
    throw std::invalid_argument("--serve " + text + ": the host must be an IPv4 address, [IPv6] or localhost (not '" +
                                host + "')");
  }
  return b;
}

bool token_matches(const std::string& given, const std::string& expected) {
  // Every byte of `given` is compared (against expected cyclically), and the result is folded without branches.
  if (expected.empty()) return false;
  uint8_t diff = given.size() == expected.size() ? 0 : 1;
  for (size_t i = 0; i < given.size(); ++i)
    diff |= static_cast<uint8_t>(given[i] ^ expected[i % expected.size()]);
  return diff == 0;
}

const char* route_asset(Route r) {
  switch (r) {
    case Route::Page: return "index.html";
    case Route::Script: return "console.js";
    case Route::Style: return "console.css";
    default: return nullptr;
  }
}

Verdict check_request(const RequestView& r, const std::string& token) {
  if (r.header_count > kMaxRequestHeaders)
    return reject(431, "more than " + std::to_string(kMaxRequestHeaders) + " request headers");
  if (suspicious_path(r.path)) return reject(400, "bad path");
  // The token before the routes: without it, a client learns nothing, not even which paths exist.
  if (!token.empty()) {
    const bool header_ok = token_matches(bearer_token(r.authorization), token);
    const bool query_ok = r.has_query_token && token_matches(r.query_token, token);
    if (!header_ok && !query_ok) return reject(401, "missing or wrong token (Authorization: Bearer T, or ?token=T)");
  }
  const RouteEntry* found = nullptr;
  bool other_method = false;
  for (const RouteEntry& e : kRoutes) {
    if (r.path != e.path) continue;
    if (r.method == e.method || (r.method == "HEAD" && std::string(e.method) == "GET"))  // HEAD: GET without a body
      found = &e;
    else
      other_method = true;
  }
  if (!found) return other_method ? reject(405, "method not allowed") : reject(404, "not found");
  if (found->route == Route::Ack && !is_json_content_type(r.content_type))
    return reject(415, "POST /api/ack takes Content-Type: application/json");
  return Verdict{200, found->route, ""};
}

std::string parse_ack_body(const std::string& body, std::string& alert_id) {
  const nlohmann::json j = nlohmann::json::parse(body, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return "the body is not JSON";
  if (!j.is_object()) return "the body is not a JSON object";
  const auto it = j.find("alert_id");
  if (it == j.end() || !it->is_string()) return "no string \"alert_id\"";
  const std::string id = it->get<std::string>();
  if (id.empty() || id.size() > 128) return "\"alert_id\" must have 1 to 128 characters";
  alert_id = id;
  return "";
}

}  // namespace aerolite::console
