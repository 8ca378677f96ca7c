// The operator console (aerolite-infer --serve): the request checks on plain values (address, token, routes, the
// acknowledgement's body), then a real server on 127.0.0.1 fed malformed and hostile requests, the token on every
// request, and a stalled and a slow MJPEG client that must neither block publish() nor the other clients.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include "aerolite/console.h"
#include "aerolite/console_request.h"

using namespace aerolite;
using namespace aerolite::console;

namespace {

RequestView get(const std::string& path) { return RequestView{"GET", path, "", false, "", ""}; }

// A TCP connection to 127.0.0.1:port (optionally with a small receive buffer, set before connect so the window is
// small from the start).
int connect_local(int port, int rcvbuf = 0) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw std::runtime_error("socket");
  if (rcvbuf > 0) ::setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    throw std::runtime_error("connect to 127.0.0.1:" + std::to_string(port));
  }
  return fd;
}

void send_all(int fd, const std::string& data) {
  size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::send(fd, data.data() + done, data.size() - done, MSG_NOSIGNAL);
    if (n <= 0) return;  // the server may close early on a bad request: that is an answer too
    done += static_cast<size_t>(n);
  }
}

// Everything the server sends until it closes, timeout_ms have passed or max bytes arrived.
std::string read_some(int fd, int timeout_ms = 3000, size_t max = 1 << 20) {
  std::string out;
  char buf[4096];
  const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - std::chrono::steady_clock::now());
    pollfd p{fd, POLLIN, 0};
    if (left.count() <= 0 || ::poll(&p, 1, static_cast<int>(left.count())) <= 0) break;
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) break;
    out.append(buf, static_cast<size_t>(n));
    if (out.size() >= max) break;
  }
  return out;
}

// Sends raw bytes on a fresh connection, returns the reply ("" when the server just closed).
std::string raw_request(int port, const std::string& bytes, bool half_close = true) {
  const int fd = connect_local(port);
  send_all(fd, bytes);
  if (half_close) ::shutdown(fd, SHUT_WR);
  std::string reply = read_some(fd);
  ::close(fd);
  return reply;
}

int status_of(const std::string& reply) {
  if (reply.rfind("HTTP/1.1 ", 0) != 0 || reply.size() < 12) return 0;
  return std::stoi(reply.substr(9, 3));
}

std::string http(int port, const std::string& method, const std::string& target, const std::string& headers = "",
                 const std::string& body = "") {
  std::string req = method + " " + target + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n" + headers;
  if (!body.empty() || method == "POST") req += "Content-Length: " + std::to_string(body.size()) + "\r\n";
  return raw_request(port, req + "\r\n" + body, false);
}

// A frame result with a crop of noise (noise keeps the JPEGs large, so a client's buffers fill quickly).
FrameResult noise_frame(int64_t index, int size, std::mt19937& rng) {
  FrameResult r;
  r.index = index;
  r.time_s = index * 0.1;
  r.input_size = size;
  r.crop = cv::Mat(size, size, CV_8UC3);
  for (int i = 0; i < size * size * 3; ++i) r.crop.data[i] = static_cast<uint8_t>(rng());
  r.decision.reason = "nothing recognised";
  return r;
}

ConsoleOptions local_options() {
  ConsoleOptions o;
  o.bind = "127.0.0.1:0";
  o.names = {"nest", "qrcode", "house"};
  o.source = "test";
  return o;
}

template <class Pred>
bool eventually(Pred p, double seconds) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < until) {
    if (p()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return p();
}

}  // namespace

