// The operator console's request checks, apart from the server so that they can be unit tested and fuzzed on plain
// values (tests/test_console.cpp, tests/fuzz/fuzz_console_request.cpp): the --serve address, the token, the route of
// a request and the body of an acknowledgement. Standard library (and nlohmann-json inside) only: no sockets, no
// HTTP library. docs/WARNING.md, "Operator console".
#pragma once
#include <string>

namespace aerolite::console {

// "HOST:PORT" as --serve takes it: an IPv4 address or "localhost", or an IPv6 address in brackets ("[::1]:8080").
// Port 0 picks a free port. Throws std::invalid_argument naming --serve and the bad part.
struct BindAddress {
  std::string host;  // without brackets, as the socket layer takes it
  int port = 0;
  bool loopback = false;  // 127.0.0.0/8, ::1 or localhost: reachable from this machine only
};
BindAddress parse_bind_address(const std::string& text);

// True iff given == expected, in time that depends on their lengths only (not on where they first differ), so the
// token cannot be guessed byte by byte from response times.
bool token_matches(const std::string& given, const std::string& expected);

// What a request asks for. Every path the server answers is in one fixed table: there is no file system behind it,
// so no path can reach outside it.
enum class Route {
  Page,      // GET /            index.html
  Script,    // GET /console.js
  Style,     // GET /console.css
  Stream,    // GET /stream.mjpg  the annotated view, MJPEG (multipart/x-mixed-replace)
  Frame,     // GET /frame.jpg    the newest annotated frame, one JPEG
  Events,    // GET /api/events   Server-Sent Events: "state" and "alerts"
  State,     // GET /api/state    the newest state, JSON
  Timeline,  // GET /api/timeline?since=N  the landing's decisions from entry N on, JSON
  Alerts,    // GET /api/alerts   the alert log, JSON
  Ack,       // POST /api/ack     {"alert_id":"..."}: "I have control"
};
const char* route_asset(Route r);  // the embedded file of Page / Script / Style, else nullptr

// The parts of a request the checks look at (header values as received; query values URL-decoded).
struct RequestView {
  std::string method;         // "GET", "POST", ...
  std::string path;           // URL-decoded, without the query
  std::string authorization;  // the Authorization header ("" if absent)
  bool has_query_token = false;
  std::string query_token;    // ?token=
  std::string content_type;   // the Content-Type header ("" if absent)
  size_t header_count = 0;    // how many header lines the request had
};

// More header lines than this: 431 (a browser sends about 20; thousands are an attack, and without
// this the answer to one depended on how fast the server read them).
constexpr size_t kMaxRequestHeaders = 100;

struct Verdict {
  int status = 200;  // 200: serve `route`; else the HTTP status to answer with
  Route route = Route::Page;
  std::string error;  // why, for the response body (never repeats the token)
};

// Routing and access, in this order: a path with "..", a backslash or a control character is 400; with a token set,
// a request without "Authorization: Bearer TOKEN" or "?token=TOKEN" matching it 401; an unknown path 404; a known
// path with another method 405 (HEAD is taken where GET is); a POST /api/ack whose Content-Type is not
// application/json 415 (a cross-site form cannot send that without the browser asking first, which the console never
// allows). token "": no token check.
Verdict check_request(const RequestView& r, const std::string& token);

// The body of POST /api/ack: a JSON object with a non-empty string "alert_id" of at most 128 characters (other keys
// are ignored). Returns "" and sets alert_id, or returns why it is not one.
std::string parse_ack_body(const std::string& body, std::string& alert_id);

}  // namespace aerolite::console
