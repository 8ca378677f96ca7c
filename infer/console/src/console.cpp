// The operator console's server: see console.h. Routing and access checks are console_request.cpp; the page is
// infer/console/web/, embedded (console_assets.h).
#include "aerolite/console.h"

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <ctime>
#include <deque>
#include <map>
#include <mutex>
#include <stdexcept>
#include <thread>

#include <httplib.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "aerolite/console_request.h"
#include "aerolite/warning_metrics.h"
#include "console_assets.h"

namespace aerolite {

namespace {

using json = nlohmann::json;
constexpr const char* kBoundary = "aerolitejpeg";

// The newest published frame, as readers see it: immutable once in the slot.
struct Snapshot {
  std::shared_ptr<const FrameResult> frame;
  int64_t seq = 0, captured = 0, dropped = 0;
  int stage = 0;
  double latency_mean_ms = 0;
};

struct Jpeg {
  int64_t seq = 0;  // the Snapshot it was drawn from
  std::string data;
};

struct TimelineEntry {
  int64_t frame;
  double t;
  bool deviating, active, fired;
  Decision::Case rule;
};

struct AlertRow {
  std::string id;
  json alert;
  std::map<std::string, std::string> delivery;  // sink -> "pending" | "delivered" | "retrying: why"
  bool acking = false, acked = false;
  std::string ack_time, ack_id;
  std::map<std::string, std::string> ack_delivery;
};

std::string utc_now() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

const char* state_of(const Decision& d) {
  if (d.rule == Decision::Case::TargetLost) return "target_lost";
  return d.deviating ? "deviating" : "safe";
}

json state_json(const Snapshot& s, const std::string& source, int64_t skipped) {
  const FrameResult& r = *s.frame;
  const Decision& d = r.decision;
  const bool ratio = has_ratio(d) && std::isfinite(d.ratio);
  return {{"frame", r.index},
          {"time", r.time_s},
          {"state", state_of(d)},
          {"rule", case_name(d.rule)},
          {"reason", d.reason},
          {"d_over_l", ratio ? json(d.ratio) : json(nullptr)},
          {"alert", r.alert},
          {"alert_active", r.alert_active},
          {"latency_ms", r.latency_ms},
          {"latency_mean_ms", s.latency_mean_ms},
          {"processed", s.seq},
          {"captured", s.captured},
          {"dropped", s.dropped},
          {"view_skipped", skipped},
          {"stage", s.stage > 0 ? json(stage_name(s.stage)) : json(nullptr)},
          {"source", source}};
}

json row_json(const AlertRow& a) {
  json j = {{"id", a.id},
            {"type", a.alert.value("type", "")},
            {"frame", a.alert.value("frame", json(nullptr))},
            {"time", a.alert.value("time", json(nullptr))},
            {"wall_time", a.alert.value("wall_time", "")},
            {"reason", a.alert.value("reason", "")},
            {"delivery", a.delivery},
            {"acked", a.acked}};
  if (a.acked) j.update({{"ack_time", a.ack_time}, {"ack_id", a.ack_id}, {"ack_delivery", a.ack_delivery}});
  return j;
}

// The query's "since" for /api/timeline: a decimal entry index, 0 when absent or not one.
int64_t since_param(const httplib::Request& req) {
  if (!req.has_param("since")) return 0;
  const std::string s = req.get_param_value("since");
  if (s.empty() || s.size() > 15 || s.find_first_not_of("0123456789") != std::string::npos) return 0;
  return std::stoll(s);
}

void lower_this_thread_priority() {
  // Drawing and encoding compete with inference for the cores; inference wins: this thread gets 10 more nice than
  // the process (a thread's nice value is its own on Linux). Relative, never an absolute value: under nice 19 an
  // absolute 10 would raise it above inference. Failure is harmless: the thread keeps the process's priority.
  const id_t tid = static_cast<id_t>(::syscall(SYS_gettid));
  errno = 0;
  const int now = getpriority(PRIO_PROCESS, tid);
  if (errno == 0) setpriority(PRIO_PROCESS, tid, std::min(19, now + 10));
}

}  // namespace

struct ConsoleServer::Impl {
  ConsoleOptions o;
  console::BindAddress bind;
  httplib::Server svr;
  int port = 0;
  std::thread listener, encoder;
  std::string page;  // index.html with the token's query on its script and style links