TEST_CASE("parse_bind_address takes IPv4 IPv6 and localhost and marks loopback", "[console]") {
  BindAddress b = parse_bind_address("127.0.0.1:8080");
  CHECK(b.host == "127.0.0.1");
  CHECK(b.port == 8080);
  CHECK(b.loopback);
  CHECK(parse_bind_address("127.1.2.3:0").loopback);
  b = parse_bind_address("localhost:9000");
  CHECK(b.host == "127.0.0.1");
  CHECK(b.loopback);
  b = parse_bind_address("[::1]:8080");
  CHECK(b.host == "::1");
  CHECK(b.loopback);
  CHECK_FALSE(parse_bind_address("0.0.0.0:8080").loopback);
  CHECK_FALSE(parse_bind_address("192.168.1.20:80").loopback);
  CHECK_FALSE(parse_bind_address("[::]:8080").loopback);
  for (const char* bad : {"", "8080", ":8080", "127.0.0.1", "127.0.0.1:", "127.0.0.1:65536", "127.0.0.1:-1",
                          "127.0.0.1:08080", "256.0.0.1:80", "1.2.3:80", "example.com:80", "[::1:80", "[zz]:80",
                          "127.0.0.1:80 ", "[]:80"}) {
    INFO(bad);
    try {
      parse_bind_address(bad);
      FAIL("accepted");
    } catch (const std::invalid_argument& e) {
      CHECK(std::string(e.what()).rfind("--serve ", 0) == 0);
    }
  }
}

TEST_CASE("token_matches is exact", "[console]") {
  CHECK(token_matches("s3cret", "s3cret"));
  CHECK_FALSE(token_matches("s3creT", "s3cret"));
  CHECK_FALSE(token_matches("s3cre", "s3cret"));
  CHECK_FALSE(token_matches("s3crets3cret", "s3cret"));  // a repetition of the token is not the token
  CHECK_FALSE(token_matches("", "s3cret"));
  CHECK_FALSE(token_matches("", ""));  // an empty expected token never matches: "no token" is checked by the caller
}

TEST_CASE("check_request routes the fixed table and rejects the rest", "[console]") {
  CHECK(check_request(get("/"), "").route == Route::Page);
  CHECK(check_request(get("/console.js"), "").route == Route::Script);
  CHECK(check_request(get("/stream.mjpg"), "").route == Route::Stream);
  CHECK(check_request(get("/api/events"), "").route == Route::Events);
  CHECK(check_request(RequestView{"HEAD", "/", "", false, "", ""}, "").status == 200);
  CHECK(check_request(get("/index.html"), "").status == 404);  // only the table's paths, not file names
  CHECK(check_request(get("/api/ack"), "").status == 405);
  CHECK(check_request(RequestView{"POST", "/api/state", "", false, "", ""}, "").status == 405);
  // too many header lines: 431 before anything else, at the limit still served
  RequestView many = get("/");
  many.header_count = kMaxRequestHeaders + 1;
  const Verdict v431 = check_request(many, "");
  CHECK(v431.status == 431);
  CHECK(v431.error.find("request headers") != std::string::npos);
  many.header_count = kMaxRequestHeaders;
  CHECK(check_request(many, "").status == 200);
  for (const char* traversal : {"/../etc/passwd", "/..", "/web/../../x", "/a\\b", "/\x01", "relative", ""}) {
    INFO(traversal);
    CHECK(check_request(get(traversal), "").status == 400);
  }
  RequestView ack{"POST", "/api/ack", "", false, "", "application/json"};
  CHECK(check_request(ack, "").route == Route::Ack);
  ack.content_type = "application/json; charset=utf-8";
  CHECK(check_request(ack, "").status == 200);
  for (const char* ct : {"", "text/plain", "application/x-www-form-urlencoded", "multipart/form-data", "application/jsonp"}) {
    INFO(ct);
    ack.content_type = ct;
    CHECK(check_request(ack, "").status == 415);
  }
  for (Route r : {Route::Page, Route::Script, Route::Style}) CHECK(route_asset(r) != nullptr);
  CHECK(route_asset(Route::Ack) == nullptr);
}

