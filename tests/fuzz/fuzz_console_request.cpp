// libFuzzer harness: the operator console's request handling without sockets (aerolite/console_request.h): the
// --serve address, the routing and token check of a request, the acknowledgement's body.
// Input: six fields separated by '\n': method, path, Authorization, ?token= value (absent when the field is "-"),
// Content-Type, then the body (the rest, newlines included); the address parser takes the path field.
// Contract: nothing throws but parse_bind_address's std::invalid_argument; a request is served (200) only with the
// token, on a path without ".."; an accepted acknowledgement names 1..128 characters.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string>

#include "aerolite/console_request.h"

using namespace aerolite::console;

namespace {

std::string next_field(const std::string& in, size_t& pos) {
  if (pos >= in.size()) return "";
  const size_t nl = in.find('\n', pos);
  const size_t end = nl == std::string::npos ? in.size() : nl;
  std::string f = in.substr(pos, end - pos);
  pos = end + 1;
  return f;
}

void check_verdict(const RequestView& r, const std::string& token) {
  const Verdict v = check_request(r, token);
  switch (v.status) {
    case 200: case 400: case 401: case 404: case 405: case 415: break;
    default: std::abort();
  }
  if (v.status != 200) return;
  if (r.path.find("..") != std::string::npos || r.path.empty() || r.path[0] != '/') std::abort();
  if (!token.empty()) {
    const bool header = r.authorization.size() == 7 + token.size() && r.authorization.substr(7) == token;
    const bool query = r.has_query_token && r.query_token == token;
    if (!header && !query) std::abort();  // served without the token
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string in(reinterpret_cast<const char*>(data), size);
  size_t pos = 0;
  RequestView r;
  r.method = next_field(in, pos);
  r.path = next_field(in, pos);
  r.authorization = next_field(in, pos);
  const std::string q = next_field(in, pos);
  r.has_query_token = q != "-";
  r.query_token = r.has_query_token ? q : "";
  r.content_type = next_field(in, pos);
  const std::string body = pos < in.size() ? in.substr(pos) : "";
  check_verdict(r, "");
  check_verdict(r, "s3cret-token");
  check_verdict(r, r.query_token);  // a token the input chose
  std::string id;
  if (parse_ack_body(body, id).empty() && (id.empty() || id.size() > 128)) std::abort();
  try {
    const BindAddress b = parse_bind_address(r.path);
    if (b.port < 0 || b.port > 65535 || b.host.empty()) std::abort();
  } catch (const std::invalid_argument&) {
  }
  if (token_matches(r.authorization, r.query_token) != (!r.query_token.empty() && r.authorization == r.query_token))
    std::abort();
  return 0;
}
