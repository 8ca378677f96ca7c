// Warning-system metrics and the real-time protocol. See warning_metrics.h and docs/WARNING.md.
#include "aerolite/warning_metrics.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "aerolite/deviation.h"

namespace aerolite {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kTimeEps = 1e-9;
double ratio(int64_t a, int64_t b) { return b > 0 ? double(a) / double(b) : kNaN; }
}  // namespace

double ConfusionCounts::acc() const { return ratio(tp + tn, frames()); }
double ConfusionCounts::fpr() const { return ratio(fp, fp + tn); }
double ConfusionCounts::tpr() const { return ratio(tp, tp + fn); }

const char* stage_name(int stage) {
  switch (stage) {
    case 1: return "P1 start descent";
    case 2: return "P2 stabilised descent";
    case 3: return "P3 approaching the nest";
    case 4: return "P4 posture adjustment";
    case 5: return "P5 recovery";
    default: return "unlabelled";
  }
}

WarningMetrics compute_warning_metrics(const std::vector<LandingRecord>& landings) {
  WarningMetrics m;
  m.landings = static_cast<int>(landings.size());
  double sum_abs = 0, sum_signed = 0;
  std::array<double, 6> stage_sum{};
  for (const LandingRecord& L : landings) {
    LandingWarning w;
    w.name = L.name;
    w.onset_s = L.onset_s;
    // Frame counts: a skipped frame inherits the last earlier prediction of the same landing.
    FramePrediction last = FramePrediction::Skipped;
    for (size_t j = 0; j < L.frames.size(); ++j) {
      const FrameRecord& f = L.frames[j];
      if (j > 0 && f.time_s < L.frames[j - 1].time_s)
        throw std::invalid_argument("compute_warning_metrics: landing '" + L.name + "': frame " + std::to_string(j) +
                                    " is earlier than frame " + std::to_string(j - 1));
      if (f.stage < 0 || f.stage > 5)
        throw std::invalid_argument("compute_warning_metrics: landing '" + L.name + "': frame " + std::to_string(j) +
                                    " has stage " + std::to_string(f.stage) + " (expected 0..5)");
      if (f.predicted != FramePrediction::Skipped) last = f.predicted;
      if (f.alert_fired) {
        if (!w.first_alert_s) w.first_alert_s = f.time_s;
        ++w.alerts;
      }
      if (last == FramePrediction::Skipped) {
        ++m.frames_without_decision;
        continue;
      }
      const bool pred = last == FramePrediction::Deviating;
      for (ConfusionCounts* c : {&m.overall, &m.stage[f.stage]}) {
        if (pred && f.gt_deviating) ++c->tp;
        else if (pred) ++c->fp;
        else if (f.gt_deviating) ++c->fn;
        else ++c->tn;
      }
    }
    if (L.onset_s) {
      ++m.with_onset;
      for (const FrameRecord& f : L.frames)
        if (f.time_s >= *L.onset_s - kTimeEps) {
          w.onset_stage = f.stage;
          break;
        }
      if (w.first_alert_s) {
        w.outcome = LandingWarning::Outcome::Detected;
        w.delay_s = *w.first_alert_s - *L.onset_s;
        ++m.detected;
        if (*w.delay_s < 0) ++m.early;
        sum_abs += std::fabs(*w.delay_s);
        sum_signed += *w.delay_s;
        if (w.onset_stage >= 1) {
          stage_sum[w.onset_stage] += std::fabs(*w.delay_s);
          ++m.stage_awd_landings[w.onset_stage];
        }
      } else {
        w.outcome = LandingWarning::Outcome::Missed;
        ++m.missed;
      }
    } else if (w.first_alert_s) {
      w.outcome = LandingWarning::Outcome::FalseAlarm;
      ++m.false_alarm_landings;
    } else {
      w.outcome = LandingWarning::Outcome::Quiet;
      ++m.quiet_landings;
    }
    m.per_landing.push_back(std::move(w));
  }
  m.awd_s = m.detected > 0 ? sum_abs / m.detected : kNaN;
  m.mean_delay_s = m.detected > 0 ? sum_signed / m.detected : kNaN;
  m.stage_awd_s[0] = kNaN;
  for (int s = 1; s <= 5; ++s) m.stage_awd_s[s] = m.stage_awd_landings[s] > 0 ? stage_sum[s] / m.stage_awd_landings[s] : kNaN;
  return m;
}

namespace {

std::string num(double v, int decimals, double scale = 1.0) {
  if (std::isnan(v)) return "n/a";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v * scale);
  return buf;
}