TEST_CASE("check_request demands the token on every route when one is set", "[console]") {
  const std::string t = "tok-123";
  for (const char* path : {"/", "/console.js", "/stream.mjpg", "/frame.jpg", "/api/events", "/api/state", "/nowhere"}) {
    INFO(path);
    CHECK(check_request(get(path), t).status == 401);  // an unknown path too: no one learns what exists
    RequestView v = get(path);
    v.authorization = "Bearer tok-124";
    CHECK(check_request(v, t).status == 401);
    v.authorization = "Basic tok-123";
    CHECK(check_request(v, t).status == 401);
    v.authorization = "bearer tok-123";  // the scheme is case-insensitive
    CHECK(check_request(v, t).status == (std::string(path) == "/nowhere" ? 404 : 200));
    RequestView q = get(path);
    q.has_query_token = true;
    q.query_token = "tok-123";
    CHECK(check_request(q, t).status == (std::string(path) == "/nowhere" ? 404 : 200));
    q.query_token = "";
    CHECK(check_request(q, t).status == 401);
  }
  RequestView ack{"POST", "/api/ack", "Bearer tok-123", false, "", "text/plain"};
  CHECK(check_request(ack, t).status == 415);
  ack.authorization = "";
  CHECK(check_request(ack, t).status == 401);
}

TEST_CASE("parse_ack_body takes one alert_id", "[console]") {
  std::string id;
  CHECK(parse_ack_body(R"({"alert_id":"9f2c-17"})", id).empty());
  CHECK(id == "9f2c-17");
  CHECK(parse_ack_body(R"({"alert_id":"x","other":1})", id).empty());
  for (const std::string& bad : std::vector<std::string>{"", "{", "[]", "\"x\"", "{}", R"({"alert_id":17})", R"({"alert_id":""})",
                                R"({"alert_id":null})", "{\"alert_id\":\"" + std::string(129, 'a') + "\"}"}) {
    INFO(bad);
    std::string out = "untouched";
    CHECK_FALSE(parse_ack_body(bad, out).empty());
    CHECK(out == "untouched");
  }
}

TEST_CASE("ConsoleServer refuses a non-loopback address without a token", "[console]") {
  ConsoleOptions o = local_options();
  o.bind = "0.0.0.0:0";
  try {
    ConsoleServer s(o);
    FAIL("served 0.0.0.0 without a token");
  } catch (const std::invalid_argument& e) {
    CHECK(std::string(e.what()).find("--serve-token") != std::string::npos);
    CHECK(std::string(e.what()).find("0.0.0.0:0") != std::string::npos);
  }
  o.token = "tok";
  ConsoleServer s(o);
  CHECK(status_of(http(s.port(), "GET", "/api/state")) == 401);
  CHECK(status_of(http(s.port(), "GET", "/api/state", "Authorization: Bearer tok\r\n")) == 200);
  CHECK(status_of(http(s.port(), "GET", "/api/state?token=tok")) == 200);
  CHECK(status_of(http(s.port(), "GET", "/?token=nope")) == 401);
  // The page's own script and style links carry the token, as every request must.
  const std::string page = http(s.port(), "GET", "/?token=tok");
  CHECK(page.find("src=\"console.js?token=tok\"") != std::string::npos);
  CHECK(page.find("href=\"console.css?token=tok\"") != std::string::npos);
  CHECK(page.find("{{TOKEN_QUERY}}") == std::string::npos);
  CHECK(s.url().find("?token=tok") != std::string::npos);
}

TEST_CASE("ConsoleServer names an address it cannot bind", "[console]") {
  ConsoleServer first(local_options());
  ConsoleOptions o = local_options();
  o.bind = "127.0.0.1:" + std::to_string(first.port());
  try {
    ConsoleServer second(o);
    FAIL("bound a port in use");
  } catch (const std::runtime_error& e) {
    CHECK(std::string(e.what()).find("--serve " + o.bind) != std::string::npos);
  }
}

