// Alert delivery (docs/ALERTS.md): the dispatcher's non-blocking post, backoff, per-sink order, write-ahead journal
// (including real crashes: a forked child killed with SIGKILL) and stats with a scripted fake sink; parse_mqtt_url;
// the webhook and MQTT sinks against local sockets only (127.0.0.1). The real receiver and broker are exercised by
// tests/alerts/check_alerts_integration.sh.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <catch2/catch.hpp>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <regex>
#include <thread>

#include "aerolite/alerts.h"

using namespace aerolite;
using Catch::Matchers::Contains;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

namespace {

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

bool wait_for(const std::function<bool()>& done, double timeout_s) {
  const auto t0 = Clock::now();
  while (!done()) {
    if (seconds_since(t0) > timeout_s) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return true;
}

std::string alert(int id) { return "{\"id\":" + std::to_string(id) + "}"; }

int alert_id(const std::string& json) { return nlohmann::json::parse(json).at("id").get<int>(); }

// What a FakeSink did, shared with the test because the dispatcher owns the sink.
struct FakeScript {
  int fail_first = 0;      // the first K attempts fail (across all alerts)
  int succeed_first = -1;  // >= 0: only the first K attempts can succeed, every later one fails
  double block_s = 0;      // every attempt takes this long
  struct Attempt {
    Clock::time_point at;
    std::string json;
    bool ok;
  };
  std::atomic<int> started{0};  // attempts begun, including one still blocking
  std::mutex m;
  std::vector<Attempt> attempts;  // attempts finished

  size_t count() {
    std::lock_guard<std::mutex> lock(m);
    return attempts.size();
  }
  std::vector<int> delivered_ids() {
    std::lock_guard<std::mutex> lock(m);
    std::vector<int> ids;
    for (const auto& a : attempts)
      if (a.ok) ids.push_back(alert_id(a.json));
    return ids;
  }
};

class FakeSink : public AlertSink {
 public:
  FakeSink(std::string name, std::shared_ptr<FakeScript> script) : name_(std::move(name)), script_(std::move(script)) {}
  std::string name() const override { return name_; }
  bool deliver(const std::string& json, std::string& error) override {
    const auto at = Clock::now();
    ++script_->started;
    if (script_->block_s > 0) std::this_thread::sleep_for(std::chrono::duration<double>(script_->block_s));
    std::lock_guard<std::mutex> lock(script_->m);
    const int n = static_cast<int>(script_->attempts.size());
    const bool ok = n >= script_->fail_first && (script_->succeed_first < 0 || n < script_->succeed_first);
    script_->attempts.push_back({at, json, ok});
    if (!ok) error = "scripted failure";
    return ok;
  }

 private:
  std::string name_;
  std::shared_ptr<FakeScript> script_;
};

std::shared_ptr<FakeScript> script(int fail_first = 0, double block_s = 0) {
  auto s = std::make_shared<FakeScript>();
  s->fail_first = fail_first;
  s->block_s = block_s;
  return s;
}

std::unique_ptr<AlertSink> fake(const std::string& name, std::shared_ptr<FakeScript> s) {
  return std::make_unique<FakeSink>(name, std::move(s));
}

struct LogCapture {
  std::shared_ptr<std::mutex> m = std::make_shared<std::mutex>();
  std::shared_ptr<std::vector<std::string>> lines = std::make_shared<std::vector<std::string>>();
  std::function<void(const std::string&)> fn() {
    return [m = m, lines = lines](const std::string& line) {
      std::lock_guard<std::mutex> lock(*m);
      lines->push_back(line);
    };
  }
  bool contains(const std::string& text) const {
    std::lock_guard<std::mutex> lock(*m);
    for (const auto& l : *lines)
      if (l.find(text) != std::string::npos) return true;
    return false;
  }
  std::string all() const {
    std::lock_guard<std::mutex> lock(*m);
    std::string s;
    for (const auto& l : *lines) s += l + "\n";
    return s;
  }
};

struct TempDir {
  fs::path path;
  TempDir() {
    std::string tmpl = (fs::temp_directory_path() / "aerolite-alerts-XXXXXX").string();
    REQUIRE(::mkdtemp(tmpl.data()) != nullptr);
    path = tmpl;
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
};

std::vector<std::string> read_lines(const fs::path& p) {
  std::ifstream in(p);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  return lines;
}

// (sink, id) of every alert the journal still holds for delivery, in file order: its alert records without a
// "delivered" record of the same sink and alert_id. Every line must be valid JSON.
std::vector<std::pair<std::string, int>> spool_contents(const fs::path& p) {
  struct Record {
    std::string sink, alert_id;
    int id;
    bool delivered;
  };
  std::vector<Record> records;
  for (const auto& l : read_lines(p)) {
    const auto j = nlohmann::json::parse(l);
    const std::string sink = j.at("sink").get<std::string>();
    if (j.contains("delivered")) {
      for (auto& r : records)
        if (r.sink == sink && r.alert_id == j.at("delivered").get<std::string>()) r.delivered = true;
      continue;
    }
    records.push_back({sink, j.at("alert_id").get<std::string>(), j.at("alert").at("id").get<int>(), false});
  }
  std::vector<std::pair<std::string, int>> out;
  for (const auto& r : records)
    if (!r.delivered) out.emplace_back(r.sink, r.id);
  return out;
}

// The alert ids the journal still holds for one sink, in order.
std::vector<int> spooled_ids(const fs::path& p, const std::string& sink) {
  std::vector<int> ids;
  for (const auto& [s, id] : spool_contents(p))
    if (s == sink) ids.push_back(id);
  return ids;
}

std::vector<int> range(int from, int to) {  // from .. to-1
  std::vector<int> v;
  for (int i = from; i < to; ++i) v.push_back(i);
  return v;
}

// A crash: SIGKILL cannot be caught, so no destructor, no shutdown() and no atexit handler runs.
[[noreturn]] void crash() {
  ::raise(SIGKILL);
  ::_exit(98);
}

// Runs body in a forked child, which must end by calling crash(); body returns a non-zero code to report a problem
// before that. Returns "" when the child died of SIGKILL, else what went wrong. Call it while no dispatcher (no
// thread) exists in this process, so the child starts from a clean state.
std::string in_crashing_child(const std::function<int()>& body) {
  std::fflush(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0) return std::string("fork: ") + std::strerror(errno);
  if (pid == 0) {
    int rc;
    try {
      rc = body();
    } catch (...) {
      rc = 99;
    }
    ::_exit(rc == 0 ? 97 : rc);  // 97: body returned without crashing
  }
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0)
    if (errno != EINTR) return std::string("waitpid: ") + std::strerror(errno);
  if (WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) return "";
  if (WIFEXITED(status)) return "the child exited with code " + std::to_string(WEXITSTATUS(status));
  return "the child ended with wait status " + std::to_string(status);
}

constexpr int kNever = 1 << 30;  // fail_first for a sink that never succeeds

// A listening TCP socket on 127.0.0.1 with a kernel-chosen port. Connections complete (the kernel accepts them into
// the backlog) but nobody answers unless the test does.
struct Listener {
  int fd = -1;
  int port = 0;
  Listener() {
    fd = ::socket(AF_INET, SOCK_STREAM, 0);
    REQUIRE(fd >= 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    REQUIRE(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0);
    REQUIRE(::listen(fd, 8) == 0);
    socklen_t len = sizeof addr;
    REQUIRE(::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) == 0);
    port = ntohs(addr.sin_port);
  }
  ~Listener() { close(); }
  void close() {
    if (fd >= 0) ::close(fd);
    fd = -1;
  }
};

int unused_port() {
  Listener l;
  return l.port;  // closed on return: nothing listens there any more
}

// Answers one HTTP request per connection with the next status of the list, then closes the connection.
class TinyHttpServer {
 public:
  struct Request {
    std::string head, body;
  };
  explicit TinyHttpServer(std::vector<int> statuses) : statuses_(std::move(statuses)) {
    thread_ = std::thread([this] { serve(); });
  }
  ~TinyHttpServer() { thread_.join(); }
  int port() const { return listener_.port; }
  std::vector<Request> requests() {
    std::lock_guard<std::mutex> lock(m_);
    return requests_;
  }

 private:
  void serve() {
    for (int status : statuses_) {
      pollfd p{listener_.fd, POLLIN, 0};
      if (::poll(&p, 1, 5000) != 1) return;  // the test gave up; do not hang its destructor
      const int c = ::accept(listener_.fd, nullptr, nullptr);
      if (c < 0) return;
      {
        // Recorded before answering: once the client has its answer, the test may look.
        std::lock_guard<std::mutex> lock(m_);
        requests_.push_back(read_request(c));
      }
      const std::string body = status == 200 ? "ok" : "scripted error";
      const std::string resp = "HTTP/1.1 " + std::to_string(status) + " X\r\nContent-Length: " +
                               std::to_string(body.size()) + "\r\nConnection: close\r\n\r\n" + body;
      (void)!::write(c, resp.data(), resp.size());
      ::close(c);
    }
  }
  static Request read_request(int c) {
    std::string data;
    char buf[4096];
    size_t head_end = std::string::npos, need = 0;
    for (;;) {
      const ssize_t n = ::read(c, buf, sizeof buf);
      if (n <= 0) break;
      data.append(buf, static_cast<size_t>(n));
      if (head_end == std::string::npos && (head_end = data.find("\r\n\r\n")) != std::string::npos) {
        const auto cl = data.find("Content-Length: ");
        need = head_end + 4 + (cl < head_end ? std::stoul(data.substr(cl + 16)) : 0);
      }
      if (head_end != std::string::npos && data.size() >= need) break;
    }
    if (head_end == std::string::npos) return {data, ""};
    return {data.substr(0, head_end), data.substr(head_end + 4)};
  }

  Listener listener_;
  std::vector<int> statuses_;
  std::mutex m_;
  std::vector<Request> requests_;
  std::thread thread_;
};

RetryPolicy fast_retry() { return {0.01, 2.0, 0.05}; }

}  // namespace

// ---------------------------------------------------------------------------------------------------- dispatcher

TEST_CASE("alerts: post returns at once while the sink blocks", "[alerts]") {
  auto s = script(0, 1.0);
  LogCapture log;
  AlertDispatcher d(fast_retry(), "", log.fn());
  d.add_sink(fake("slow", s));
  const auto t0 = Clock::now();
  for (int i = 0; i < 3; ++i) d.post(alert(i));
  const double post_s = seconds_since(t0);
  CHECK(post_s < 0.05);  // a synchronous post would take 3 s here
  CHECK(d.stats("slow").posted == 3);
  REQUIRE(wait_for([&] { return s->started == 1; }, 1));
  // The attempt in progress finishes; the two behind it are dropped because there is no spool.
  d.shutdown(0);
  const auto st = d.stats("slow");
  CHECK(st.delivered == 1);
  CHECK(st.pending == 2);
  CHECK(st.spooled == 0);
  CHECK(log.contains("slow: dropped 2 undelivered alerts (no spool file configured)"));
}

TEST_CASE("alerts: sink_names lists only the sinks added, and stats accepts exactly those", "[alerts]") {
  // aerolite-infer --mqtt alone asked for stats("webhook") and exited 1; it now asks sink_names().
  AlertDispatcher d(fast_retry(), "");
  CHECK(d.sink_names().empty());
  d.add_sink(fake("mqtt", script()));
  CHECK(d.sink_names() == std::vector<std::string>{"mqtt"});
  d.post(alert(1));
  d.add_sink(fake("webhook", script()));
  CHECK(d.sink_names() == std::vector<std::string>{"mqtt", "webhook"});
  d.shutdown(1);
  for (const auto& n : d.sink_names()) CHECK_NOTHROW(d.stats(n));
  CHECK(d.stats("mqtt").posted == 1);
  CHECK_THROWS_AS(d.stats("nope"), std::invalid_argument);
}

TEST_CASE("alerts: a slow sink does not delay another sink", "[alerts]") {
  auto slow = script(0, 1.0), quick = script();
  AlertDispatcher d(fast_retry(), "", [](const std::string&) {});
  d.add_sink(fake("slow", slow));
  d.add_sink(fake("quick", quick));
  const auto t0 = Clock::now();
  for (int i = 0; i < 3; ++i) d.post(alert(i));
  REQUIRE(wait_for([&] { return d.stats("quick").delivered == 3; }, 5));
  CHECK(seconds_since(t0) < 0.5);  // behind the slow sink it would take 3 s
  CHECK(d.stats("slow").delivered == 0);
  CHECK(quick->delivered_ids() == std::vector<int>{0, 1, 2});
  d.shutdown(0);
}

TEST_CASE("alerts: retries follow the exponential backoff up to max_s", "[alerts]") {
  auto s = script(6);
  LogCapture log;
  AlertDispatcher d({0.02, 2.0, 0.05}, "", log.fn());
  d.add_sink(fake("x", s));
  d.post(alert(7));
  d.shutdown(10);  // returns as soon as the alert is delivered
  std::vector<FakeScript::Attempt> a;
  {
    std::lock_guard<std::mutex> lock(s->m);
    a = s->attempts;
  }
  REQUIRE(a.size() == 7);
  const std::vector<double> expected = {0.02, 0.04, 0.05, 0.05, 0.05, 0.05};
  for (size_t i = 1; i < a.size(); ++i) {
    const double gap = std::chrono::duration<double>(a[i].at - a[i - 1].at).count();
    INFO("gap before attempt " << i + 1 << " = " << gap << " s");
    CHECK(gap >= expected[i - 1] - 0.001);
    if (i == a.size() - 1) CHECK(gap < 0.3);  // uncapped it would be 0.64 s
  }
  CHECK(a.back().ok);
  const auto st = d.stats("x");
  CHECK(st.failed_attempts == 6);
  CHECK(st.delivered == 1);
  CHECK(st.pending == 0);
  CHECK(log.contains("x: attempt 1 failed: scripted failure (1 alerts queued); retry in 0.02 s"));
  CHECK(log.contains("x: attempt 6 failed"));
  CHECK(log.contains("x: delivered after 7 attempts"));
}

TEST_CASE("alerts: an alert that fails blocks the ones behind it so order is kept", "[alerts]") {
  auto s = script(3);
  AlertDispatcher d(fast_retry(), "", [](const std::string&) {});
  d.add_sink(fake("x", s));
  for (int i = 0; i < 10; ++i) d.post(alert(i));
  d.shutdown(10);
  std::vector<int> attempted;
  {
    std::lock_guard<std::mutex> lock(s->m);
    for (const auto& a : s->attempts) attempted.push_back(alert_id(a.json));
  }
  CHECK(attempted == std::vector<int>{0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9});
  CHECK(s->delivered_ids() == std::vector<int>{0, 1, 2, 3, 4, 5, 6, 7, 8, 9});
}

TEST_CASE("alerts: shutdown interrupts a backoff sleep at once", "[alerts]") {
  TempDir dir;
  auto s = script(1000);
  AlertDispatcher d({30, 2, 60}, (dir.path / "spool.jsonl").string(), [](const std::string&) {});
  d.add_sink(fake("x", s));
  d.post(alert(1));
  REQUIRE(wait_for([&] { return d.stats("x").failed_attempts == 1; }, 2));
  const auto t0 = Clock::now();
  d.shutdown(0);
  CHECK(seconds_since(t0) < 1.0);  // the worker was 30 s into its backoff
  CHECK(d.stats("x").spooled == 1);
}

TEST_CASE("alerts: undelivered alerts are spooled and re-delivered by the next dispatcher", "[alerts]") {
  TempDir dir;
  const fs::path spool = dir.path / "spool.jsonl";
  LogCapture log;
  {
    AlertDispatcher d(fast_retry(), spool.string(), log.fn());
    d.add_sink(fake("a", script(kNever)));
    d.add_sink(fake("b", script(kNever)));
    for (int i = 0; i < 3; ++i) d.post(alert(i));
    d.shutdown(0.05);
    for (const char* name : {"a", "b"}) {
      const auto st = d.stats(name);
      CHECK(st.posted == 3);
      CHECK(st.delivered == 0);
      CHECK(st.spooled == 3);
      CHECK(st.pending == 0);
    }
  }
  using Entries = std::vector<std::pair<std::string, int>>;
  // Compacted by the shutdown: per sink, in order.
  REQUIRE(spool_contents(spool) == Entries{{"a", 0}, {"a", 1}, {"a", 2}, {"b", 0}, {"b", 1}, {"b", 2}});
  const std::regex first(R"(\{"sink":"a","alert_id":"[0-9a-f]{16}-1","alert":\{"id":0\}\})");
  CHECK(std::regex_match(read_lines(spool)[0], first));
  CHECK(log.contains("a: spooled 3 undelivered alerts to " + spool.string()));

  // A dispatcher with only sink "a", which still fails: a's alerts are re-queued but stay in the journal until they
  // are delivered, and b's stay too.
  {
    AlertDispatcher d(fast_retry(), spool.string(), log.fn());
    d.add_sink(fake("a", script(kNever)));
    REQUIRE(wait_for([&] { return d.stats("a").failed_attempts >= 1; }, 5));
    CHECK(spooled_ids(spool, "a") == std::vector<int>{0, 1, 2});
    CHECK(spooled_ids(spool, "b") == std::vector<int>{0, 1, 2});
    d.shutdown(0);
    const auto st = d.stats("a");
    CHECK(st.restored == 3);
    CHECK(st.spooled == 3);
  }
  CHECK(spooled_ids(spool, "a") == std::vector<int>{0, 1, 2});

  // Sink "a" works now: its alerts are delivered and leave the journal, b's stay.
  auto a = script();
  {
    AlertDispatcher d(fast_retry(), spool.string(), log.fn());
    d.add_sink(fake("a", a));
    d.shutdown(5);
    const auto st = d.stats("a");
    CHECK(st.restored == 3);
    CHECK(st.posted == 0);
    CHECK(st.delivered == 3);
    CHECK(st.spooled == 0);
  }
  CHECK(a->delivered_ids() == std::vector<int>{0, 1, 2});
  CHECK(log.contains("a: re-queued 3 alerts from spool " + spool.string()));
  CHECK(spool_contents(spool) == Entries{{"b", 0}, {"b", 1}, {"b", 2}});

  // Restored alerts go before newly posted ones, and an empty journal is removed.
  auto b = script();
  {
    AlertDispatcher d(fast_retry(), spool.string(), log.fn());
    d.add_sink(fake("b", b));
    d.post(alert(3));
    d.shutdown(5);
  }
  CHECK(b->delivered_ids() == std::vector<int>{0, 1, 2, 3});
  CHECK_FALSE(fs::exists(spool));
}

TEST_CASE("alerts: malformed spool lines are logged with file and line and skipped", "[alerts]") {
  TempDir dir;
  const fs::path spool = dir.path / "spool.jsonl";
  {
    std::ofstream out(spool);
    out << R"({"sink":"a","alert":{"id":1}})" << "\n"  // the format before the journal (no alert_id): still read
        << "not json\n"
        << R"({"alert":{"id":2}})" << "\n"
        << R"({"sink":"a","alert":{"id":3}})" << "\n"
        << R"({"sink":"a","alert":[4]})" << "\n"
        << "\n"
        << R"({"sink":"a","delivered":5})" << "\n"
        << R"({"sink":"a","alert_id":7,"alert":{"id":6}})" << "\n"
        << R"({"sink":"a","alert_id":"x-1","alert":{"id":10}})" << "\n"
        << R"({"sink":"a","delivered":"x-1"})" << "\n"           // 10 was delivered
        << R"({"sink":"a","alert_id":"x-2","alert":{"id":11}})" << "\n"
        << R"({"sink":"b","delivered":"x-2"})" << "\n";          // delivered to b, not to a
  }
  LogCapture log;
  auto a = script();
  AlertDispatcher d(fast_retry(), spool.string(), log.fn());
  INFO(log.all());
  CHECK(log.contains(spool.string() + ":2: malformed spool line skipped (not JSON)"));
  CHECK(log.contains(spool.string() + ":3: malformed spool line skipped (no \"sink\" name)"));
  CHECK(log.contains(spool.string() + ":5: malformed spool line skipped (no \"alert\" object)"));
  CHECK(log.contains(spool.string() + ":7: malformed spool line skipped (bad \"delivered\" alert_id)"));
  CHECK(log.contains(spool.string() + ":8: malformed spool line skipped (bad \"alert_id\")"));
  for (int ok : {1, 4, 6, 9, 10, 11, 12}) CHECK_FALSE(log.contains(spool.string() + ":" + std::to_string(ok) + ":"));
  // Loading compacted the journal: only the 3 pending alerts are left, the old-format ones now with an alert_id.
  CHECK(spool_contents(spool) == std::vector<std::pair<std::string, int>>{{"a", 1}, {"a", 3}, {"a", 11}});
  d.add_sink(fake("a", a));
  d.shutdown(5);
  CHECK(a->delivered_ids() == std::vector<int>{1, 3, 11});
  CHECK(d.stats("a").restored == 3);
}

// ----------------------------------------------------------------------------------------- write-ahead journal

TEST_CASE("alerts: post records the alert in the journal before it returns and a delivery appends a record",
          "[alerts][journal]") {
  TempDir dir;
  const fs::path journal = dir.path / "journal.jsonl";
  auto b = script(0, 0.2);  // b delivers but only after post() has returned and the test has looked
  AlertDispatcher d(fast_retry(), journal.string(), [](const std::string&) {});
  d.add_sink(fake("a", script(kNever)));
  d.add_sink(fake("b", b));
  d.post("{ \"id\": 0 }");
  auto lines = read_lines(journal);  // no waiting: post() has written it
  REQUIRE(lines.size() == 2);
  std::smatch m;
  const std::regex record(R"re(\{"sink":"a","alert_id":"([0-9a-f]{16}-1)","alert":\{"id":0\}\})re");
  REQUIRE(std::regex_match(lines[0], m, record));
  const std::string id = m[1];
  CHECK(lines[1] == R"({"sink":"b","alert_id":")" + id + R"(","alert":{"id":0}})");  // one id for every sink
  REQUIRE(wait_for([&] { return d.stats("b").delivered == 1; }, 5));
  lines = read_lines(journal);  // the delivered record is on disk before the alert counts as delivered
  REQUIRE(lines.size() == 3);
  CHECK(lines[2] == R"({"sink":"b","delivered":")" + id + R"("})");
  d.post(alert(1));
  d.shutdown(0.5);
  CHECK(d.stats("a").spooled == 2);
  // Compacted: only a's two alerts are left, keeping their alert_id.
  lines = read_lines(journal);
  REQUIRE(lines.size() == 2);
  CHECK(lines[0] == R"({"sink":"a","alert_id":")" + id + R"(","alert":{"id":0}})");
  CHECK(spool_contents(journal) == std::vector<std::pair<std::string, int>>{{"a", 0}, {"a", 1}});
}

TEST_CASE("alerts: the journal is compacted as soon as nothing is pending", "[alerts][journal]") {
  TempDir dir;
  const fs::path journal = dir.path / "journal.jsonl";
  const std::string other = R"({"sink":"z","alert_id":"old-1","alert":{"id":9}})";  // a sink not added this run
  {
    std::ofstream out(journal);
    out << other << "\n";
  }
  auto a = script(2);
  AlertDispatcher d(fast_retry(), journal.string(), [](const std::string&) {});
  d.add_sink(fake("a", a));
  for (int i = 0; i < 3; ++i) d.post(alert(i));
  REQUIRE(wait_for([&] { return d.stats("a").delivered == 3; }, 5));
  // No shutdown: the worker compacts once a's queue is empty, keeping only z's line.
  CHECK(wait_for([&] { return read_lines(journal) == std::vector<std::string>{other}; }, 2));
  d.shutdown(0);
  CHECK(read_lines(journal) == std::vector<std::string>{other});

  // Without the line of z the journal is removed altogether.
  fs::remove(journal);
  AlertDispatcher d2(fast_retry(), journal.string(), [](const std::string&) {});
  d2.add_sink(fake("a", script()));
  d2.post(alert(5));
  REQUIRE(wait_for([&] { return d2.stats("a").delivered == 1; }, 5));
  CHECK(wait_for([&] { return !fs::exists(journal); }, 2));
}

TEST_CASE("alerts: every alert posted before a crash is re-delivered in order by the next dispatcher",
          "[alerts][journal]") {
  TempDir dir;
  const std::string journal = (dir.path / "journal.jsonl").string();
  constexpr int n = 40;
  const std::string how = in_crashing_child([&] {
    AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
    d.add_sink(fake("a", script(kNever)));
    d.add_sink(fake("b", script(kNever, 0.01)));
    for (int i = 0; i < n; ++i) d.post(alert(i));
    crash();  // right after the last post() returned, with the workers busy retrying
    return 0;
  });
  INFO(how);
  REQUIRE(how.empty());
  LogCapture log;
  auto a = script(), b = script();
  AlertDispatcher d(fast_retry(), journal, log.fn());
  d.add_sink(fake("a", a));
  d.add_sink(fake("b", b));
  d.shutdown(5);
  INFO(log.all());
  CHECK(a->delivered_ids() == range(0, n));
  CHECK(b->delivered_ids() == range(0, n));
  CHECK(d.stats("a").restored == n);
  CHECK(d.stats("b").restored == n);
  CHECK(log.contains("a: re-queued 40 alerts from spool " + journal));
  CHECK_FALSE(fs::exists(journal));
}

TEST_CASE("alerts: alerts delivered before a crash are not delivered again", "[alerts][journal]") {
  TempDir dir;
  const std::string journal = (dir.path / "journal.jsonl").string();
  constexpr int n = 10, k = 4;
  const std::string how = in_crashing_child([&] {
    auto s = script();
    s->succeed_first = k;  // delivers 0..k-1, then fails for good
    AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
    d.add_sink(fake("a", s));
    for (int i = 0; i < n; ++i) d.post(alert(i));
    if (!wait_for([&] { return d.stats("a").delivered == k && d.stats("a").failed_attempts >= 1; }, 5)) return 2;
    crash();
    return 0;
  });
  INFO(how);
  REQUIRE(how.empty());
  auto a = script();
  AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
  d.add_sink(fake("a", a));
  d.shutdown(5);
  CHECK(a->delivered_ids() == range(k, n));
  CHECK(d.stats("a").restored == n - k);
}

TEST_CASE("alerts: restored alerts that were not delivered survive a second crash", "[alerts][journal]") {
  TempDir dir;
  const std::string journal = (dir.path / "journal.jsonl").string();
  {
    // A clean shutdown with a dead sink leaves 0..4 in the journal.
    AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
    d.add_sink(fake("a", script(kNever)));
    for (int i = 0; i < 5; ++i) d.post(alert(i));
    d.shutdown(0);
    REQUIRE(d.stats("a").spooled == 5);
  }
  // Twice: re-queue what the journal holds, try it (in vain), post more, crash.
  for (int round = 0; round < 2; ++round) {
    const int restored = round == 0 ? 5 : 7, more = round == 0 ? 2 : 1;
    const std::string how = in_crashing_child([&] {
      AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
      d.add_sink(fake("a", script(kNever)));
      if (d.stats("a").restored != restored) return 2;
      if (!wait_for([&] { return d.stats("a").failed_attempts >= 2; }, 5)) return 3;
      for (int i = 0; i < more; ++i) d.post(alert(restored + i));
      crash();
      return 0;
    });
    INFO("round " << round << ": " << how);
    REQUIRE(how.empty());
  }
  auto a = script();
  AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
  d.add_sink(fake("a", a));
  d.shutdown(5);
  CHECK(a->delivered_ids() == range(0, 8));
  CHECK(d.stats("a").restored == 8);
  CHECK_FALSE(fs::exists(journal));
}

TEST_CASE("alerts: delivered alerts are not delivered again after a clean shutdown", "[alerts][journal]") {
  TempDir dir;
  const std::string journal = (dir.path / "journal.jsonl").string();
  auto a1 = script();
  {
    AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
    d.add_sink(fake("a", a1));
    d.add_sink(fake("b", script(kNever)));
    for (int i = 0; i < 5; ++i) d.post(alert(i));
    REQUIRE(wait_for([&] { return d.stats("a").delivered == 5; }, 5));
    d.shutdown(0);
    CHECK(d.stats("b").spooled == 5);
  }
  CHECK(a1->delivered_ids() == range(0, 5));
  CHECK(spooled_ids(journal, "a").empty());
  CHECK(spooled_ids(journal, "b") == range(0, 5));
  auto a2 = script(), b2 = script();
  {
    AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
    d.add_sink(fake("a", a2));
    d.add_sink(fake("b", b2));
    d.shutdown(5);
    CHECK(d.stats("a").restored == 0);
    CHECK(d.stats("b").restored == 5);
  }
  CHECK(a2->count() == 0);
  CHECK(b2->delivered_ids() == range(0, 5));
  CHECK_FALSE(fs::exists(journal));
  auto a3 = script(), b3 = script();
  {
    AlertDispatcher d(fast_retry(), journal, [](const std::string&) {});
    d.add_sink(fake("a", a3));
    d.add_sink(fake("b", b3));
    d.shutdown(5);
  }
  CHECK(a3->count() == 0);
  CHECK(b3->count() == 0);
}

TEST_CASE("alerts: a torn last line left by a crash is reported and the next record starts on its own line",
          "[alerts][journal]") {
  TempDir dir;
  const fs::path journal = dir.path / "journal.jsonl";
  {
    std::ofstream out(journal);
    out << R"({"sink":"a","alert_id":"t-1","alert":{"id":1}})" << "\n" << R"({"sink":"a","alert_id":"t-2","al)";
  }
  LogCapture log;
  {
    AlertDispatcher d(fast_retry(), journal.string(), log.fn());
    CHECK(log.contains(journal.string() + ":2: malformed spool line skipped (not JSON)"));
    d.add_sink(fake("a", script(kNever)));
    d.post(alert(3));
    CHECK(spool_contents(journal) == std::vector<std::pair<std::string, int>>{{"a", 1}, {"a", 3}});  // all valid JSON
    d.shutdown(0);
  }
  auto a = script();
  AlertDispatcher d(fast_retry(), journal.string(), log.fn());
  d.add_sink(fake("a", a));
  d.shutdown(5);
  CHECK(a->delivered_ids() == std::vector<int>{1, 3});
}