  // Guards everything below. Never held while writing to a socket or encoding: readers copy shared_ptrs and leave.
  mutable std::mutex m;
  std::condition_variable cv;  // a frame was published or encoded, the alert log changed, or stop
  bool stopping = false;
  std::shared_ptr<const Snapshot> latest;
  std::shared_ptr<const Jpeg> jpeg;
  // Clients waiting for a newer JPEG than the one they have (inside wait_jpeg): the encoder runs only while > 0, so a
  // client that is not ready (a stalled one blocked in its write, a slow one still sending) costs no encoding.
  int waiting = 0;
  std::deque<TimelineEntry> timeline;
  int64_t timeline_base = 0;  // index of timeline.front() since the start
  std::deque<AlertRow> alerts;
  int64_t alerts_version = 0, next_local_id = 1;
  std::vector<std::string> sinks;
  // Delivery events that came before their row knew the id (a fast sink can deliver before post() has returned to
  // the caller that adds the row); applied when the row gets it. Bounded: ids of earlier runs' alerts never match.
  std::map<std::string, std::map<std::string, std::string>> early;
  AckHandler ack;
  int64_t streams = 0;

  // Written by the inference thread only.
  int64_t seq = 0;
  double latency_sum = 0;

  std::atomic<int64_t> encoded{0}, sent{0}, skipped{0}, rejected{0};

  void configure();
  bool stopping_now() const {
    std::lock_guard<std::mutex> lock(m);
    return stopping;
  }
  void encode_loop();
  std::shared_ptr<const Jpeg> wait_jpeg(int64_t after, std::chrono::milliseconds timeout);
  void respond_error(httplib::Response& res, int status, const std::string& why);
  httplib::Server::HandlerResponse route(const httplib::Request& req, httplib::Response& res);
  bool open_stream(httplib::Response& res);
  void close_stream();
  void serve_stream(httplib::Response& res);
  void serve_frame(httplib::Response& res);
  void serve_events(httplib::Response& res);
  void serve_json(httplib::Response& res, console::Route r, const httplib::Request& req);
  void serve_ack(const httplib::Request& req, httplib::Response& res);
  AlertRow* find_row(const std::string& id, bool& is_ack);
  void apply_early(const std::string& id, std::map<std::string, std::string>& status);
};

// With m held: the pending-or-not status of each sink, then what was reported for the id before it had a row.
void ConsoleServer::Impl::apply_early(const std::string& id, std::map<std::string, std::string>& status) {
  for (const std::string& sink : sinks) status[sink] = "pending";
  const auto it = early.find(id);
  if (it == early.end()) return;
  for (const auto& [sink, st] : it->second) status[sink] = st;
  early.erase(it);
}

// The page links its script and style with {{TOKEN_QUERY}}: with a token they must carry it like every request.
static std::string make_page(const std::string& token) {
  const console::Asset* a = console::find_asset("index.html");
  if (!a) throw std::logic_error("the embedded console has no index.html");
  std::string html(reinterpret_cast<const char*>(a->data), a->size);
  const std::string mark = "{{TOKEN_QUERY}}";
  const std::string query = token.empty() ? "" : "?token=" + httplib::detail::encode_query_param(token);
  for (size_t at; (at = html.find(mark)) != std::string::npos;) html.replace(at, mark.size(), query);
  return html;
}

void ConsoleServer::Impl::configure() {
  page = make_page(o.token);
  const size_t threads = static_cast<size_t>(std::max(2, o.threads));
  svr.new_task_queue = [threads] { return new httplib::ThreadPool(threads); };
  const auto io = std::chrono::duration<double>(o.io_timeout_s);
  svr.set_read_timeout(std::chrono::duration_cast<std::chrono::microseconds>(io));
  svr.set_write_timeout(std::chrono::duration_cast<std::chrono::microseconds>(io));
  svr.set_keep_alive_timeout(2);  // an idle keep-alive connection gives its thread back soon
  svr.set_keep_alive_max_count(100);
  svr.set_payload_max_length(o.max_body);
  // SO_REUSEADDR only: httplib's default adds SO_REUSEPORT, with which a second process could bind the same port and
  // take the operator's connections.
  svr.set_socket_options([](socket_t sock) {
    int yes = 1;
    ::setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
  });
  // The page loads nothing from elsewhere and is never framed; nothing is cached (a token may be in the URL).
  svr.set_default_headers({{"Content-Security-Policy",
                            "default-src 'self'; img-src 'self'; connect-src 'self'; frame-ancestors 'none'"},
                           {"X-Content-Type-Options", "nosniff"},
                           {"X-Frame-Options", "DENY"},
                           {"Referrer-Policy", "no-referrer"},
                           {"Cache-Control", "no-store"}});
  svr.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) { return route(req, res); });
  svr.Post("/api/ack", [this](const httplib::Request& req, httplib::Response& res) { serve_ack(req, res); });
  svr.set_exception_handler([this](const httplib::Request&, httplib::Response& res, std::exception_ptr ep) {
    std::string why = "internal error";
    try {
      std::rethrow_exception(ep);
    } catch (const std::exception& e) {
      why = e.what();
    } catch (...) {
    }
    respond_error(res, 500, why);
  });
  svr.set_error_handler([this](const httplib::Request&, httplib::Response& res) {
    if (res.body.empty()) respond_error(res, res.status, "HTTP " + std::to_string(res.status));
  });
}

