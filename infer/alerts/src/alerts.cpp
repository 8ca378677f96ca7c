// AlertDispatcher: per-sink queues and workers, retry with backoff, and the write-ahead journal (the "spool" file).
// The sinks are in alert_sinks.cpp. The journal format and the crash guarantees are described in docs/ALERTS.md.
//
// Journal design, in short:
//  - post() appends one line {"sink":S,"alert_id":ID,"alert":{...}} per sink, in a single write(2) followed by
//    fsync(2), before it returns. The file is opened with O_APPEND and written with write(2) directly, so there is no
//    user-space buffer to flush (this is the fflush + fsync of a FILE*, without the FILE*).
//  - A delivery appends {"sink":S,"delivered":ID} (+ fsync) before the alert leaves its queue. An append was chosen
//    over rewriting the file per delivery: it is O(1) per alert, needs no temporary file, and a crash in the middle
//    can only leave a torn last line, which the next start reports and skips. If that torn line was a "delivered"
//    record, the alert is delivered once more (at-least-once); if it was an alert record, post() had not returned.
//  - The journal is compacted (rewritten with only the undelivered alerts: temp file, fsync, rename, fsync of the
//    directory; or removed when nothing is left) when no queue has anything pending, when it holds more than
//    kCompactAfter settled lines, when it is loaded with anything but pending alerts in it, and at shutdown.
//  - On start every alert record without a matching "delivered" record is re-queued, in file order, for its sink.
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
#include <iterator>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>
#include <unordered_map>
#include <utility>

#include <nlohmann/json.hpp>

#include "journal.h"
#include "nn/atomic_file.h"

namespace aerolite {

namespace {

using json = nlohmann::json;
using journal::SpoolEntry;

// A journal that holds more settled lines than this (delivered alerts and their "delivered" records) is compacted
// even while some sink still has alerts pending, so a sink that is down for long does not make the file grow
// without bound.
constexpr int64_t kCompactAfter = 1000;

// One queued alert of a channel.
struct Queued {
  std::string id;
  std::string alert;
  bool journaled;  // its journal record is on disk (false: no journal, or writing it failed)
  std::string ack_of;  // an acknowledgement: the alert_id it acknowledges (kept by every compaction)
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

// 64 random bits in hex, drawn once per dispatcher: alert ids are "<token>-<n>", so they stay unique across
// restarts although n starts again at 1.
std::string make_run_token() {
  uint64_t r = 0;
  try {
    std::random_device rd;
    r = (static_cast<uint64_t>(rd()) << 32) ^ rd();
  } catch (...) {
  }
  r ^= static_cast<uint64_t>(std::chrono::system_clock::now().time_since_epoch().count()) * 0x9E3779B97F4A7C15ull;
  r ^= static_cast<uint64_t>(::getpid()) << 20;
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(r));
  return buf;
}

std::string alert_line(const std::string& sink, const std::string& id, const std::string& alert,
                       const std::string& ack_of) {
  // The alert is already compact JSON, so it is spliced in rather than parsed again.
  const std::string ack = ack_of.empty() ? "" : ",\"ack_of\":" + json(ack_of).dump();
  return "{\"sink\":" + json(sink).dump() + ",\"alert_id\":" + json(id).dump() + ack + ",\"alert\":" + alert + "}\n";
}

std::string delivered_line(const std::string& sink, const std::string& id) {
  return "{\"sink\":" + json(sink).dump() + ",\"delivered\":" + json(id).dump() + "}\n";
}

std::string errno_text(const std::string& what, const std::string& path) {
  return what + " " + path + ": " + std::strerror(errno);
}

bool write_all(int fd, const std::string& data) {
  size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      if (n == 0) errno = EIO;
      return false;
    }
    done += static_cast<size_t>(n);
  }
  return true;
}

int fsync_retry(int fd) {
  int rc;
  do rc = ::fsync(fd);
  while (rc != 0 && errno == EINTR);
  return rc;
}

