// Posts N deviation alerts through the real webhook and MQTT sinks, shuts down with a drain time and prints the
// stats of each sink. Used by check_alerts_integration.sh. Exit 0 when every alert (posted or re-queued from the
// spool) was delivered, 1 when some were not, 2 on bad arguments.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "aerolite/alerts.h"

namespace {

const char* const usage =
    "usage: alerts_driver [--webhook URL] [--mqtt mqtt://HOST:PORT/TOPIC] [--count N] [--spool FILE] [--drain S]\n"
    "                     [--retry-initial S] [--retry-max S] [--timeout S]\n";

struct Options {
  std::string webhook, mqtt, spool;
  int count = 10;
  double drain_s = 10, timeout_s = 2;
  aerolite::RetryPolicy retry{0.2, 2.0, 1.0};
};

double to_double(const std::string& flag, const std::string& v) {
  size_t used = 0;
  const double d = std::stod(v, &used);
  if (used != v.size() || !(d >= 0)) throw std::invalid_argument(flag + ": not a non-negative number: " + v);
  return d;
}

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (i + 1 >= argc) throw std::invalid_argument(flag + ": missing value");
    const std::string v = argv[++i];
    if (flag == "--webhook") o.webhook = v;
    else if (flag == "--mqtt") o.mqtt = v;
    else if (flag == "--spool") o.spool = v;
    else if (flag == "--count") o.count = static_cast<int>(to_double(flag, v));
    else if (flag == "--drain") o.drain_s = to_double(flag, v);
    else if (flag == "--timeout") o.timeout_s = to_double(flag, v);
    else if (flag == "--retry-initial") o.retry.initial_s = to_double(flag, v);
    else if (flag == "--retry-max") o.retry.max_s = to_double(flag, v);
    else throw std::invalid_argument("unknown option " + flag);
  }
  if (o.webhook.empty() && o.mqtt.empty()) throw std::invalid_argument("give --webhook and/or --mqtt");
  return o;
}

std::string deviation_alert(int id) {
  const double unix_s =
      std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  return nlohmann::json{{"id", id},         {"type", "deviation_alert"}, {"frame", 30 * id},
                        {"ratio", 0.75},    {"case", "nest_or_qr"},     {"time", unix_s},
                        {"source", "alerts_driver"}}
      .dump();
}

int run(const Options& o) {
  aerolite::AlertDispatcher d(o.retry, o.spool);
  std::vector<std::string> sinks;
  if (!o.webhook.empty()) {
    d.add_sink(aerolite::make_webhook_sink({o.webhook, o.timeout_s, {}}));
    sinks.push_back("webhook");
  }
  if (!o.mqtt.empty()) {
    aerolite::MqttConfig cfg = aerolite::parse_mqtt_url(o.mqtt);
    cfg.timeout_s = o.timeout_s;
    d.add_sink(aerolite::make_mqtt_sink(cfg));
    sinks.push_back("mqtt");
  }
  for (int i = 0; i < o.count; ++i) d.post(deviation_alert(i));
  d.shutdown(o.drain_s);
  bool all = true;
  for (const auto& name : sinks) {
    const auto s = d.stats(name);
    std::printf("%s: posted=%lld restored=%lld delivered=%lld failed_attempts=%lld pending=%lld spooled=%lld\n",
                name.c_str(), static_cast<long long>(s.posted), static_cast<long long>(s.restored),
                static_cast<long long>(s.delivered), static_cast<long long>(s.failed_attempts),
                static_cast<long long>(s.pending), static_cast<long long>(s.spooled));
    all = all && s.delivered == s.posted + s.restored;
  }
  return all ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  try {
    o = parse(argc, argv);
  } catch (const std::exception& e) {
    std::cerr << "alerts_driver: " << e.what() << "\n" << usage;
    return 2;
  }
  try {
    return run(o);
  } catch (const std::exception& e) {
    std::cerr << "alerts_driver: " << e.what() << "\n";
    return 2;
  }
}
