// The operator console: a small HTTP server (cpp-httplib) that shows the person who must take over a landing what
// the drone sees and why the system says "deviating", and takes their "I have control". docs/WARNING.md, "Operator
// console"; the request checks are in console_request.h.
//
// The inference thread only publishes: publish() stores the newest frame result in a "latest" slot (a shared_ptr
// swapped under a mutex held for the swap alone) and appends one entry to the timeline. Everything else runs on the
// console's own threads: an encoder thread (10 nice levels below the process) draws and JPEG-encodes the newest
// frame at most once per published frame, and only while a client is ready for a newer one; each client is served by
// a thread of the HTTP pool, which sends the newest frame and skips (counts) the ones it was too slow for. A slow or
// stalled client therefore never makes inference wait, and costs encoding only at the pace it takes frames; it is
// disconnected after io_timeout_s without progress.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "aerolite/frame_pipeline.h"

namespace aerolite {

struct ConsoleOptions {
  std::string bind = "127.0.0.1:8080";  // --serve HOST:PORT (port 0: a free one, see ConsoleServer::port())
  std::string token;                    // --serve-token; required for an address other than loopback
  std::vector<std::string> names;       // class names, for the boxes' labels
  std::string source;                   // shown on the page
  int threads = 8;              // HTTP worker threads: the connections served at once (more wait in the queue)
  int max_streams = 4;          // MJPEG + SSE clients at once (more get 503), so the page and the API keep threads
  size_t max_body = 4096;       // request body limit in bytes (413 above)
  double io_timeout_s = 5;      // a client that neither sends nor takes data for this long is disconnected
  int jpeg_quality = 80;
  size_t max_alerts = 200;      // the alert log keeps the newest ones
  size_t max_timeline = 36000;  // timeline entries kept (an hour at 10 fps)
};

// What an acknowledgement produced (ConsoleServer::AckHandler's answer).
struct AckResult {
  std::string ack_id;  // the acknowledgement's journal id ("" when no sink is configured)
  std::string json;    // the acknowledgement message as published
};

class ConsoleServer {
 public:
  // Called on an HTTP thread when the operator acknowledges the alert alert_id (the alert's JSON as posted, the
  // client's address). It journals and publishes the acknowledgement; an exception is answered with 500 and its
  // message, and the alert stays unacknowledged.
  using AckHandler = std::function<AckResult(const std::string& alert_id, const std::string& alert_json,
                                             const std::string& remote)>;

  // Binds and starts serving. Throws std::invalid_argument for a bad address or a non-loopback address without a
  // token, std::runtime_error when the address cannot be bound (each naming --serve and the address).
  explicit ConsoleServer(ConsoleOptions options);
  ~ConsoleServer();  // stop()
  ConsoleServer(const ConsoleServer&) = delete;
  ConsoleServer& operator=(const ConsoleServer&) = delete;

  int port() const;
  std::string url() const;  // http://HOST:PORT/ (with ?token=... when a token is set)

  // The inference thread, once per processed frame: never blocks on a client. captured and dropped are the
  // source's counters; stage 1..5 when known (a truth file), else 0.
  void publish(const FrameResult& r, int64_t captured, int64_t dropped, int stage = 0);
  // An alert event as posted to the sinks ("deviation_alert" or "alert_cleared"); id: its journal id, or "" when
  // there are no sinks (a local id is made). Returns the id the page uses.
  std::string add_alert(const std::string& id, const std::string& alert_json);
  void set_sinks(const std::vector<std::string>& names);  // shown as "pending" in every new row until delivered
  // A delivery event (AlertDispatcher::DeliveryEvent) of an alert or of an acknowledgement.
  void delivery(const std::string& id, const std::string& sink, bool delivered, const std::string& error);
  void set_ack_handler(AckHandler handler);  // before clients can click, i.e. right after construction

  struct Stats {
    int64_t published = 0;       // frames publish()ed
    int64_t encoded = 0;         // frames drawn and JPEG-encoded
    int64_t sent = 0;            // MJPEG parts sent, all clients
    int64_t skipped = 0;         // newer frames a client was too slow for (sent the newest instead)
    int64_t streams = 0;         // MJPEG + SSE clients connected now
    int64_t rejected = 0;        // requests answered 4xx/5xx
  };
  Stats stats() const;
  void stop();  // idempotent; ends every stream

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace aerolite