void ConsoleServer::Impl::respond_error(httplib::Response& res, int status, const std::string& why) {
  ++rejected;
  res.status = status;
  res.set_content(json({{"error", why}}).dump() + "\n", "application/json");
}

httplib::Server::HandlerResponse ConsoleServer::Impl::route(const httplib::Request& req, httplib::Response& res) {
  using HR = httplib::Server::HandlerResponse;
  console::RequestView v{req.method,
                         req.path,
                         req.get_header_value("Authorization"),
                         req.has_param("token"),
                         req.get_param_value("token"),
                         req.get_header_value("Content-Type"),
                         req.headers.size()};
  const console::Verdict verdict = console::check_request(v, o.token);
  if (verdict.status != 200) {
    respond_error(res, verdict.status, verdict.error);
    return HR::Handled;
  }
  if (verdict.route == console::Route::Page) {
    res.set_content(page, "text/html; charset=utf-8");
    return HR::Handled;
  }
  if (const char* name = console::route_asset(verdict.route)) {
    const console::Asset* a = console::find_asset(name);
    if (!a) throw std::logic_error(std::string("the embedded page has no ") + name);
    res.set_content(reinterpret_cast<const char*>(a->data), a->size, a->content_type);
    return HR::Handled;
  }
  switch (verdict.route) {
    case console::Route::Stream: serve_stream(res); return HR::Handled;
    case console::Route::Frame: serve_frame(res); return HR::Handled;
    case console::Route::Events: serve_events(res); return HR::Handled;
    case console::Route::Ack: return HR::Unhandled;  // the Post handler: it needs the body, read after this
    default: serve_json(res, verdict.route, req); return HR::Handled;
  }
}

void ConsoleServer::Impl::encode_loop() {
  lower_this_thread_priority();
  std::vector<uchar> buf;
  for (;;) {
    std::shared_ptr<const Snapshot> snap;
    {
      std::unique_lock<std::mutex> lock(m);
      cv.wait(lock, [&] { return stopping || (waiting > 0 && latest && (!jpeg || jpeg->seq != latest->seq)); });
      if (stopping) return;
      snap = latest;
    }
    const cv::Mat img = annotate(*snap->frame, o.names);
    cv::imencode(".jpg", img, buf, {cv::IMWRITE_JPEG_QUALITY, o.jpeg_quality});
    auto j = std::make_shared<Jpeg>();
    j->seq = snap->seq;
    j->data.assign(buf.begin(), buf.end());
    {
      std::lock_guard<std::mutex> lock(m);
      jpeg = std::move(j);
    }
    ++encoded;
    cv.notify_all();
  }
}

// The newest JPEG if it is newer than `after`, waiting up to timeout for one; nullptr on timeout or stop.
std::shared_ptr<const Jpeg> ConsoleServer::Impl::wait_jpeg(int64_t after, std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(m);
  ++waiting;
  cv.notify_all();  // the encoder may have a frame to draw now
  cv.wait_for(lock, timeout, [&] { return stopping || (jpeg && jpeg->seq > after); });
  --waiting;
  if (stopping || !jpeg || jpeg->seq <= after) return nullptr;
  return jpeg;
}

