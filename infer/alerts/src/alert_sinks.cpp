// The webhook (libcurl) and MQTT (libmosquitto) sinks, and parse_mqtt_url.
#include <curl/curl.h>
#include <mosquitto.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <set>
#include <stdexcept>
#include <string>

#include "aerolite/alerts.h"

namespace aerolite {

namespace {

using Clock = std::chrono::steady_clock;

Clock::time_point deadline_after(double seconds) {
  return Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

std::string seconds_text(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g s", s);
  return buf;
}

// ---------------------------------------------------------------------------------------------------------- webhook

void init_curl_once() {
  static std::once_flag once;
  std::call_once(once, [] {
    if (curl_global_init(CURL_GLOBAL_DEFAULT) != CURLE_OK) throw std::runtime_error("curl_global_init failed");
  });
}

size_t keep_response_start(char* data, size_t size, size_t n, void* out) {
  // Only the start of an error page is useful in a log line; the rest is read and discarded.
  auto* body = static_cast<std::string*>(out);
  const size_t bytes = size * n;
  if (body->size() < 200) body->append(data, std::min(bytes, 200 - body->size()));
  return bytes;
}

std::string one_line(std::string s) {
  for (char& c : s)
    if (c == '\n' || c == '\r' || c == '\t') c = ' ';
  const auto end = s.find_last_not_of(' ');
  return end == std::string::npos ? "" : s.substr(0, end + 1);
}

class WebhookSink final : public AlertSink {
 public:
  explicit WebhookSink(const WebhookConfig& config) : config_(config) {
    if (config_.url.empty()) throw std::invalid_argument("webhook: empty url");
    if (!(config_.timeout_s > 0)) throw std::invalid_argument("webhook: timeout_s must be > 0");
    init_curl_once();
    curl_ = curl_easy_init();
    if (!curl_) throw std::runtime_error("webhook: curl_easy_init failed");
    // Without "Expect:" curl waits for a 100-continue that simple receivers never send.
    add_header("Content-Type: application/json");
    add_header("Expect:");
    for (const auto& h : config_.headers) add_header(h);
    set_fixed_options();
  }
  ~WebhookSink() override {
    curl_easy_cleanup(curl_);
    curl_slist_free_all(headers_);
  }
  WebhookSink(const WebhookSink&) = delete;
  WebhookSink& operator=(const WebhookSink&) = delete;

  std::string name() const override { return "webhook"; }

  bool deliver(const std::string& json, std::string& error) override {
    std::string response;
    errbuf_[0] = '\0';
    curl_easy_setopt(curl_, CURLOPT_POSTFIELDS, json.data());
    curl_easy_setopt(curl_, CURLOPT_POSTFIELDSIZE_LARGE, static_cast<curl_off_t>(json.size()));
    curl_easy_setopt(curl_, CURLOPT_WRITEDATA, &response);
    const CURLcode rc = curl_easy_perform(curl_);
    if (rc != CURLE_OK) {
      error = curl_easy_strerror(rc);
      if (errbuf_[0]) error += std::string(": ") + one_line(errbuf_);
      return false;
    }
    long status = 0;
    curl_easy_getinfo(curl_, CURLINFO_RESPONSE_CODE, &status);
    if (status >= 200 && status < 300) return true;
    error = "HTTP " + std::to_string(status);
    if (!response.empty()) error += ": " + one_line(response);
    return false;
  }

 private:
  void add_header(const std::string& h) {
    curl_slist* next = curl_slist_append(headers_, h.c_str());
    if (!next) throw std::runtime_error("webhook: out of memory for headers");
    headers_ = next;
  }

  void set_fixed_options() {
    curl_easy_setopt(curl_, CURLOPT_URL, config_.url.c_str());
    curl_easy_setopt(curl_, CURLOPT_POST, 1L);
    curl_easy_setopt(curl_, CURLOPT_HTTPHEADER, headers_);
    curl_easy_setopt(curl_, CURLOPT_TIMEOUT_MS, static_cast<long>(config_.timeout_s * 1000));
    curl_easy_setopt(curl_, CURLOPT_NOSIGNAL, 1L);  // curl's DNS timeouts use SIGALRM otherwise, unsafe in threads
    curl_easy_setopt(curl_, CURLOPT_ERRORBUFFER, errbuf_);
    curl_easy_setopt(curl_, CURLOPT_WRITEFUNCTION, keep_response_start);
    curl_easy_setopt(curl_, CURLOPT_USERAGENT, "aerolite-alerts");
    // A webhook is HTTP(S); anything else (file://, smtp://, ...) in a config is a mistake, not a channel.
#if LIBCURL_VERSION_NUM >= 0x075500
    curl_easy_setopt(curl_, CURLOPT_PROTOCOLS_STR, "http,https");
#else
    curl_easy_setopt(curl_, CURLOPT_PROTOCOLS, static_cast<long>(CURLPROTO_HTTP | CURLPROTO_HTTPS));
#endif
  }

  WebhookConfig config_;
  CURL* curl_ = nullptr;  // kept across deliveries so the connection is reused
  curl_slist* headers_ = nullptr;
  char errbuf_[CURL_ERROR_SIZE] = {};
};

// ------------------------------------------------------------------------------------------------------------- mqtt

void init_mosquitto_once() {
  static std::once_flag once;
  std::call_once(once, [] { mosquitto_lib_init(); });
}

std::string mosquitto_error(int rc) {
  // MOSQ_ERR_ERRNO only says "look at errno"; the errno text is the useful part.
  return rc == MOSQ_ERR_ERRNO ? std::string(std::strerror(errno)) : std::string(mosquitto_strerror(rc));
}

void validate(const MqttConfig& c) {
  if (c.host.empty()) throw std::invalid_argument("mqtt: empty host");
  if (c.port < 1 || c.port > 65535) throw std::invalid_argument("mqtt: port must be in 1..65535");
  if (c.topic.empty()) throw std::invalid_argument("mqtt: empty topic");
  if (c.topic.find_first_of("+#") != std::string::npos)
    throw std::invalid_argument("mqtt: topic must not contain the wildcards + or #");
  if (c.qos < 0 || c.qos > 2) throw std::invalid_argument("mqtt: qos must be 0, 1 or 2");
  if (!(c.timeout_s > 0)) throw std::invalid_argument("mqtt: timeout_s must be > 0");
}

// libmosquitto's threaded interface: its network thread runs the callbacks, deliver() waits for them on cv_. Any
// failure destroys the client, so a message that timed out cannot be resent by the library behind the dispatcher's
// back (the dispatcher retries it itself), and the next attempt starts from a fresh connection.
class MqttSink final : public AlertSink {
 public:
  explicit MqttSink(const MqttConfig& config) : config_(config) {
    validate(config_);
    init_mosquitto_once();
  }
  ~MqttSink() override { disconnect(); }
  MqttSink(const MqttSink&) = delete;
  MqttSink& operator=(const MqttSink&) = delete;

  std::string name() const override { return "mqtt"; }

  bool deliver(const std::string& json, std::string& error) override {
    const auto deadline = deadline_after(config_.timeout_s);
    if (mosq_ && !is_connected()) disconnect();  // lost while idle: reconnect now rather than wait for the library
    if (!mosq_ && !connect(error)) return fail();
    if (!wait_connected(deadline, error)) return fail();
    int mid = 0;
    const int rc = mosquitto_publish(mosq_, &mid, config_.topic.c_str(), static_cast<int>(json.size()), json.data(),
                                     config_.qos, false);
    if (rc != MOSQ_ERR_SUCCESS) {
      error = "publish: " + mosquitto_error(rc);
      return fail();
    }
    return wait_published(mid, deadline, error) || fail();
  }

 private:
  static MqttSink& self(void* obj) { return *static_cast<MqttSink*>(obj); }

  static void on_connect(mosquitto*, void* obj, int rc) {
    MqttSink& s = self(obj);
    std::lock_guard<std::mutex> lock(s.m_);
    s.connack_rc_ = rc;
    s.connected_ = rc == 0;
    s.cv_.notify_all();
  }
  static void on_disconnect(mosquitto* mosq, void* obj, int rc) {
    // Ends the library's own reconnect loop: its mosquitto_reconnect() is a blocking connect that can outlast
    // timeout_s (and stall shutdown) when the broker is unreachable. deliver() reconnects instead, asynchronously.
    mosquitto_disconnect(mosq);
    MqttSink& s = self(obj);
    std::lock_guard<std::mutex> lock(s.m_);
    s.connected_ = false;
    s.disconnect_rc_ = rc;
    s.cv_.notify_all();
  }
  // qos 0: the message was written; qos 1: PUBACK; qos 2: PUBCOMP.
  static void on_publish(mosquitto*, void* obj, int mid) {
    MqttSink& s = self(obj);
    std::lock_guard<std::mutex> lock(s.m_);
    s.published_.insert(mid);
    s.cv_.notify_all();
  }

  std::string where() const { return config_.host + ":" + std::to_string(config_.port); }

  bool is_connected() {
    std::lock_guard<std::mutex> lock(m_);
    return connected_;
  }

  bool fail() {
    disconnect();
    return false;
  }

  bool connect(std::string& error) {
    {
      std::lock_guard<std::mutex> lock(m_);
      connected_ = false;
      connack_rc_ = disconnect_rc_ = -1;
      published_.clear();
    }
    mosq_ = mosquitto_new(config_.client_id.empty() ? nullptr : config_.client_id.c_str(), true, this);
    if (!mosq_) {
      error = "mosquitto_new: " + std::string(std::strerror(errno));
      return false;
    }
    mosquitto_connect_callback_set(mosq_, on_connect);
    mosquitto_disconnect_callback_set(mosq_, on_disconnect);
    mosquitto_publish_callback_set(mosq_, on_publish);
    if (!config_.username.empty())
      mosquitto_username_pw_set(mosq_, config_.username.c_str(),
                                config_.password.empty() ? nullptr : config_.password.c_str());
    int rc = mosquitto_connect_async(mosq_, config_.host.c_str(), config_.port, keepalive_s);
    if (rc != MOSQ_ERR_SUCCESS) {
      error = "connect to " + where() + ": " + mosquitto_error(rc);
      return false;
    }
    rc = mosquitto_loop_start(mosq_);
    if (rc != MOSQ_ERR_SUCCESS) {
      error = "mosquitto_loop_start: " + mosquitto_error(rc);
      return false;
    }
    return true;
  }

  bool wait_connected(Clock::time_point deadline, std::string& error) {
    std::unique_lock<std::mutex> lock(m_);
    if (cv_.wait_until(lock, deadline, [&] { return connected_ || connack_rc_ > 0 || disconnect_rc_ >= 0; }) &&
        connected_)
      return true;
    if (connack_rc_ > 0)
      error = "broker " + where() + " refused the connection: " + mosquitto_connack_string(connack_rc_);
    else if (disconnect_rc_ >= 0)
      error = "connect to " + where() + " failed: " + mosquitto_error(disconnect_rc_);
    else
      error = "connect to " + where() + ": no CONNACK within " + seconds_text(config_.timeout_s);
    return false;
  }

  bool wait_published(int mid, Clock::time_point deadline, std::string& error) {
    std::unique_lock<std::mutex> lock(m_);
    const bool done = cv_.wait_until(lock, deadline, [&] { return published_.count(mid) > 0 || !connected_; });
    if (published_.erase(mid) > 0) return true;
    if (!done)
      error = (config_.qos == 0 ? std::string("message not sent") : "no acknowledgement") + " from " + where() +
              " within " + seconds_text(config_.timeout_s);
    else
      error = "connection to " + where() + " lost before the acknowledgement";
    return false;
  }

  void disconnect() {
    if (!mosq_) return;
    mosquitto_disconnect(mosq_);
    mosquitto_loop_stop(mosq_, false);
    mosquitto_destroy(mosq_);
    mosq_ = nullptr;
  }

  static constexpr int keepalive_s = 30;
  MqttConfig config_;
  mosquitto* mosq_ = nullptr;  // null: not connected; only the worker thread touches the pointer
  std::mutex m_;               // guards the state the callbacks write
  std::condition_variable cv_;
  bool connected_ = false;
  int connack_rc_ = -1;     // -1: no CONNACK yet
  int disconnect_rc_ = -1;  // -1: no disconnect since connect()
  std::set<int> published_;  // mids reported by on_publish, possibly before mosquitto_publish returned
};

// ------------------------------------------------------------------------------------------------------- mqtt urls

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

std::string percent_decode(const std::string& s, const char* part) {
  std::string out;
  for (size_t i = 0; i < s.size(); ++i) {
    if (s[i] != '%') {
      out += s[i];
      continue;
    }
    const int hi = i + 2 < s.size() ? hex_value(s[i + 1]) : -1;
    const int lo = i + 2 < s.size() ? hex_value(s[i + 2]) : -1;
    if (hi < 0 || lo < 0) throw std::invalid_argument(std::string("mqtt url: bad %-escape in the ") + part);
    out += static_cast<char>(hi * 16 + lo);
    i += 2;
  }
  return out;
}

int parse_port(const std::string& s) {
  const bool digits = !s.empty() && s.size() <= 5 && s.find_first_not_of("0123456789") == std::string::npos;
  const int port = digits ? std::stoi(s) : 0;
  if (port < 1 || port > 65535) throw std::invalid_argument("mqtt url: port '" + s + "' is not a number in 1..65535");
  return port;
}

void parse_userinfo(const std::string& userinfo, MqttConfig& c) {
  const auto colon = userinfo.find(':');
  c.username = percent_decode(userinfo.substr(0, colon), "user name");
  if (colon != std::string::npos) c.password = percent_decode(userinfo.substr(colon + 1), "password");
  if (c.username.empty()) throw std::invalid_argument("mqtt url: empty user name before '@'");
}

// Splits "host[:port]" or "[v6]:port"; returns whether a ':' introduced a port (which may then be empty).
bool split_host_port(const std::string& hostport, std::string& host, std::string& port) {
  size_t colon;
  if (!hostport.empty() && hostport[0] == '[') {
    const auto close = hostport.find(']');
    if (close == std::string::npos) throw std::invalid_argument("mqtt url: IPv6 host without closing ']'");
    host = hostport.substr(1, close - 1);
    colon = close + 1;
    if (colon < hostport.size() && hostport[colon] != ':')
      throw std::invalid_argument("mqtt url: unexpected '" + hostport.substr(colon) + "' after the IPv6 host");
  } else {
    colon = hostport.find(':');
    if (colon != std::string::npos && hostport.find(':', colon + 1) != std::string::npos)
      throw std::invalid_argument("mqtt url: an IPv6 host must be written in brackets, e.g. [::1]");
    host = hostport.substr(0, colon);
  }
  if (colon >= hostport.size()) return false;
  port = hostport.substr(colon + 1);
  return true;
}

void parse_host_port(const std::string& hostport, MqttConfig& c) {
  std::string port;
  const bool has_port = split_host_port(hostport, c.host, port);
  if (c.host.empty()) throw std::invalid_argument("mqtt url: empty host");
  if (has_port) c.port = parse_port(port);
}

}  // namespace

MqttConfig parse_mqtt_url(const std::string& url) {
  static const std::string scheme = "mqtt://";
  if (url.compare(0, scheme.size(), scheme) != 0) {
    const auto sep = url.find("://");
    throw std::invalid_argument(sep == std::string::npos
                                    ? "mqtt url: missing the scheme mqtt://"
                                    : "mqtt url: scheme '" + url.substr(0, sep) + "' is not supported (use mqtt://)");
  }
  const std::string rest = url.substr(scheme.size());
  const auto slash = rest.find('/');
  if (slash == std::string::npos) throw std::invalid_argument("mqtt url: missing /topic after the host");
  MqttConfig c;
  c.topic = rest.substr(slash + 1);
  if (c.topic.empty()) throw std::invalid_argument("mqtt url: empty topic after '/'");
  if (c.topic.find_first_of("+#") != std::string::npos)
    throw std::invalid_argument("mqtt url: topic '" + c.topic + "' contains the wildcard + or #");
  const std::string authority = rest.substr(0, slash);
  const auto at = authority.rfind('@');
  if (at != std::string::npos) parse_userinfo(authority.substr(0, at), c);
  parse_host_port(at == std::string::npos ? authority : authority.substr(at + 1), c);
  return c;
}

std::unique_ptr<AlertSink> make_webhook_sink(const WebhookConfig& config) {
  return std::make_unique<WebhookSink>(config);
}

std::unique_ptr<AlertSink> make_mqtt_sink(const MqttConfig& config) { return std::make_unique<MqttSink>(config); }

}  // namespace aerolite
