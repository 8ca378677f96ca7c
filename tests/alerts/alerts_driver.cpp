// Posts N deviation alerts through the real webhook and MQTT sinks, shuts down with a drain time and prints the
// stats of each sink. Used by check_alerts_integration.sh. Exit 0 when every alert (posted or re-queued from the
// spool) was delivered, 1 when some were not, 2 on bad arguments.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "aerolite/alerts.h"
#include "aerolite/cli.h"

namespace {

struct Options {
  std::string webhook, mqtt, spool;
  int count = 10;
  double drain_s = 10, timeout_s = 2;
  aerolite::RetryPolicy retry{0.2, 2.0, 1.0};
};

// The command line; nullopt: run, otherwise the exit status (help, version, usage error).
std::optional<int> parse(int argc, char** argv, Options& o) {
  CLI::App app{"Posts N deviation alerts through the real webhook and MQTT sinks, shuts down with a drain time and\n"
               "prints the stats of each sink.",
               "alerts_driver"};
  aerolite::cli::setup(app, "Exit status 0 when every alert (posted or re-queued from the spool) was delivered, 1 when some\n"
                            "were not, 2 on bad arguments.");
  auto* webhook = app.add_option("--webhook", o.webhook, "Webhook URL")->type_name("URL");
  auto* mqtt = app.add_option("--mqtt", o.mqtt, "MQTT broker and topic")->type_name("mqtt://HOST:PORT/TOPIC");
  app.add_option("--count", o.count, "Alerts to post")->type_name("N")->check(CLI::NonNegativeNumber);
  app.add_option("--spool", o.spool, "Spool file of the undelivered alerts")->type_name("FILE");
  app.add_option("--drain", o.drain_s, "Drain time at shutdown")->type_name("S")->check(CLI::NonNegativeNumber);
  app.add_option("--retry-initial", o.retry.initial_s, "First retry delay")->type_name("S")->check(CLI::NonNegativeNumber);
  app.add_option("--retry-max", o.retry.max_s, "Longest retry delay")->type_name("S")->check(CLI::NonNegativeNumber);
  app.add_option("--timeout", o.timeout_s, "Timeout of one delivery")->type_name("S")->check(CLI::NonNegativeNumber);
  if (auto rc = aerolite::cli::parse(app, argc, argv)) return rc;
  if (!webhook->count() && !mqtt->count()) return aerolite::cli::usage_error(app, "give --webhook and/or --mqtt");
  return std::nullopt;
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
  if (auto rc = parse(argc, argv, o)) return *rc;
  try {
    return run(o);
  } catch (const std::exception& e) {
    std::cerr << "alerts_driver: " << e.what() << "\n";
    return 2;
  }
}