// Replaces the journal with exactly these entries (removing it when there are none), so a crash leaves either the
// old or the new file, never a torn one. Empty string on success, else the reason.
std::string rewrite_journal(const std::string& path, const std::vector<SpoolEntry>& entries) {
  if (entries.empty()) {
    if (::unlink(path.c_str()) != 0 && errno != ENOENT) return errno_text("cannot remove", path);
    nn::fsync_parent_dir(path);
    return "";
  }
  std::string data;
  for (const auto& e : entries) data += alert_line(e.sink, e.id, e.alert, e.ack_of);
  try {
    // 0600 as the journal is opened; a failed directory fsync after the rename still leaves the new
    // journal in place (reporting it unwritten would re-send delivered alerts after a restart)
    nn::write_file_atomic(path, data, "alert journal", nn::AtomicWriteOptions{0600, false});
  } catch (const std::exception& e) {
    return e.what();
  }
  return "";
}

struct Channel {
  std::unique_ptr<AlertSink> sink;
  std::string name;
  mutable std::mutex m;
  std::condition_variable wake;     // an alert was queued, or stop was set
  std::condition_variable drained;  // the queue became empty
  std::deque<Queued> queue;         // the front is the alert being attempted; it leaves only once delivered
  bool stop = false;
  AlertDispatcher::Stats stats;
  std::thread worker;
};

}  // namespace

struct AlertDispatcher::Impl {
  RetryPolicy retry;
  std::string spool_path;  // the journal; empty: alerts live in memory only
  std::function<void(const std::string&)> log_fn;
  std::mutex log_m;
  std::function<void(const DeliveryEvent&)> observer;  // set before the workers start; never changed after

  // Lock order: shutdown_m, journal_m, m, Channel::m. The log callback is never called with any of them held except
  // shutdown_m, so it may call stats().
  std::mutex shutdown_m;  // serialises shutdown() calls
  std::mutex journal_m;   // guards the journal file and the fields below; a queue is popped only with it held
  int journal_fd = -1;    // open for appending; -1: not open (opened on the next append)
  int64_t settled = 0;    // lines of the journal that compaction would drop
  bool append_only = false;  // the journal could not be read at start: never rewrite it, its alerts would be lost
  std::string run_token;
  uint64_t next_seq = 1;

  mutable std::mutex m;  // guards closed, channels (the vector) and spooled
  bool closed = false;
  std::vector<std::unique_ptr<Channel>> channels;
  std::vector<SpoolEntry> spooled;  // journal entries whose sink has not been added yet