TEST_CASE("ConsoleServer serves the embedded page and survives malformed requests", "[console]") {
  ConsoleOptions o = local_options();
  o.io_timeout_s = 1;
  ConsoleServer s(o);
  const int port = s.port();
  const std::string page = http(port, "GET", "/");
  REQUIRE(status_of(page) == 200);
  CHECK(page.find("I have control") != std::string::npos);
  CHECK(page.find("src=\"console.js\"") != std::string::npos);  // no token: plain links
  CHECK(page.find("Content-Security-Policy") != std::string::npos);
  CHECK(status_of(http(port, "GET", "/console.js")) == 200);
  CHECK(status_of(http(port, "GET", "/console.css")) == 200);
  CHECK(status_of(http(port, "GET", "/%2e%2e/%2e%2e/etc/passwd")) == 400);  // decoded before the check
  CHECK(status_of(http(port, "GET", "/..%2f..%2fetc%2fpasswd")) == 400);
  CHECK(status_of(http(port, "GET", "/api/state")) == 200);
  CHECK(status_of(http(port, "GET", "/frame.jpg")) == 503);  // no frame yet
  // Request bodies beyond the limit, bad acknowledgements.
  CHECK(status_of(http(port, "POST", "/api/ack", "Content-Type: application/json\r\n", std::string(o.max_body + 1, 'x'))) == 413);
  const std::string claimed = raw_request(port, "POST /api/ack HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                                              "Content-Length: 99999999999\r\n\r\n");
  CHECK((claimed.empty() || status_of(claimed) == 413));  // refused (or closed) without reading 100 GB
  CHECK(status_of(http(port, "POST", "/api/ack", "Content-Type: application/json\r\n", "{not json")) == 400);
  CHECK(status_of(http(port, "POST", "/api/ack", "Content-Type: application/json\r\n", R"({"alert_id":"nope"})")) == 404);
  // Garbage, truncated and oversized requests: answered with an error or closed, never a crash or a hang.
  const std::string huge_header = "GET / HTTP/1.1\r\nHost: x\r\nX-Big: " + std::string(70000, 'a') + "\r\n\r\n";
  const std::string huge_uri = "GET /" + std::string(70000, 'a') + " HTTP/1.1\r\nHost: x\r\n\r\n";
  // 5000 header lines (no Host): 431 from the header limit, whether or not the server read them all
  // in time (before the limit it answered 200 when it did, under load)
  const std::string many_headers = [] {
    std::string r = "GET / HTTP/1.1\r\n";
    for (int i = 0; i < 5000; ++i) r += "X-" + std::to_string(i) + ": y\r\n";
    return r + "\r\n";
  }();
  for (const std::string& bad :
       {std::string("\x00\x01\x02\xff\r\n\r\n", 8), std::string("GET"), std::string("GET / HTTP/1.1\r\n"),
        std::string("GET / HTTP/9.9\r\nHost: x\r\n\r\n"), std::string("BREW /pot HTTP/1.1\r\n\r\n"),
        std::string("POST /api/ack HTTP/1.1\r\nContent-Type: application/json\r\nContent-Length: 50\r\n\r\n{\"al"),
        std::string("POST /api/ack HTTP/1.1\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n"),
        std::string("POST /api/ack HTTP/1.1\r\nContent-Type: application/json\r\nContent-Length: -5\r\n\r\n"),
        std::string("GET /\r\n\r\n"), huge_header, huge_uri, many_headers}) {
    INFO(bad.substr(0, 60));
    const std::string reply = raw_request(port, bad);
    INFO("reply (" << reply.size() << " bytes): " << reply.substr(0, 120));  // what came back, if it fails
    CHECK((reply.empty() || status_of(reply) >= 400));
    CHECK(status_of(http(port, "GET", "/api/state")) == 200);  // still serving
  }
  std::mt19937 rng(7);
  for (int i = 0; i < 50; ++i) {
    std::string junk(static_cast<size_t>(rng() % 3000), '\0');
    for (char& c : junk) c = static_cast<char>(rng());
    raw_request(port, junk);
  }
  // A client that opens a connection and sends nothing holds a thread for io_timeout_s at most.
  const int idle = connect_local(port);
  CHECK(read_some(idle, 3000).empty());
  ::close(idle);
  CHECK(status_of(http(port, "GET", "/api/state")) == 200);
  CHECK(s.stats().rejected > 0);
}

TEST_CASE("ConsoleServer caps the streams and acknowledges an alert once", "[console]") {
  ConsoleOptions o = local_options();
  o.max_streams = 2;
  ConsoleServer s(o);
  std::atomic<int> acks{0};
  s.set_ack_handler([&](const std::string& id, const std::string& alert, const std::string& remote) {
    ++acks;
    CHECK(nlohmann::json::parse(alert).at("frame") == 3);
    CHECK(remote == "127.0.0.1");
    return AckResult{"ack-" + id, R"({"type":"ack"})"};
  });
  s.set_sinks({"mqtt"});
  const std::string id = s.add_alert("run-1", R"({"type":"deviation_alert","frame":3,"reason":"r"})");
  CHECK(id == "run-1");
  CHECK(s.add_alert("", R"({"type":"alert_cleared","frame":9})").rfind("local-", 0) == 0);
  const int a = connect_local(s.port()), b = connect_local(s.port());
  send_all(a, "GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n");
  send_all(b, "GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n");
  const std::string first = read_some(a, 1500);
  CHECK(first.find("event: alerts") != std::string::npos);
  CHECK(first.find("\"mqtt\":\"pending\"") != std::string::npos);
  REQUIRE(eventually([&] { return s.stats().streams == 2; }, 5));
  CHECK(status_of(http(s.port(), "GET", "/api/events")) == 503);
  const std::string json_ct = "Content-Type: application/json\r\n";
  const std::string ok = http(s.port(), "POST", "/api/ack", json_ct, R"({"alert_id":"run-1"})");
  CHECK(status_of(ok) == 200);
  CHECK(ok.find("\"ack_id\":\"ack-run-1\"") != std::string::npos);
  CHECK(status_of(http(s.port(), "POST", "/api/ack", json_ct, R"({"alert_id":"run-1"})")) == 409);
  CHECK(status_of(http(s.port(), "POST", "/api/ack", json_ct, "{\"alert_id\":\"" + std::string("local-1") + "\"}")) == 409);
  CHECK(acks == 1);
  s.delivery("ack-run-1", "mqtt", true, "");
  const std::string pushed = read_some(a, 1500);
  CHECK(pushed.find("\"acked\":true") != std::string::npos);
  CHECK(pushed.find("\"ack_delivery\":{\"mqtt\":\"delivered\"}") != std::string::npos);
  ::close(a);
  ::close(b);
  CHECK(eventually([&] { return s.stats().streams == 0; }, 5));
}

TEST_CASE("A stalled MJPEG client neither blocks publish nor the other clients", "[console]") {
  ConsoleOptions o = local_options();
  o.io_timeout_s = 2;
  ConsoleServer s(o);
  std::mt19937 rng(1);
  s.publish(noise_frame(0, 320, rng), 1, 0);
  // The stalled client: a tiny receive window, asks for the stream and never reads.
  const int stalled = connect_local(s.port(), 2048);
  send_all(stalled, "GET /stream.mjpg HTTP/1.1\r\nHost: x\r\n\r\n");
  // The watching client: reads its stream in the background.
  const int good = connect_local(s.port());
  send_all(good, "GET /stream.mjpg HTTP/1.1\r\nHost: x\r\n\r\n");
  std::atomic<bool> done{false};
  std::atomic<size_t> good_bytes{0};
  std::thread reader([&] {
    char buf[65536];
    while (!done) {
      pollfd p{good, POLLIN, 0};
      if (::poll(&p, 1, 100) > 0) {
        const ssize_t n = ::recv(good, buf, sizeof buf, 0);
        if (n <= 0) break;
        good_bytes += static_cast<size_t>(n);
      }
    }
  });
  REQUIRE(eventually([&] { return s.stats().streams == 2; }, 5));
  // Publish for longer than the write timeout: the stalled client's buffers fill within a few frames.
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(4);
  int64_t published = 1;
  while (std::chrono::steady_clock::now() < until) {
    s.publish(noise_frame(published, 320, rng), published + 1, 0);
    ++published;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  const ConsoleServer::Stats st = s.stats();
  CHECK(st.published == published);
  CHECK(st.encoded > 10);
  const size_t sent_to_good = good_bytes;
  CHECK(sent_to_good > 10 * 20000);  // the watching client got frames all along (noise JPEGs: > 20 kB each)
  // The stalled client is dropped once nothing moved for io_timeout_s; the watching one stays.
  CHECK(eventually([&] { return s.stats().streams == 1; }, 6));
  done = true;
  reader.join();
  ::close(stalled);
  ::close(good);
}

TEST_CASE("A slow MJPEG client gets the newest frame and skips the others", "[console]") {
  ConsoleServer s(local_options());
  std::mt19937 rng(2);
  s.publish(noise_frame(0, 320, rng), 1, 0);
  const int slow = connect_local(s.port(), 4096);
  send_all(slow, "GET /stream.mjpg HTTP/1.1\r\nHost: x\r\n\r\n");
  REQUIRE(eventually([&] { return s.stats().streams == 1; }, 5));
  std::atomic<bool> done{false};
  std::thread reader([&] {  // 4 kB every 20 ms: far less than the frames need
    char buf[4096];
    while (!done) {
      if (::recv(slow, buf, sizeof buf, MSG_DONTWAIT) == 0) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  });
  for (int64_t i = 1; i < 150; ++i) {
    s.publish(noise_frame(i, 320, rng), i + 1, 0);
    std::this_thread::sleep_for(std::chrono::milliseconds(15));
  }
  CHECK(eventually([&] { return s.stats().skipped > 0; }, 5));
  CHECK(s.stats().sent < 150);
  done = true;
  reader.join();
  ::close(slow);
}

TEST_CASE("ConsoleServer serves the state the timeline and the newest frame", "[console]") {
  ConsoleServer s(local_options());
  std::mt19937 rng(3);
  for (int64_t i = 0; i < 3; ++i) {
    FrameResult r = noise_frame(10 + i, 64, rng);
    r.alert = i == 2;
    r.alert_active = i == 2;
    r.latency_ms = 10.0 * (i + 1);
    s.publish(r, 20 + i, 5, 3);
  }
  auto body = [](const std::string& reply) { return reply.substr(reply.find("\r\n\r\n") + 4); };
  const nlohmann::json st = nlohmann::json::parse(body(http(s.port(), "GET", "/api/state")));
  CHECK(st.at("frame") == 12);
  CHECK(st.at("state") == "deviating");  // the default decision: nothing recognised
  CHECK(st.at("processed") == 3);
  CHECK(st.at("captured") == 22);
  CHECK(st.at("dropped") == 5);
  CHECK(st.at("stage") == "P3 approaching the nest");
  CHECK(st.at("latency_mean_ms").get<double>() == Approx(20.0));
  const nlohmann::json tl = nlohmann::json::parse(body(http(s.port(), "GET", "/api/timeline?since=1")));
  CHECK(tl.at("from") == 1);
  CHECK(tl.at("next") == 3);
  REQUIRE(tl.at("entries").size() == 2);
  CHECK(tl.at("entries")[0][0] == 11);
  CHECK(tl.at("entries")[1][4] == true);  // the alert fired on the last frame
  CHECK(nlohmann::json::parse(body(http(s.port(), "GET", "/api/timeline?since=abc"))).at("from") == 0);
  const std::string jpg = http(s.port(), "GET", "/frame.jpg");
  REQUIRE(status_of(jpg) == 200);
  CHECK(body(jpg).substr(0, 2) == "\xff\xd8");  // a JPEG
  CHECK(s.stats().encoded >= 1);
}