TEST_CASE("alerts: alerts the journal could not take stay in memory and are written by the shutdown",
          "[alerts][journal]") {
  TempDir dir;
  const fs::path sub = dir.path / "later";
  const fs::path journal = sub / "journal.jsonl";  // its directory does not exist yet
  LogCapture log;
  {
    AlertDispatcher d(fast_retry(), journal.string(), log.fn());
    d.add_sink(fake("a", script(kNever)));
    d.post(alert(1));
    CHECK(log.contains("cannot record alert "));
    CHECK(log.contains("it is queued in memory only"));
    CHECK(d.stats("a").pending == 1);
    fs::create_directory(sub);
    d.post(alert(2));  // journaled, while 1 is not yet
    CHECK(spooled_ids(journal, "a") == std::vector<int>{2});
    d.shutdown(0);  // the compaction writes both, in order
    CHECK(d.stats("a").spooled == 2);
  }
  CHECK(spooled_ids(journal, "a") == std::vector<int>{1, 2});
  fs::remove_all(sub);
  {
    // And when it cannot be written at shutdown either, they are dropped and counted as pending.
    AlertDispatcher d(fast_retry(), journal.string(), log.fn());
    d.add_sink(fake("a", script(kNever)));
    d.post(alert(3));
    d.shutdown(0);
    const auto st = d.stats("a");
    CHECK(st.pending == 1);
    CHECK(st.spooled == 0);
    CHECK(log.contains("a: dropped 1 undelivered alerts (alert journal: '" + journal.string() +
                       "': cannot create temporary file"));
  }
}