  void log(const std::string& line);
  void log_all(const std::vector<std::string>& lines);
  void observe(const Channel& ch, const std::string& id, bool ok, const std::string& error);
  std::string post(const std::string& json, const std::string& ack_of);
  std::string new_id();
  void load_journal();
  bool open_journal(std::string& error);
  void close_journal();
  bool append(const std::string& lines, std::string& error);
  std::vector<SpoolEntry> snapshot();
  std::string compact();
  void maybe_compact(std::vector<std::string>& logs);
  size_t restore_spooled(Channel& ch);
  void run(Channel& ch);
  bool attempt(Channel& ch, const std::string& alert, std::string& error);
  void delivered(Channel& ch, int failures);
  void failed(Channel& ch, int failures, const std::string& error);
  void drain(double drain_s);
  void stop_workers();
  void finish_journal();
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

void AlertDispatcher::Impl::log_all(const std::vector<std::string>& lines) {
  for (const auto& l : lines) log(l);
}

void AlertDispatcher::Impl::observe(const Channel& ch, const std::string& id, bool ok, const std::string& error) {
  if (!observer) return;
  try {  // an observer that throws must not take a worker thread down
    observer(DeliveryEvent{ch.name, id, ok, error});
  } catch (...) {
  }
}

std::string AlertDispatcher::Impl::new_id() { return run_token + "-" + std::to_string(next_seq++); }

// Called from the constructor, before any other thread exists.
void AlertDispatcher::Impl::load_journal() {
  struct stat st;
  if (::stat(spool_path.c_str(), &st) != 0 && errno == ENOENT) return;
  std::ifstream in(spool_path, std::ios::binary);
  if (!in.is_open()) {
    log("cannot read spool " + spool_path + " (its alerts will not be re-delivered; new ones are appended to it)");
    append_only = true;
    return;
  }
  const std::string data((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  journal::Scan sc = journal::scan(data, spool_path, [this] { return new_id(); }, [this](const std::string& l) { log(l); });
  spooled = std::move(sc.pending);
  const bool dirty = sc.dirty;
  const int64_t lines = sc.lines;
  if (!dirty && !spooled.empty()) return;
  const std::string err = rewrite_journal(spool_path, spooled);
  if (!err.empty()) {
    settled = lines - static_cast<int64_t>(spooled.size());
    log("cannot compact spool: " + err + " (it is used as it is; some alerts may be delivered again after a restart)");
  }
}

// With journal_m held.
bool AlertDispatcher::Impl::open_journal(std::string& error) {
  if (journal_fd >= 0) return true;
  const int fd = ::open(spool_path.c_str(), O_RDWR | O_APPEND | O_CREAT | O_CLOEXEC, 0600);  // read: the tail check
  if (fd < 0) {
    error = errno_text("cannot open", spool_path);
    return false;
  }
  // A file that does not end with a newline (a torn append) would glue our first record onto its last line.
  struct stat st;
  char last = '\n';
  if (::fstat(fd, &st) == 0 && st.st_size > 0 && ::pread(fd, &last, 1, st.st_size - 1) != 1) last = '\n';
  if (last != '\n' && !write_all(fd, "\n")) {
    error = errno_text("cannot write", spool_path);
    ::close(fd);
    return false;
  }
  nn::fsync_parent_dir(spool_path);  // the file may just have been created
  journal_fd = fd;
  return true;
}

void AlertDispatcher::Impl::close_journal() {
  if (journal_fd >= 0) ::close(journal_fd);
  journal_fd = -1;
}

// With journal_m held. Appends whole lines and makes them durable. On failure the file is cut back to where it was
// (a partial record would otherwise precede the next one) and closed, so the next append reopens it.
bool AlertDispatcher::Impl::append(const std::string& lines, std::string& error) {
  if (!open_journal(error)) return false;
  struct stat st;
  const off_t before = ::fstat(journal_fd, &st) == 0 ? st.st_size : -1;
  if (write_all(journal_fd, lines) && fsync_retry(journal_fd) == 0) return true;
  error = errno_text("cannot write", spool_path);
  if (before >= 0 && ::ftruncate(journal_fd, before) == 0) fsync_retry(journal_fd);
  close_journal();
  return false;
}

// With journal_m held. Every alert not yet delivered, per sink in queue order: the content of a compacted journal.
std::vector<SpoolEntry> AlertDispatcher::Impl::snapshot() {
  std::lock_guard<std::mutex> lock(m);
  std::vector<SpoolEntry> entries = spooled;
  for (auto& ch : channels) {
    std::lock_guard<std::mutex> ch_lock(ch->m);
    for (const auto& q : ch->queue) entries.push_back({ch->name, q.id, q.alert, q.ack_of});
  }
  return entries;
}

// With journal_m held. Rewrites the journal with the alerts not yet delivered. Nothing can be queued or popped
// meanwhile (both need journal_m), so on success every queued alert is in the journal.
std::string AlertDispatcher::Impl::compact() {
  const std::vector<SpoolEntry> entries = snapshot();
  close_journal();  // the rename replaces the file: appends must go to the new one
  const std::string err = rewrite_journal(spool_path, entries);
  if (!err.empty()) return err;
  settled = 0;
  std::lock_guard<std::mutex> lock(m);
  for (auto& ch : channels) {
    std::lock_guard<std::mutex> ch_lock(ch->m);
    for (auto& q : ch->queue) q.journaled = true;
  }
  return "";
}

// With journal_m held: compacts when nothing is pending (the journal then shrinks to the entries of sinks not added
// this run, usually to nothing: it is removed) or when it has grown past kCompactAfter settled lines.
void AlertDispatcher::Impl::maybe_compact(std::vector<std::string>& logs) {
  if (spool_path.empty() || append_only || settled == 0) return;
  if (settled < kCompactAfter) {
    std::lock_guard<std::mutex> lock(m);
    for (auto& ch : channels) {
      std::lock_guard<std::mutex> ch_lock(ch->m);
      if (!ch->queue.empty()) return;
    }
  }
  const std::string err = compact();
  if (!err.empty()) logs.push_back("cannot compact spool: " + err + " (it keeps growing until a compaction works)");
}

// Called with m held, before the worker starts. Returns how many alerts moved from the spool to the channel. They
// stay in the journal until delivered.
size_t AlertDispatcher::Impl::restore_spooled(Channel& ch) {
  std::vector<SpoolEntry> keep;
  size_t restored = 0;
  for (auto& e : spooled) {
    if (e.sink == ch.name) {
      ch.queue.push_back({std::move(e.id), std::move(e.alert), true, std::move(e.ack_of)});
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
  std::vector<std::string> logs;
  std::string id;
  {
    std::lock_guard<std::mutex> journal_lock(journal_m);
    bool journaled;
    {
      // Only this worker pops, so the front is still the alert just delivered.
      std::lock_guard<std::mutex> lock(ch.m);
      id = ch.queue.front().id;
      journaled = ch.queue.front().journaled;
    }
    // Recorded before the alert leaves the queue: a crash before this point re-delivers it (at-least-once).
    if (journaled) {
      std::string error;
      if (append(delivered_line(ch.name, id), error))
        settled += 2;  // the alert record and this one
      else
        logs.push_back(ch.name + ": cannot record the delivery of alert " + id + " in the spool (" + error +
                       "); it will be delivered again after a crash");
    }
    {
      std::lock_guard<std::mutex> lock(ch.m);
      ch.queue.pop_front();
      ++ch.stats.delivered;
    }
    maybe_compact(logs);
    std::lock_guard<std::mutex> lock(ch.m);
    if (ch.queue.empty()) ch.drained.notify_all();
  }
  log_all(logs);
  observe(ch, id, true, "");
  if (failures > 0) log(ch.name + ": delivered after " + std::to_string(failures + 1) + " attempts");
}

void AlertDispatcher::Impl::failed(Channel& ch, int failures, const std::string& error) {
  const double delay = backoff_delay(retry, failures);
  bool stopping;
  size_t waiting;
  std::string id;
  {
    std::lock_guard<std::mutex> lock(ch.m);
    ++ch.stats.failed_attempts;
    stopping = ch.stop;
    waiting = ch.queue.size();
    id = ch.queue.front().id;  // only this worker pops: the alert that just failed
  }
  observe(ch, id, false, error.empty() ? "unknown error" : error);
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
      alert = ch.queue.front().alert;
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

// Runs after the workers have stopped, so the queues are no longer touched by anyone else. The undelivered alerts
// are already in the journal (unless appending them failed); a final compaction drops the delivered ones and retries
// writing the others, in order.
void AlertDispatcher::Impl::finish_journal() {
  std::vector<std::string> logs;
  {
    std::lock_guard<std::mutex> journal_lock(journal_m);
    size_t undelivered = 0;
    for (auto& ch : channels) undelivered += ch->queue.size();
    std::string err;
    if (spool_path.empty())
      err = "no spool file configured";
    else if (append_only)
      err = "it could not be read at start, so it is never rewritten";
    else if (undelivered > 0 || settled > 0)
      err = compact();
    close_journal();
    for (auto& ch : channels) {
      std::lock_guard<std::mutex> lock(ch->m);
      if (ch->queue.empty()) continue;
      if (err.empty()) {
        logs.push_back(ch->name + ": spooled " + std::to_string(ch->queue.size()) + " undelivered alerts to " +
                       spool_path);
        ch->stats.spooled += static_cast<int64_t>(ch->queue.size());
        ch->queue.clear();
        continue;
      }
      // The compaction failed: what post() journaled is still in the old file, the rest is lost.
      std::deque<Queued> lost;
      int64_t kept = 0;
      for (auto& q : ch->queue) {
        if (q.journaled)
          ++kept;
        else
          lost.push_back(std::move(q));
      }
      ch->queue = std::move(lost);
      ch->stats.spooled += kept;
      if (kept > 0)
        logs.push_back(ch->name + ": spooled " + std::to_string(kept) + " undelivered alerts to " + spool_path +
                       " (not compacted: " + err + ")");
      if (!ch->queue.empty())
        logs.push_back(ch->name + ": dropped " + std::to_string(ch->queue.size()) + " undelivered alerts (" + err +
                       ")");
    }
    if (!err.empty() && !spool_path.empty() && !append_only && undelivered == 0)
      logs.push_back("cannot compact spool: " + err);
  }
  log_all(logs);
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
  impl_->run_token = make_run_token();
  if (!impl_->spool_path.empty()) impl_->load_journal();
}

AlertDispatcher::~AlertDispatcher() {
  shutdown(0);
  impl_->close_journal();
}

void AlertDispatcher::add_sink(std::unique_ptr<AlertSink> sink) {
  if (!sink) throw std::invalid_argument("AlertDispatcher::add_sink: null sink");
  std::string name = sink->name();
  if (name.empty()) throw std::invalid_argument("AlertDispatcher::add_sink: sink has an empty name");
  size_t restored;
  {
    std::lock_guard<std::mutex> lock(impl_->m);
    if (impl_->closed) throw std::logic_error("AlertDispatcher::add_sink after shutdown");
    if (impl_->find(name)) throw std::invalid_argument("AlertDispatcher::add_sink: duplicate sink name '" + name + "'");
    auto ch = std::make_unique<Channel>();
    ch->sink = std::move(sink);
    ch->name = name;
    restored = impl_->restore_spooled(*ch);
    Channel* ref = ch.get();
    Impl* impl = impl_.get();
    impl_->channels.push_back(std::move(ch));
    ref->worker = std::thread([impl, ref] { impl->run(*ref); });
  }
  if (restored > 0)
    impl_->log(name + ": re-queued " + std::to_string(restored) + " alerts from spool " + impl_->spool_path);
}

std::string AlertDispatcher::post(const std::string& alert) { return impl_->post(alert, ""); }

std::string AlertDispatcher::post_ack(const std::string& ack, const std::string& alert_id) {
  if (alert_id.empty()) throw std::invalid_argument("AlertDispatcher::post_ack: empty alert_id");
  return impl_->post(ack, alert_id);
}

void AlertDispatcher::set_delivery_observer(std::function<void(const DeliveryEvent&)> observer) {
  std::lock_guard<std::mutex> lock(impl_->m);
  if (!impl_->channels.empty())
    throw std::logic_error("AlertDispatcher::set_delivery_observer after add_sink (the workers would race it)");
  impl_->observer = std::move(observer);
}

std::string AlertDispatcher::Impl::post(const std::string& alert, const std::string& ack_of) {
  json j = json::parse(alert, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) throw std::invalid_argument("AlertDispatcher::post: not valid JSON");
  if (!j.is_object()) throw std::invalid_argument("AlertDispatcher::post: the alert must be a JSON object");
  const std::string compact = j.dump();
  std::string journal_error;
  std::string id;
  {
    // journal_m is held from the append to the push, so the journal and the queues see posts in the same order.
    std::lock_guard<std::mutex> journal_lock(journal_m);
    std::lock_guard<std::mutex> lock(m);
    if (closed) throw std::logic_error("AlertDispatcher::post after shutdown");
    if (channels.empty()) return "";
    id = new_id();
    bool journaled = false;
    if (!spool_path.empty()) {
      std::string lines;
      for (auto& ch : channels) lines += alert_line(ch->name, id, compact, ack_of);
      journaled = append(lines, journal_error);
    }
    for (auto& ch : channels) {
      {
        std::lock_guard<std::mutex> ch_lock(ch->m);
        ch->queue.push_back({id, compact, journaled, ack_of});
        ++ch->stats.posted;
      }
      ch->wake.notify_one();
    }
  }
  if (!journal_error.empty())
    log("cannot record alert " + id + " in the spool (" + journal_error +
               "); it is queued in memory only and lost if the process dies");
  return id;
}

void AlertDispatcher::shutdown(double drain_s) {
  std::lock_guard<std::mutex> shutdown_lock(impl_->shutdown_m);
  {
    std::lock_guard<std::mutex> lock(impl_->m);
    if (impl_->closed) return;
    impl_->closed = true;  // from here on channels and spooled only change in this thread
  }
  impl_->drain(drain_s);
  impl_->stop_workers();
  impl_->finish_journal();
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

std::vector<std::string> AlertDispatcher::sink_names() const {
  std::lock_guard<std::mutex> lock(impl_->m);
  std::vector<std::string> names;
  for (const auto& ch : impl_->channels) names.push_back(ch->name);
  return names;
}

}  // namespace aerolite
