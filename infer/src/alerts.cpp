// AlertDispatcher: per-sink queues and workers, retry with backoff, and the spool file. The sinks are in
// alert_sinks.cpp.
#include "aerolite/alerts.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <deque>
#include <fstream>
#include <iostream>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <utility>

#include <nlohmann/json.hpp>

namespace aerolite {

namespace {

using json = nlohmann::json;

struct SpoolEntry {
  std::string sink;
  std::string alert;  // compact JSON object
};

std::string format_seconds(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g s", s);
  return buf;
}

double backoff_delay(const RetryPolicy& retry, int failures) {
  const double d = retry.initial_s * std::pow(retry.factor, failures - 1);
  return std::isfinite(d) ? std::min(d, retry.max_s) : retry.max_s;
}

void validate(const RetryPolicy& r) {
  // Written so that NaN fails every test.
  if (!(r.initial_s > 0)) throw std::invalid_argument("RetryPolicy: initial_s must be > 0");
  if (!(r.factor >= 1)) throw std::invalid_argument("RetryPolicy: factor must be >= 1");
  if (!(r.max_s >= r.initial_s)) throw std::invalid_argument("RetryPolicy: max_s must be >= initial_s");
}

std::string spool_line(const SpoolEntry& e) {
  // The alert is already compact JSON, so it is spliced in rather than parsed again.
  return "{\"sink\":" + json(e.sink).dump() + ",\"alert\":" + e.alert + "}";
}

// Empty string on success, else the reason.
std::string parse_spool_line(const std::string& line, SpoolEntry& out) {
  json j = json::parse(line, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return "not JSON";
  if (!j.is_object()) return "not a JSON object";
  auto sink = j.find("sink");
  auto alert = j.find("alert");
  if (sink == j.end() || !sink->is_string() || sink->get<std::string>().empty()) return "no \"sink\" name";
  if (alert == j.end() || !alert->is_object()) return "no \"alert\" object";
  out = {sink->get<std::string>(), alert->dump()};
  return "";
}

std::string errno_text(const std::string& what, const std::string& path) {
  return what + " " + path + ": " + std::strerror(errno);
}

std::string parent_dir(const std::string& path) {
  const auto slash = path.find_last_of('/');
  if (slash == std::string::npos) return ".";
  return slash == 0 ? "/" : path.substr(0, slash);
}

// A rename is only durable once the directory entry itself is on disk.
void fsync_dir(const std::string& path) {
  const int fd = ::open(parent_dir(path).c_str(), O_RDONLY | O_DIRECTORY);
  if (fd < 0) return;
  ::fsync(fd);
  ::close(fd);
}

bool write_all(int fd, const std::string& data) {
  size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    done += static_cast<size_t>(n);
  }
  return true;
}

// Replaces the spool with exactly these entries (removing it when there are none), so a crash leaves either the old
// or the new file, never a torn one. Empty string on success, else the reason.
std::string write_spool(const std::string& path, const std::vector<SpoolEntry>& entries) {
  if (entries.empty()) {
    if (::unlink(path.c_str()) != 0 && errno != ENOENT) return errno_text("cannot remove", path);
    fsync_dir(path);
    return "";
  }
  std::string data;
  for (const auto& e : entries) data += spool_line(e) + "\n";
  std::string tmp = path + ".XXXXXX";
  const int fd = ::mkstemp(tmp.data());
  if (fd < 0) return errno_text("cannot create a temporary file next to", path);
  const bool ok = write_all(fd, data) && ::fsync(fd) == 0;
  const std::string err = ok ? "" : errno_text("cannot write", tmp);
  ::close(fd);
  if (ok && ::rename(tmp.c_str(), path.c_str()) == 0) {
    fsync_dir(path);
    return "";
  }
  const std::string reason = ok ? errno_text("cannot rename onto", path) : err;
  ::unlink(tmp.c_str());
  return reason;
}

struct Channel {
  std::unique_ptr<AlertSink> sink;
  std::string name;
  mutable std::mutex m;
  std::condition_variable wake;     // an alert was queued, or stop was set
  std::condition_variable drained;  // the queue became empty
  std::deque<std::string> queue;    // the front is the alert being attempted; it leaves only once delivered
  bool stop = false;
  AlertDispatcher::Stats stats;
  std::thread worker;
};

}  // namespace

struct AlertDispatcher::Impl {
  RetryPolicy retry;
  std::string spool_path;
  std::function<void(const std::string&)> log_fn;
  std::mutex log_m;

  // Lock order: spool_m before m. spool_m serialises rewrites of the spool file so that post(), which takes only m,
  // never waits for the disk.
  std::mutex spool_m;
  mutable std::mutex m;  // guards closed, channels (the vector) and spooled
  bool closed = false;
  std::vector<std::unique_ptr<Channel>> channels;
  std::vector<SpoolEntry> spooled;  // entries from the spool file whose sink has not been added yet