TEST_CASE("alerts: stats add up for every sink", "[alerts]") {
  TempDir dir;
  AlertDispatcher d(fast_retry(), (dir.path / "spool.jsonl").string(), [](const std::string&) {});
  d.add_sink(fake("flaky", script(2)));
  d.add_sink(fake("dead", script(1000)));
  for (int i = 0; i < 4; ++i) d.post(alert(i));
  REQUIRE(wait_for([&] { return d.stats("flaky").delivered == 4; }, 5));
  const auto live = d.stats("dead");
  CHECK(live.pending == 4);
  CHECK(live.failed_attempts >= 1);
  d.shutdown(0);
  const auto flaky = d.stats("flaky"), dead = d.stats("dead");
  CHECK(flaky.posted == 4);
  CHECK(flaky.delivered == 4);
  CHECK(flaky.failed_attempts == 2);
  CHECK(flaky.pending == 0);
  CHECK(flaky.spooled == 0);
  CHECK(dead.posted == 4);
  CHECK(dead.delivered == 0);
  CHECK(dead.failed_attempts >= live.failed_attempts);
  CHECK(dead.pending == 0);
  CHECK(dead.spooled == 4);
  CHECK_THROWS_AS(d.stats("nope"), std::invalid_argument);
}

TEST_CASE("alerts: post accepts only JSON objects and sends them on one line", "[alerts]") {
  auto s = script();
  AlertDispatcher d(fast_retry(), "", [](const std::string&) {});
  d.add_sink(fake("x", s));
  CHECK_THROWS_AS(d.post("[1]"), std::invalid_argument);
  CHECK_THROWS_AS(d.post("42"), std::invalid_argument);
  CHECK_THROWS_AS(d.post("{\"id\":"), std::invalid_argument);
  CHECK_THROWS_AS(d.post(""), std::invalid_argument);
  d.post("{ \"id\" : 5,\n  \"d\": [1, 2] }");
  d.shutdown(5);
  REQUIRE(s->count() == 1);
  CHECK(s->attempts[0].json == R"({"d":[1,2],"id":5})");
  CHECK(d.stats("x").posted == 1);
  CHECK_THROWS_AS(d.post(alert(1)), std::logic_error);
  CHECK_THROWS_AS(d.add_sink(fake("y", script())), std::logic_error);
  d.shutdown(0);  // idempotent
}