const char* outcome_name(LandingWarning::Outcome o) {
  switch (o) {
    case LandingWarning::Outcome::Detected: return "detected";
    case LandingWarning::Outcome::Missed: return "missed";
    case LandingWarning::Outcome::FalseAlarm: return "false alarm";
    case LandingWarning::Outcome::Quiet: return "quiet";
  }
  return "?";
}

nlohmann::json jnum(double v) { return std::isnan(v) ? nlohmann::json(nullptr) : nlohmann::json(v); }
nlohmann::json jopt(const std::optional<double>& v) { return v ? nlohmann::json(*v) : nlohmann::json(nullptr); }

nlohmann::json jcounts(const ConfusionCounts& c) {
  return {{"frames", c.frames()}, {"tp", c.tp}, {"fp", c.fp}, {"tn", c.tn}, {"fn", c.fn},
          {"acc", jnum(c.acc())}, {"fpr", jnum(c.fpr())}, {"tpr", jnum(c.tpr())}};
}

}  // namespace

std::string warning_metrics_markdown(const WarningMetrics& m) {
  std::ostringstream o;
  o << "| scope | AWD (s) | AWD landings | ACC (%) | FPR (%) | frames |\n";
  o << "|---|---|---|---|---|---|\n";
  o << "| overall | " << num(m.awd_s, 2) << " | " << m.detected << " | " << num(m.overall.acc(), 1, 100) << " | "
    << num(m.overall.fpr(), 1, 100) << " | " << m.overall.frames() << " |\n";
  for (int s = 1; s <= 5; ++s)
    o << "| " << stage_name(s) << " | " << num(m.stage_awd_s[s], 2) << " | " << m.stage_awd_landings[s] << " | "
      << num(m.stage[s].acc(), 1, 100) << " | " << num(m.stage[s].fpr(), 1, 100) << " | " << m.stage[s].frames() << " |\n";
  if (m.stage[0].frames() > 0)
    o << "| " << stage_name(0) << " | n/a | 0 | " << num(m.stage[0].acc(), 1, 100) << " | "
      << num(m.stage[0].fpr(), 1, 100) << " | " << m.stage[0].frames() << " |\n";
  o << "\nLandings: " << m.landings << " (" << m.with_onset << " with a deviation onset: " << m.detected
    << " alerted, of which " << m.early << " before the onset; " << m.missed << " missed; " << m.false_alarm_landings
    << " false-alarm landings; " << m.quiet_landings << " quiet). Mean signed delay " << num(m.mean_delay_s, 2)
    << " s. Frames without a decision: " << m.frames_without_decision << ".\n";
  if (!m.per_landing.empty()) {
    o << "\n| landing | onset (s) | onset stage | first alert (s) | delay (s) | alerts | outcome |\n";
    o << "|---|---|---|---|---|---|---|\n";
    for (const LandingWarning& w : m.per_landing)
      o << "| " << w.name << " | " << (w.onset_s ? num(*w.onset_s, 2) : "-") << " | "
        << (w.onset_s && w.onset_stage ? "P" + std::to_string(w.onset_stage) : std::string("-")) << " | "
        << (w.first_alert_s ? num(*w.first_alert_s, 2) : "-") << " | " << (w.delay_s ? num(*w.delay_s, 2) : "-")
        << " | " << w.alerts << " | " << outcome_name(w.outcome) << " |\n";
  }
  return o.str();
}

std::string warning_metrics_json(const WarningMetrics& m, int indent) {
  nlohmann::json j;
  j["awd_s"] = jnum(m.awd_s);
  j["mean_delay_s"] = jnum(m.mean_delay_s);
  j["landings"] = {{"total", m.landings}, {"with_onset", m.with_onset}, {"detected", m.detected},
                   {"missed", m.missed}, {"early", m.early}, {"false_alarm", m.false_alarm_landings},
                   {"quiet", m.quiet_landings}};
  j["overall"] = jcounts(m.overall);
  nlohmann::json st = nlohmann::json::array();
  for (int s = 1; s <= 5; ++s) {
    nlohmann::json e = jcounts(m.stage[s]);
    e["stage"] = s;
    e["name"] = stage_name(s);
    e["awd_s"] = jnum(m.stage_awd_s[s]);
    e["awd_landings"] = m.stage_awd_landings[s];
    st.push_back(std::move(e));
  }
  j["stages"] = std::move(st);
  j["unlabelled_stage"] = jcounts(m.stage[0]);
  j["frames_without_decision"] = m.frames_without_decision;
  nlohmann::json pl = nlohmann::json::array();
  for (const LandingWarning& w : m.per_landing)
    pl.push_back({{"name", w.name}, {"onset_s", jopt(w.onset_s)}, {"onset_stage", w.onset_stage},
                  {"first_alert_s", jopt(w.first_alert_s)}, {"delay_s", jopt(w.delay_s)}, {"alerts", w.alerts},
                  {"outcome", outcome_name(w.outcome)}});
  j["per_landing"] = std::move(pl);
  return j.dump(indent);
}

