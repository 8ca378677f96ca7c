#pragma once
// Alert delivery: webhook (HTTP POST) and MQTT sinks behind a dispatcher that never blocks the caller on the network,
// keeps the order per sink, retries with exponential backoff and records every alert in a write-ahead journal (the
// spool file) until it is delivered, so a crash loses nothing (at-least-once delivery). See docs/ALERTS.md.
// Standard library only in this header, so the warning code can include it without curl or mosquitto headers.
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace aerolite {

// Delay before retry n (n = 1 after the first failed attempt) is min(initial_s * factor^(n-1), max_s).
struct RetryPolicy {
  double initial_s = 0.5, factor = 2.0, max_s = 30.0;
};

// POST with Content-Type: application/json; delivered = HTTP 2xx. headers are extra "Name: value" lines.
struct WebhookConfig {
  std::string url;
  double timeout_s = 5.0;
  std::vector<std::string> headers;
};

// MQTT 3.1.1 publish. qos 0 counts as delivered once written to the socket, qos 1 on PUBACK, qos 2 on PUBCOMP.
// An empty client_id lets the broker pick one (clean session).
struct MqttConfig {
  std::string host = "127.0.0.1";
  int port = 1883;
  std::string topic = "aerolite/alerts";
  int qos = 1;
  std::string client_id;
  std::string username, password;
  double timeout_s = 5.0;
};

// Parses "mqtt://[user[:pass]@]host[:port]/topic". The topic may contain '/', user and password may be
// percent-encoded, an IPv6 host goes in brackets. Throws std::invalid_argument naming the bad part; the message never
// repeats the URL, so a password cannot leak into logs.
MqttConfig parse_mqtt_url(const std::string& url);

// One delivery channel. deliver() is called from a single worker thread and may block up to the sink's timeout.
class AlertSink {
 public:
  virtual ~AlertSink() = default;
  virtual std::string name() const = 0;  // unique per dispatcher: it keys the stats and the journal
  virtual bool deliver(const std::string& json, std::string& error) = 0;  // false: error says why
};

std::unique_ptr<AlertSink> make_webhook_sink(const WebhookConfig& config);  // name "webhook"
// Name "mqtt". Connects on the first delivery and again after any failure; waits for the acknowledgement of each
// message up to timeout_s.
std::unique_ptr<AlertSink> make_mqtt_sink(const MqttConfig& config);

class AlertDispatcher {
 public:
  // spool_path is the write-ahead journal (JSON lines, docs/ALERTS.md); empty: alerts are kept in memory only.
  // log receives one line per event worth logging (failed attempt with its error and the retry delay, delivery after
  // retries, alerts re-queued from or left in the journal, malformed journal lines, journal write errors). It is
  // called from the worker threads and from the callers of the methods below, but never concurrently, and never with
  // a lock held that stats() needs. Default: stderr with the prefix "aerolite-alerts: ".
  // An existing journal is read here: every alert without a "delivered" record is re-queued, in order, when a sink
  // of the same name is added; malformed lines are logged as FILE:LINE and skipped; the file is then compacted.
  // Throws std::invalid_argument for a retry policy with initial_s <= 0, factor < 1 or max_s < initial_s.
  explicit AlertDispatcher(RetryPolicy retry = {}, std::string spool_path = "",
                           std::function<void(const std::string&)> log = {});
  ~AlertDispatcher();  // shutdown(0) unless already shut down
  AlertDispatcher(const AlertDispatcher&) = delete;
  AlertDispatcher& operator=(const AlertDispatcher&) = delete;

  // Starts the sink's worker thread, first handing it the journaled alerts of the same name (they stay in the journal
  // until delivered). Throws std::invalid_argument for a null sink or a duplicate name, std::logic_error after
  // shutdown.
  void add_sink(std::unique_ptr<AlertSink> sink);

  // Appends the alert to the journal for every sink (one line each, one write + fsync: it is on disk when post()
  // returns), queues it on every sink and returns without touching the network. json must be a JSON object
  // (std::invalid_argument otherwise); sinks receive it re-serialised on one line, unchanged. If the journal cannot be
  // written the alert is still queued, in memory only, and that is logged. std::logic_error after shutdown.
  // Returns the alert's journal id ("<run>-<n>", the alert_id of its journal records; docs/ALERTS.md), or "" when no
  // sink has been added (the alert then goes nowhere).
  std::string post(const std::string& json);
  // An operator's acknowledgement of the alert alert_id (what post() returned): posted like an alert (journaled,
  // queued on every sink, same guarantees), its journal records carrying "ack_of":alert_id so the journal ties the
  // acknowledgement to its alert. std::invalid_argument for an empty alert_id or json that is not an object.
  std::string post_ack(const std::string& json, const std::string& alert_id);

  // What happened to one alert at one sink, for a live view of the deliveries (the operator console). delivered
  // false: an attempt failed (error says why) and the alert will be retried.
  struct DeliveryEvent {
    std::string sink, alert_id;
    bool delivered = false;
    std::string error;
  };
  // Called from the sinks' worker threads after every delivery and every failed attempt, with no lock held. Set it
  // before add_sink(); it must not block (it runs on the delivery path) and must not throw (exceptions are dropped).
  void set_delivery_observer(std::function<void(const DeliveryEvent&)> observer);

  // Waits up to drain_s seconds for every queue to empty, then stops the workers (a backoff sleep ends at once; an
  // attempt in progress finishes, which takes at most the sink's timeout) and compacts the journal atomically to the
  // alerts still undelivered (removing it when there are none). Without a spool path they are dropped (and logged).
  // Idempotent.
  void shutdown(double drain_s);

  // posted: alerts queued by post(); restored: alerts re-queued from the journal; pending: queued and not delivered
  // (after shutdown: the ones lost because there was no journal or they could never be written to it); spooled:
  // undelivered alerts left in the journal at shutdown. Once shut down, posted + restored == delivered + pending +
  // spooled. Throws std::invalid_argument for an unknown sink.
  struct Stats {
    int64_t posted = 0, delivered = 0, failed_attempts = 0, pending = 0, spooled = 0, restored = 0;
  };
  Stats stats(const std::string& sink_name) const;
  // The names of the sinks added so far, in the order they were added (what stats() accepts).
  std::vector<std::string> sink_names() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace aerolite