  void log(const std::string& line);
  void load_spool();
  size_t restore_spooled(Channel& ch);
  void run(Channel& ch);
  bool attempt(Channel& ch, const std::string& alert, std::string& error);
  void delivered(Channel& ch, int failures);
  void failed(Channel& ch, int failures, const std::string& error);
  void drain(double drain_s);
  void stop_workers();
  void spool_undelivered();
  Channel* find(const std::string& name) const;
};

void AlertDispatcher::Impl::log(const std::string& line) {
  // A user callback that throws must not take a worker thread (and with it the process) down.
  std::lock_guard<std::mutex> lock(log_m);
  try {
    log_fn(line);
  } catch (...) {
  }
}

void AlertDispatcher::Impl::load_spool() {
  struct stat st;
  if (::stat(spool_path.c_str(), &st) != 0 && errno == ENOENT) return;
  std::ifstream in(spool_path);
  if (!in) {
    log("cannot read spool " + spool_path + " (its alerts will not be re-delivered)");
    return;
  }
  std::string line;
  for (int lineno = 1; std::getline(in, line); ++lineno) {
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    SpoolEntry e;
    const std::string why = parse_spool_line(line, e);
    if (why.empty())
      spooled.push_back(std::move(e));
    else
      log(spool_path + ":" + std::to_string(lineno) + ": malformed spool line skipped (" + why + ")");
  }
}

// Called with m held, before the worker starts. Returns how many alerts moved from the spool to the channel.
size_t AlertDispatcher::Impl::restore_spooled(Channel& ch) {
  std::vector<SpoolEntry> keep;
  size_t restored = 0;
  for (auto& e : spooled) {
    if (e.sink == ch.name) {
      ch.queue.push_back(std::move(e.alert));
      ++restored;
    } else {
      keep.push_back(std::move(e));
    }
  }
  spooled = std::move(keep);
  ch.stats.restored += static_cast<int64_t>(restored);
  return restored;
}

bool AlertDispatcher::Impl::attempt(Channel& ch, const std::string& alert, std::string& error) {
  // A sink that throws is treated like one that failed, so one bad sink cannot end delivery for good.
  try {
    return ch.sink->deliver(alert, error);
  } catch (const std::exception& e) {
    error = std::string("exception: ") + e.what();
  } catch (...) {
    error = "unknown exception";
  }
  return false;
}

void AlertDispatcher::Impl::delivered(Channel& ch, int failures) {
  {
    std::lock_guard<std::mutex> lock(ch.m);
    ch.queue.pop_front();
    ++ch.stats.delivered;
    if (ch.queue.empty()) ch.drained.notify_all();
  }
  if (failures > 0) log(ch.name + ": delivered after " + std::to_string(failures + 1) + " attempts");
}

void AlertDispatcher::Impl::failed(Channel& ch, int failures, const std::string& error) {
  const double delay = backoff_delay(retry, failures);
  bool stopping;
  size_t waiting;
  {
    std::lock_guard<std::mutex> lock(ch.m);
    ++ch.stats.failed_attempts;
    stopping = ch.stop;
    waiting = ch.queue.size();
  }
  const std::string head = ch.name + ": attempt " + std::to_string(failures) + " failed: " +
                           (error.empty() ? "unknown error" : error) + " (" + std::to_string(waiting) +
                           " alerts queued); ";
  log(head + (stopping ? "not retrying, shutting down" : "retry in " + format_seconds(delay)));
  std::unique_lock<std::mutex> lock(ch.m);
  ch.wake.wait_for(lock, std::chrono::duration<double>(delay), [&] { return ch.stop; });
}

void AlertDispatcher::Impl::run(Channel& ch) {
  int failures = 0;  // consecutive failed attempts of the front alert
  for (;;) {
    std::string alert;
    {
      std::unique_lock<std::mutex> lock(ch.m);
      ch.wake.wait(lock, [&] { return ch.stop || !ch.queue.empty(); });
      if (ch.stop) return;
      alert = ch.queue.front();
    }
    std::string error;
    if (attempt(ch, alert, error)) {
      delivered(ch, failures);
      failures = 0;
    } else {
      failed(ch, ++failures, error);
    }
  }
}

void AlertDispatcher::Impl::drain(double drain_s) {
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(std::isfinite(drain_s) ? std::clamp(drain_s, 0.0, 1e9) : 0.0));
  for (auto& ch : channels) {
    std::unique_lock<std::mutex> lock(ch->m);
    ch->drained.wait_until(lock, deadline, [&] { return ch->queue.empty(); });
  }
}

void AlertDispatcher::Impl::stop_workers() {
  for (auto& ch : channels) {
    {
      std::lock_guard<std::mutex> lock(ch->m);
      ch->stop = true;
    }
    ch->wake.notify_all();
  }
  for (auto& ch : channels)
    if (ch->worker.joinable()) ch->worker.join();
}