TEST_CASE("alerts: add_sink rejects null sinks and duplicate names", "[alerts]") {
  AlertDispatcher d(fast_retry(), "", [](const std::string&) {});
  CHECK_THROWS_AS(d.add_sink(nullptr), std::invalid_argument);
  d.add_sink(fake("x", script()));
  CHECK_THROWS_WITH(d.add_sink(fake("x", script())), Contains("duplicate sink name 'x'"));
  CHECK_THROWS_AS(d.add_sink(fake("", script())), std::invalid_argument);
}

TEST_CASE("alerts: the retry policy is validated", "[alerts]") {
  CHECK_THROWS_WITH(AlertDispatcher({0, 2, 1}), Contains("initial_s"));
  CHECK_THROWS_WITH(AlertDispatcher({0.1, 0.5, 1}), Contains("factor"));
  CHECK_THROWS_WITH(AlertDispatcher({1, 2, 0.5}), Contains("max_s"));
  CHECK_NOTHROW(AlertDispatcher({0.1, 1, 0.1}));
}

// -------------------------------------------------------------------------------------------------- mqtt urls

TEST_CASE("alerts: parse_mqtt_url reads user - host - port and nested topics", "[alerts][mqtt]") {
  const MqttConfig a = parse_mqtt_url("mqtt://broker.local/aerolite/alerts/uav1");
  CHECK(a.host == "broker.local");
  CHECK(a.port == 1883);
  CHECK(a.topic == "aerolite/alerts/uav1");
  CHECK(a.username.empty());
  CHECK(a.qos == 1);

  const MqttConfig b = parse_mqtt_url("mqtt://pilot:s%40cret%3A1@10.0.0.2:8883/t");
  CHECK(b.username == "pilot");
  CHECK(b.password == "s@cret:1");
  CHECK(b.host == "10.0.0.2");
  CHECK(b.port == 8883);
  CHECK(b.topic == "t");

  const MqttConfig c = parse_mqtt_url("mqtt://only-user@[::1]:1884/a/b/");
  CHECK(c.username == "only-user");
  CHECK(c.password.empty());
  CHECK(c.host == "::1");
  CHECK(c.port == 1884);
  CHECK(c.topic == "a/b/");
}