// Counts a long-lived client; false (answered 503) when max_streams are connected already.
bool ConsoleServer::Impl::open_stream(httplib::Response& res) {
  {
    std::lock_guard<std::mutex> lock(m);
    if (streams < o.max_streams) {
      ++streams;
      return true;
    }
  }
  respond_error(res, 503, "too many streams (at most " + std::to_string(o.max_streams) + ")");
  return false;
}

void ConsoleServer::Impl::close_stream() {
  std::lock_guard<std::mutex> lock(m);
  --streams;
}

void ConsoleServer::Impl::serve_stream(httplib::Response& res) {
  if (!open_stream(res)) return;
  auto last = std::make_shared<int64_t>(0);
  res.set_chunked_content_provider(
      std::string("multipart/x-mixed-replace; boundary=") + kBoundary,
      [this, last](size_t, httplib::DataSink& sink) {
        // Waits briefly so that a stop or a closed connection is noticed; the write blocks this thread only, and
        // fails after io_timeout_s when the client takes nothing.
        const std::shared_ptr<const Jpeg> j = wait_jpeg(*last, std::chrono::milliseconds(500));
        if (!j) return !stopping_now();
        if (*last > 0 && j->seq > *last + 1) skipped += j->seq - *last - 1;
        const std::string head = std::string("--") + kBoundary + "\r\nContent-Type: image/jpeg\r\nContent-Length: " +
                                 std::to_string(j->data.size()) + "\r\n\r\n";
        if (!sink.write(head.data(), head.size()) || !sink.write(j->data.data(), j->data.size()) || !sink.write("\r\n", 2))
          return false;
        *last = j->seq;
        ++sent;
        return true;
      },
      [this](bool) { close_stream(); });
}

void ConsoleServer::Impl::serve_frame(httplib::Response& res) {
  int64_t want = 0;
  {
    std::lock_guard<std::mutex> lock(m);
    if (!latest) return respond_error(res, 503, "no frame yet");
    want = latest->seq - 1;  // the newest frame, or a newer one
  }
  const std::shared_ptr<const Jpeg> j = wait_jpeg(want, std::chrono::milliseconds(2000));
  if (!j) return respond_error(res, 503, "no frame encoded in time");
  res.set_content(j->data, "image/jpeg");
}

void ConsoleServer::Impl::serve_events(httplib::Response& res) {
  if (!open_stream(res)) return;
  struct Seen {
    int64_t state = -1, alerts = -1;
    std::chrono::steady_clock::time_point last_write = std::chrono::steady_clock::now();
  };
  auto seen = std::make_shared<Seen>();
  res.set_chunked_content_provider(
      "text/event-stream",
      [this, seen](size_t, httplib::DataSink& sink) {
        // Copies under the lock, JSON outside it: publish() never waits for a client's formatting.
        std::shared_ptr<const Snapshot> state;
        std::deque<AlertRow> rows;
        bool rows_changed = false;
        {
          std::unique_lock<std::mutex> lock(m);
          cv.wait_for(lock, std::chrono::milliseconds(500), [&] {
            return stopping || (latest && latest->seq != seen->state) || alerts_version != seen->alerts;
          });
          if (stopping) return false;
          if (latest && latest->seq != seen->state) state = latest;  // the newest only: a client behind skips to it
          if (alerts_version != seen->alerts) rows = alerts, rows_changed = true;
          seen->alerts = alerts_version;
        }
        std::string out;
        if (state) {
          out += "event: state\ndata: " + state_json(*state, o.source, skipped.load()).dump() + "\n\n";
          seen->state = state->seq;
        }
        if (rows_changed) {
          json j = json::array();
          for (const AlertRow& a : rows) j.push_back(row_json(a));
          out += "event: alerts\ndata: " + j.dump() + "\n\n";
        }
        const auto now = std::chrono::steady_clock::now();
        // A comment line every second when idle: only a write finds out that the client has gone (its thread and
        // its stream slot are then freed within about two seconds), and proxies do not time the stream out.
        if (out.empty() && now - seen->last_write > std::chrono::seconds(1)) out = ": keep-alive\n\n";
        if (out.empty()) return true;
        seen->last_write = now;
        return sink.write(out.data(), out.size());
      },
      [this](bool) { close_stream(); });
}