// ---------------------------------------------------------------------------------------------
// Real-time protocol

std::vector<double> frame_times(int n, double fps, double t0) {
  if (!(fps > 0)) throw std::invalid_argument("frame_times: fps must be positive");
  std::vector<double> t(static_cast<size_t>(std::max(0, n)));
  for (size_t j = 0; j < t.size(); ++j) t[j] = t0 + double(j) / fps;
  return t;
}

RealtimeSchedule realtime_schedule(const std::vector<double>& times_s, double latency_ms) {
  return realtime_schedule(times_s, [latency_ms](int, int) { return latency_ms; });
}

RealtimeSchedule realtime_schedule(const std::vector<double>& t, const std::function<double(int, int)>& latency_ms) {
  const int n = static_cast<int>(t.size());
  for (int j = 1; j < n; ++j)
    if (t[j] < t[j - 1]) throw std::invalid_argument("realtime_schedule: frame " + std::to_string(j) + " is earlier than frame " + std::to_string(j - 1));
  RealtimeSchedule s;
  s.times_s = t;
  double free_at = -std::numeric_limits<double>::infinity();
  int next = 0;  // first frame not yet seen by an inference
  while (next < n) {
    const double start = std::max(free_at, t[next]);
    int k = next;
    while (k + 1 < n && t[k + 1] <= start + kTimeEps) ++k;
    const double lat = latency_ms(static_cast<int>(s.processed.size()), k);
    if (!(lat >= 0)) throw std::invalid_argument("realtime_schedule: latency must be >= 0 ms");
    s.processed.push_back(k);
    s.start_s.push_back(start);
    s.done_s.push_back(start + lat / 1000.0);
    free_at = s.done_s.back();
    next = k + 1;
  }
  s.in_force.assign(n, -1);
  s.in_force_latency.assign(n, -1);
  size_t p = 0, q = 0;
  for (int j = 0; j < n; ++j) {
    while (p + 1 < s.processed.size() && s.processed[p + 1] <= j) ++p;
    if (!s.processed.empty() && s.processed[p] <= j) s.in_force[j] = s.processed[p];
    while (q < s.processed.size() && s.done_s[q] <= t[j] + kTimeEps) ++q;  // q results are out by t[j]
    if (q > 0) s.in_force_latency[j] = s.processed[q - 1];
  }
  return s;
}

void apply_realtime(const RealtimeSchedule& s, const std::function<bool(int)>& deviating, int confirm_frames,
                    std::vector<FrameRecord>& frames, ResultTiming timing) {
  const size_t n = s.in_force.size();
  if (frames.size() != n)
    throw std::invalid_argument("apply_realtime: " + std::to_string(frames.size()) + " frame records for a schedule of " +
                                std::to_string(n) + " frames");
  AlertConfirmer confirm(confirm_frames);
  std::vector<FramePrediction> result(n, FramePrediction::Skipped);  // per processed frame
  for (FrameRecord& f : frames) {
    f.predicted = FramePrediction::Skipped;
    f.alert_fired = false;
  }
  for (size_t i = 0; i < s.processed.size(); ++i) {
    const int k = s.processed[i];
    const bool dev = deviating(k);
    result[k] = dev ? FramePrediction::Deviating : FramePrediction::NotDeviating;
    const bool fire = confirm.update(dev);
    if (timing == ResultTiming::AtCapture) {
      frames[k].predicted = result[k];
      if (fire) frames[k].alert_fired = true;
    } else if (fire) {
      // The first frame captured at or after the inference finished (none: the video ended first).
      for (size_t j = static_cast<size_t>(k); j < n; ++j)
        if (s.times_s[j] >= s.done_s[i] - kTimeEps) {
          frames[j].alert_fired = true;
          break;
        }
    }
  }
  if (timing == ResultTiming::AtCompletion)
    for (size_t j = 0; j < n; ++j)
      if (s.in_force_latency[j] >= 0) frames[j].predicted = result[s.in_force_latency[j]];
}

}  // namespace aerolite