// Runs after the workers have stopped, so the queues are no longer touched by anyone else.
void AlertDispatcher::Impl::spool_undelivered() {
  std::vector<SpoolEntry> entries = spooled;
  size_t undelivered = 0;
  for (auto& ch : channels) {
    for (const auto& a : ch->queue) entries.push_back({ch->name, a});
    undelivered += ch->queue.size();
  }
  if (undelivered == 0) return;
  std::string err = spool_path.empty() ? "no spool file configured" : write_spool(spool_path, entries);
  for (auto& ch : channels) {
    if (ch->queue.empty()) continue;
    const std::string n = std::to_string(ch->queue.size());
    if (!err.empty()) {
      log(ch->name + ": dropped " + n + " undelivered alerts (" + err + ")");
      continue;
    }
    log(ch->name + ": spooled " + n + " undelivered alerts to " + spool_path);
    std::lock_guard<std::mutex> lock(ch->m);
    ch->stats.spooled += static_cast<int64_t>(ch->queue.size());
    ch->queue.clear();
  }
}

Channel* AlertDispatcher::Impl::find(const std::string& name) const {
  for (auto& ch : channels)
    if (ch->name == name) return ch.get();
  return nullptr;
}

AlertDispatcher::AlertDispatcher(RetryPolicy retry, std::string spool_path, std::function<void(const std::string&)> log)
    : impl_(std::make_unique<Impl>()) {
  validate(retry);
  impl_->retry = retry;
  impl_->spool_path = std::move(spool_path);
  impl_->log_fn = log ? std::move(log) : [](const std::string& line) { std::cerr << "aerolite-alerts: " << line << '\n'; };
  if (!impl_->spool_path.empty()) impl_->load_spool();
}

AlertDispatcher::~AlertDispatcher() { shutdown(0); }

void AlertDispatcher::add_sink(std::unique_ptr<AlertSink> sink) {
  if (!sink) throw std::invalid_argument("AlertDispatcher::add_sink: null sink");
  std::string name = sink->name();
  if (name.empty()) throw std::invalid_argument("AlertDispatcher::add_sink: sink has an empty name");
  std::lock_guard<std::mutex> spool_lock(impl_->spool_m);
  size_t restored;
  std::vector<SpoolEntry> remaining;
  {
    std::lock_guard<std::mutex> lock(impl_->m);
    if (impl_->closed) throw std::logic_error("AlertDispatcher::add_sink after shutdown");
    if (impl_->find(name)) throw std::invalid_argument("AlertDispatcher::add_sink: duplicate sink name '" + name + "'");
    auto ch = std::make_unique<Channel>();
    ch->sink = std::move(sink);
    ch->name = name;
    restored = impl_->restore_spooled(*ch);
    if (restored > 0) remaining = impl_->spooled;
    Channel* ref = ch.get();
    Impl* impl = impl_.get();
    impl_->channels.push_back(std::move(ch));
    ref->worker = std::thread([impl, ref] { impl->run(*ref); });
  }
  if (restored == 0) return;
  impl_->log(name + ": re-queued " + std::to_string(restored) + " alerts from spool " + impl_->spool_path);
  const std::string err = write_spool(impl_->spool_path, remaining);
  if (!err.empty()) impl_->log(name + ": " + err + " (the re-queued alerts stay in the spool and may be delivered twice)");
}

void AlertDispatcher::post(const std::string& alert) {
  json j = json::parse(alert, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) throw std::invalid_argument("AlertDispatcher::post: not valid JSON");
  if (!j.is_object()) throw std::invalid_argument("AlertDispatcher::post: the alert must be a JSON object");
  const std::string compact = j.dump();
  std::lock_guard<std::mutex> lock(impl_->m);
  if (impl_->closed) throw std::logic_error("AlertDispatcher::post after shutdown");
  for (auto& ch : impl_->channels) {
    {
      std::lock_guard<std::mutex> ch_lock(ch->m);
      ch->queue.push_back(compact);
      ++ch->stats.posted;
    }
    ch->wake.notify_one();
  }
}

void AlertDispatcher::shutdown(double drain_s) {
  std::lock_guard<std::mutex> spool_lock(impl_->spool_m);
  {
    std::lock_guard<std::mutex> lock(impl_->m);
    if (impl_->closed) return;
    impl_->closed = true;  // from here on channels and spooled are only touched by this thread
  }
  impl_->drain(drain_s);
  impl_->stop_workers();
  impl_->spool_undelivered();
}

AlertDispatcher::Stats AlertDispatcher::stats(const std::string& sink_name) const {
  std::lock_guard<std::mutex> lock(impl_->m);
  const Channel* ch = impl_->find(sink_name);
  if (!ch) throw std::invalid_argument("AlertDispatcher::stats: no sink named '" + sink_name + "'");
  std::lock_guard<std::mutex> ch_lock(ch->m);
  Stats s = ch->stats;
  s.pending = static_cast<int64_t>(ch->queue.size());
  return s;
}

}  // namespace aerolite