void ConsoleServer::Impl::serve_json(httplib::Response& res, console::Route r, const httplib::Request& req) {
  // Copies under the lock, JSON outside it (as for the events).
  std::shared_ptr<const Snapshot> state;
  std::deque<AlertRow> rows;
  std::vector<TimelineEntry> entries;
  int64_t since = 0, next = 0;
  {
    std::lock_guard<std::mutex> lock(m);
    if (r == console::Route::State) {
      state = latest;
    } else if (r == console::Route::Alerts) {
      rows = alerts;
    } else {  // Timeline
      since = std::max(since_param(req), timeline_base);
      next = timeline_base + static_cast<int64_t>(timeline.size());
      if (since < next) entries.assign(timeline.begin() + (since - timeline_base), timeline.end());
    }
  }
  json j;
  if (r == console::Route::State) {
    j = state ? state_json(*state, o.source, skipped.load()) : json({{"state", nullptr}, {"source", o.source}});
  } else if (r == console::Route::Alerts) {
    j = json::array();
    for (const AlertRow& a : rows) j.push_back(row_json(a));
  } else {  // [frame, time, deviating, alert active, alert fired, rule] per processed frame
    json e = json::array();
    for (const TimelineEntry& t : entries)
      e.push_back({t.frame, std::round(t.t * 1000) / 1000, t.deviating, t.active, t.fired, case_name(t.rule)});
    j = {{"from", since}, {"next", next}, {"entries", e}};
  }
  res.set_content(j.dump(), "application/json");
}

// The row of an alert id, or of an acknowledgement id (is_ack then true); nullptr if neither. With m held.
AlertRow* ConsoleServer::Impl::find_row(const std::string& id, bool& is_ack) {
  for (AlertRow& a : alerts) {
    if (a.id == id) return is_ack = false, &a;
    if (a.acked && !a.ack_id.empty() && a.ack_id == id) return is_ack = true, &a;
  }
  return nullptr;
}

void ConsoleServer::Impl::serve_ack(const httplib::Request& req, httplib::Response& res) {
  std::string id;
  const std::string why = console::parse_ack_body(req.body, id);
  if (!why.empty()) return respond_error(res, 400, why);
  std::string alert_json;
  AckHandler handler;
  {
    std::lock_guard<std::mutex> lock(m);
    bool is_ack = false;
    AlertRow* row = find_row(id, is_ack);
    if (!row || is_ack) return respond_error(res, 404, "no alert " + id);
    if (row->alert.value("type", "") != "deviation_alert") return respond_error(res, 409, id + " is not a deviation alert");
    if (row->acked || row->acking) return respond_error(res, 409, "alert " + id + " is acknowledged already");
    row->acking = true;
    alert_json = row->alert.dump();
    handler = ack;
  }
  AckResult result;
  std::string error;
  try {
    if (handler) result = handler(id, alert_json, req.remote_addr);
  } catch (const std::exception& e) {
    error = e.what();
  }
  {
    std::lock_guard<std::mutex> lock(m);
    bool is_ack = false;
    AlertRow* row = find_row(id, is_ack);  // still there: rows leave only from the front, and max_alerts >= 1
    if (row) {
      row->acking = false;
      if (error.empty()) {
        row->acked = true;
        row->ack_time = utc_now();
        row->ack_id = result.ack_id;
        apply_early(result.ack_id, row->ack_delivery);
      }
    }
    ++alerts_version;
  }
  cv.notify_all();
  if (!error.empty()) return respond_error(res, 500, "the acknowledgement failed: " + error);
  json out = {{"ok", true}, {"alert_id", id}, {"ack_id", result.ack_id}};
  if (!result.json.empty()) out["ack"] = json::parse(result.json, nullptr, false);
  res.set_content(out.dump(), "application/json");
}

ConsoleServer::ConsoleServer(ConsoleOptions options) : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  s.o = std::move(options);
  s.bind = console::parse_bind_address(s.o.bind);
  if (!s.bind.loopback && s.o.token.empty())
    throw std::invalid_argument("--serve " + s.o.bind +
                                ": not a loopback address, so --serve-token T is required (every request must carry it)");
  s.configure();
  const bool ok = s.bind.port == 0 ? (s.port = s.svr.bind_to_any_port(s.bind.host)) > 0
                                   : (s.port = s.bind.port, s.svr.bind_to_port(s.bind.host, s.bind.port));
  if (!ok) throw std::runtime_error("--serve " + s.o.bind + ": cannot listen there (in use, or not an address of this machine)");
  s.listener = std::thread([&s] { s.svr.listen_after_bind(); });
  // Server::stop() does nothing before the accept loop runs, so a stop() right after this would leave it running.
  while (!s.svr.is_running()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  s.encoder = std::thread([&s] { s.encode_loop(); });
}