TEST_CASE("alerts: parse_mqtt_url names the bad part", "[alerts][mqtt]") {
  using E = std::invalid_argument;
  CHECK_THROWS_AS(parse_mqtt_url("mqtt://h"), E);
  CHECK_THROWS_WITH(parse_mqtt_url("http://h/t"), Contains("scheme 'http'"));
  CHECK_THROWS_WITH(parse_mqtt_url("h:1883/t"), Contains("missing the scheme"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h"), Contains("missing /topic"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h/"), Contains("empty topic"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt:///t"), Contains("empty host"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://u@:1883/t"), Contains("empty host"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h:abc/t"), Contains("port 'abc'"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h:0/t"), Contains("port '0'"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h:65536/t"), Contains("port '65536'"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h:/t"), Contains("port ''"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h/a/+"), Contains("wildcard"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://h/a/#"), Contains("wildcard"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://:pw@h/t"), Contains("empty user name"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://u:p%zz@h/t"), Contains("%-escape in the password"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://::1/t"), Contains("brackets"));
  CHECK_THROWS_WITH(parse_mqtt_url("mqtt://[::1/t"), Contains("closing ']'"));
  try {
    parse_mqtt_url("mqtt://u:hunter2@h:x/t");
    FAIL("no exception");
  } catch (const E& e) {
    CHECK(std::string(e.what()).find("hunter2") == std::string::npos);
  }
}

// ------------------------------------------------------------------------------------------------------- sinks

TEST_CASE("alerts: webhook sink posts JSON and treats a non-2xx answer as failure", "[alerts][webhook]") {
  TinyHttpServer server({500, 200});
  WebhookConfig cfg;
  cfg.url = "http://127.0.0.1:" + std::to_string(server.port()) + "/hook";
  cfg.timeout_s = 5;
  cfg.headers = {"X-Aerolite: test"};
  auto sink = make_webhook_sink(cfg);
  CHECK(sink->name() == "webhook");
  std::string error;
  CHECK_FALSE(sink->deliver(alert(1), error));
  CHECK(error == "HTTP 500: scripted error");
  error.clear();
  CHECK(sink->deliver(alert(2), error));
  CHECK(error.empty());
  const auto reqs = server.requests();
  REQUIRE(reqs.size() == 2);
  for (size_t i = 0; i < 2; ++i) {
    CHECK_THAT(reqs[i].head, Catch::StartsWith("POST /hook HTTP/1.1"));
    CHECK_THAT(reqs[i].head, Contains("Content-Type: application/json"));
    CHECK_THAT(reqs[i].head, Contains("X-Aerolite: test"));
    CHECK(reqs[i].body == alert(static_cast<int>(i) + 1));
  }
}

TEST_CASE("alerts: webhook sink reports curl's error for a closed port", "[alerts][webhook]") {
  const int port = unused_port();
  auto sink = make_webhook_sink({"http://127.0.0.1:" + std::to_string(port) + "/", 2.0, {}});
  std::string error;
  CHECK_FALSE(sink->deliver(alert(1), error));
  CHECK_THAT(error, Contains("Couldn't connect to server"));
  CHECK_THAT(error, Contains(std::to_string(port)));
}

TEST_CASE("alerts: webhook sink gives up after its timeout", "[alerts][webhook]") {
  Listener silent;  // accepts the connection but never answers
  auto sink = make_webhook_sink({"http://127.0.0.1:" + std::to_string(silent.port) + "/", 0.3, {}});
  std::string error;
  const auto t0 = Clock::now();
  CHECK_FALSE(sink->deliver(alert(1), error));
  const double took = seconds_since(t0);
  CHECK(took >= 0.25);
  CHECK(took < 2.0);
  CHECK_THAT(error, Contains("Timeout"));
}

TEST_CASE("alerts: webhook sink rejects an empty url and speaks only HTTP", "[alerts][webhook]") {
  CHECK_THROWS_AS(make_webhook_sink({}), std::invalid_argument);
  TempDir dir;
  const fs::path target = dir.path / "not-a-webhook";
  auto sink = make_webhook_sink({"file://" + target.string(), 1.0, {}});
  std::string error;
  CHECK_FALSE(sink->deliver(alert(1), error));
  CHECK_THAT(error, Contains("Unsupported protocol"));
  CHECK_FALSE(fs::exists(target));
}

TEST_CASE("alerts: mqtt sink fails fast on a closed port and names the broker", "[alerts][mqtt]") {
  MqttConfig cfg;
  cfg.port = unused_port();
  cfg.timeout_s = 2;
  auto sink = make_mqtt_sink(cfg);
  CHECK(sink->name() == "mqtt");
  for (int attempt = 0; attempt < 2; ++attempt) {  // the second attempt reconnects from scratch
    std::string error;
    const auto t0 = Clock::now();
    CHECK_FALSE(sink->deliver(alert(1), error));
    CHECK(seconds_since(t0) < 1.0);
    CHECK_THAT(error, Contains("127.0.0.1:" + std::to_string(cfg.port)));
    CHECK_THAT(error, Contains("refused"));
  }
}

TEST_CASE("alerts: mqtt sink gives up on a broker that never answers", "[alerts][mqtt]") {
  Listener silent;
  MqttConfig cfg;
  cfg.port = silent.port;
  cfg.timeout_s = 0.3;
  auto sink = make_mqtt_sink(cfg);
  std::string error;
  const auto t0 = Clock::now();
  CHECK_FALSE(sink->deliver(alert(1), error));
  const double took = seconds_since(t0);
  CHECK(took >= 0.25);
  CHECK(took < 2.0);
  CHECK_THAT(error, Contains("no CONNACK within 0.3 s"));
}

TEST_CASE("alerts: mqtt sink validates its config", "[alerts][mqtt]") {
  MqttConfig bad_qos;
  bad_qos.qos = 3;
  CHECK_THROWS_WITH(make_mqtt_sink(bad_qos), Contains("qos"));
  MqttConfig wildcard;
  wildcard.topic = "a/#";
  CHECK_THROWS_WITH(make_mqtt_sink(wildcard), Contains("wildcard"));
  MqttConfig port;
  port.port = 0;
  CHECK_THROWS_WITH(make_mqtt_sink(port), Contains("port"));
}

TEST_CASE("alerts: post returns the journal id and post_ack journals the acknowledgement with ack_of",
          "[alerts][journal]") {
  TempDir dir;
  const fs::path journal = dir.path / "journal.jsonl";
  std::string id, ack_id;
  {
    AlertDispatcher d(fast_retry(), journal.string(), [](const std::string&) {});
    CHECK(d.post(alert(0)).empty());  // no sink yet: the alert goes nowhere and has no id
    d.add_sink(fake("a", script(kNever)));
    id = d.post(alert(1));
    REQUIRE(std::regex_match(id, std::regex("[0-9a-f]{16}-[0-9]+")));
    ack_id = d.post_ack(R"({"type":"ack","id":2})", id);
    CHECK(ack_id != id);
    CHECK_THROWS_AS(d.post_ack(R"({"type":"ack"})", ""), std::invalid_argument);
    CHECK_THROWS_AS(d.post_ack("[1]", id), std::invalid_argument);
    const auto lines = read_lines(journal);
    REQUIRE(lines.size() == 2);
    CHECK(lines[0] == R"({"sink":"a","alert_id":")" + id + R"(","alert":{"id":1}})");
    CHECK(lines[1] == R"({"sink":"a","alert_id":")" + ack_id + R"(","ack_of":")" + id + R"(","alert":{"id":2,"type":"ack"}})");
    d.shutdown(0);
  }
  // Kept, with its ack_of, by the shutdown compaction and by the next dispatcher's re-read and delivery order.
  const auto kept = read_lines(journal);
  REQUIRE(kept.size() == 2);
  CHECK(kept[1].find(R"("ack_of":")" + id + "\"") != std::string::npos);
  auto a = script();
  {
    AlertDispatcher d(fast_retry(), journal.string(), [](const std::string&) {});
    d.add_sink(fake("a", a));
    d.shutdown(5);
  }
  CHECK(a->delivered_ids() == std::vector<int>{1, 2});
  CHECK_FALSE(fs::exists(journal));
}

TEST_CASE("alerts: a bad ack_of is a malformed journal line", "[alerts][journal]") {
  TempDir dir;
  const fs::path spool = dir.path / "spool.jsonl";
  {
    std::ofstream out(spool);
    out << R"({"sink":"a","alert_id":"r-1","ack_of":"","alert":{"id":1}})" << "\n"
        << R"({"sink":"a","alert_id":"r-2","ack_of":7,"alert":{"id":2}})" << "\n"
        << R"({"sink":"a","alert_id":"r-3","ack_of":"r-0","alert":{"id":3}})" << "\n";
  }
  LogCapture log;
  auto a = script();
  {
    AlertDispatcher d(fast_retry(), spool.string(), log.fn());
    d.add_sink(fake("a", a));
    d.shutdown(5);
  }
  CHECK(log.contains(spool.string() + ":1: malformed spool line skipped (bad \"ack_of\" alert_id)"));
  CHECK(log.contains(spool.string() + ":2: malformed spool line skipped (bad \"ack_of\" alert_id)"));
  CHECK(a->delivered_ids() == std::vector<int>{3});
}

TEST_CASE("alerts: the delivery observer sees every failed attempt and the delivery with the alert id", "[alerts]") {
  std::mutex m;
  std::vector<AlertDispatcher::DeliveryEvent> events;
  AlertDispatcher d(fast_retry(), "", [](const std::string&) {});
  d.set_delivery_observer([&](const AlertDispatcher::DeliveryEvent& e) {
    std::lock_guard<std::mutex> lock(m);
    events.push_back(e);
  });
  d.add_sink(fake("a", script(2)));
  CHECK_THROWS_AS(d.set_delivery_observer({}), std::logic_error);  // the workers are running
  const std::string id = d.post(alert(1));
  REQUIRE(wait_for([&] { return d.stats("a").delivered == 1; }, 5));
  d.shutdown(1);
  std::lock_guard<std::mutex> lock(m);
  REQUIRE(events.size() == 3);
  for (size_t i = 0; i < 3; ++i) {
    CHECK(events[i].sink == "a");
    CHECK(events[i].alert_id == id);
    CHECK(events[i].delivered == (i == 2));
  }
  CHECK(events[0].error == "scripted failure");
}