ConsoleServer::~ConsoleServer() { stop(); }

void ConsoleServer::stop() {
  Impl& s = *impl_;
  {
    std::lock_guard<std::mutex> lock(s.m);
    s.stopping = true;
  }
  s.cv.notify_all();
  s.svr.stop();
  if (s.listener.joinable()) s.listener.join();
  if (s.encoder.joinable()) s.encoder.join();
}

int ConsoleServer::port() const { return impl_->port; }

std::string ConsoleServer::url() const {
  const std::string& h = impl_->bind.host;
  const std::string host = h.find(':') != std::string::npos ? "[" + h + "]" : h;
  return "http://" + host + ":" + std::to_string(impl_->port) + "/" +
         (impl_->o.token.empty() ? "" : "?token=" + httplib::detail::encode_query_param(impl_->o.token));
}

void ConsoleServer::publish(const FrameResult& r, int64_t captured, int64_t dropped, int stage) {
  Impl& s = *impl_;
  // The copy shares the frame's images (cv::Mat is reference counted; the pipeline makes new ones every frame).
  auto snap = std::make_shared<Snapshot>();
  snap->frame = std::make_shared<const FrameResult>(r);
  snap->seq = ++s.seq;
  s.latency_sum += r.latency_ms;
  snap->latency_mean_ms = s.latency_sum / static_cast<double>(s.seq);
  snap->captured = captured;
  snap->dropped = dropped;
  snap->stage = stage;
  {
    std::lock_guard<std::mutex> lock(s.m);
    s.latest = std::move(snap);
    s.timeline.push_back({r.index, r.time_s, r.decision.deviating, r.alert_active, r.alert, r.decision.rule});
    if (s.timeline.size() > s.o.max_timeline) {
      s.timeline.pop_front();
      ++s.timeline_base;
    }
  }
  s.cv.notify_all();
}

std::string ConsoleServer::add_alert(const std::string& id, const std::string& alert_json) {
  Impl& s = *impl_;
  AlertRow row;
  row.alert = json::parse(alert_json, nullptr, false);
  if (!row.alert.is_object()) throw std::invalid_argument("ConsoleServer::add_alert: not a JSON object");
  std::string out;
  {
    std::lock_guard<std::mutex> lock(s.m);
    row.id = out = id.empty() ? "local-" + std::to_string(s.next_local_id++) : id;
    s.apply_early(row.id, row.delivery);
    s.alerts.push_back(std::move(row));
    if (s.alerts.size() > std::max<size_t>(1, s.o.max_alerts)) s.alerts.pop_front();
    ++s.alerts_version;
  }
  s.cv.notify_all();
  return out;
}

void ConsoleServer::set_sinks(const std::vector<std::string>& names) {
  std::lock_guard<std::mutex> lock(impl_->m);
  impl_->sinks = names;
}

void ConsoleServer::delivery(const std::string& id, const std::string& sink, bool delivered, const std::string& error) {
  Impl& s = *impl_;
  {
    std::lock_guard<std::mutex> lock(s.m);
    bool is_ack = false;
    AlertRow* row = s.find_row(id, is_ack);
    if (!row) {  // not added yet, or an alert re-queued from an earlier run's journal, or one that left the log
      if (s.early.size() >= 64) s.early.erase(s.early.begin());
      s.early[id][sink] = delivered ? "delivered" : "retrying: " + error;
      return;
    }
    (is_ack ? row->ack_delivery : row->delivery)[sink] = delivered ? "delivered" : "retrying: " + error;
    ++s.alerts_version;
  }
  s.cv.notify_all();
}

void ConsoleServer::set_ack_handler(AckHandler handler) {
  std::lock_guard<std::mutex> lock(impl_->m);
  impl_->ack = std::move(handler);
}

ConsoleServer::Stats ConsoleServer::stats() const {
  const Impl& s = *impl_;
  Stats st;
  st.encoded = s.encoded, st.sent = s.sent, st.skipped = s.skipped, st.rejected = s.rejected;
  std::lock_guard<std::mutex> lock(s.m);
  st.published = s.latest ? s.latest->seq : 0;
  st.streams = s.streams;
  return st;
}

}  // namespace aerolite
