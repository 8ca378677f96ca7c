// Warning-system metrics over landing videos (SPEC section 4, paper "Metric"): AWD, ACC and FPR
// overall and per landing stage, and the real-time protocol that decides which frames the model
// sees. Standard library only (the JSON writer's nlohmann dependency stays in the .cpp).
// docs/WARNING.md describes the rules, including the choices made where the SPEC is silent.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace aerolite {

// ---------------------------------------------------------------------------------------------
// Per-frame records

enum class FramePrediction : int8_t {
  Skipped = -1,  // not processed (model busy): inherits the last earlier prediction of the landing
  NotDeviating = 0,
  Deviating = 1,
};

struct FrameRecord {
  double time_s = 0;
  int stage = 0;  // 1..5 = P1 start descent .. P5 recovery; 0 = unlabelled (counted overall only)
  bool gt_deviating = false;
  FramePrediction predicted = FramePrediction::Skipped;
  bool alert_fired = false;
};

struct LandingRecord {
  std::string name;
  std::optional<double> onset_s;  // true onset T_i of the deviation; nullopt: the landing never deviates
  std::vector<FrameRecord> frames;  // in time order
};

// ---------------------------------------------------------------------------------------------
// Metrics

struct ConfusionCounts {  // positive = deviating, per frame
  int64_t tp = 0, fp = 0, tn = 0, fn = 0;
  int64_t frames() const { return tp + fp + tn + fn; }
  double acc() const;  // (TP + TN) / frames; NaN without frames
  double fpr() const;  // FP / (FP + TN); NaN without negatives
  double tpr() const;  // TP / (TP + FN); NaN without positives
};

struct LandingWarning {
  enum class Outcome { Detected, Missed, FalseAlarm, Quiet };
  std::string name;
  std::optional<double> onset_s, first_alert_s;
  std::optional<double> delay_s;  // P_i - T_i (signed; negative = alert before the onset)
  int alerts = 0;
  int onset_stage = 0;  // stage of the first frame at or after T_i (0 if unknown)
  Outcome outcome = Outcome::Quiet;
};

struct WarningMetrics {
  // AWD = mean |T_i - P_i| over the landings that have a true onset and at least one alert
  // (P_i = the landing's first alert, before or after T_i as in the paper's absolute value).
  double awd_s = 0;             // NaN when no landing qualifies
  double mean_delay_s = 0;      // mean signed P_i - T_i over the same landings (NaN likewise)
  int landings = 0;
  int with_onset = 0;
  int detected = 0;             // onset and >= 1 alert: the AWD landings
  int missed = 0;               // onset and no alert (reported, not in AWD)
  int early = 0;                // detected with P_i < T_i
  int false_alarm_landings = 0; // no onset but >= 1 alert
  int quiet_landings = 0;       // no onset and no alert
  // Per stage, index 1..5 (P1..P5) by the stage at the onset; index 0 unused.
  std::array<double, 6> stage_awd_s{};
  std::array<int, 6> stage_awd_landings{};

  ConfusionCounts overall;
  std::array<ConfusionCounts, 6> stage{};  // index 1..5 = P1..P5, 0 = unlabelled frames
  int64_t frames_without_decision = 0;     // skipped frames with no earlier prediction (not counted)
  std::vector<LandingWarning> per_landing;
};

// Throws std::invalid_argument on frames out of time order or stages outside 0..5.
WarningMetrics compute_warning_metrics(const std::vector<LandingRecord>& landings);

const char* stage_name(int stage);  // "P1 start descent", ..., "unlabelled"

std::string warning_metrics_markdown(const WarningMetrics& m);
std::string warning_metrics_json(const WarningMetrics& m, int indent = 2);  // NaN -> null

// ---------------------------------------------------------------------------------------------
// Real-time protocol (paper "Metric"; SPEC section 4): frames that arrive while the model is
// still busy are skipped; each inference uses the latest frame captured before it starts.
// Inference i starts at max(time the model became free, time of the first frame not yet seen);
// its frame is the latest one captured at or before that start (1e-9 s tolerance), so of the
// frames that arrived during a busy interval only the last one can still be processed.

std::vector<double> frame_times(int n, double fps, double t0 = 0);  // t0 + j / fps

struct RealtimeSchedule {
  std::vector<double> times_s;          // the frame times it was computed for
  std::vector<int> processed;           // frame index of each inference, increasing
  std::vector<double> start_s, done_s;  // per inference
  // Per frame: the processed frame whose decision is in force.
  std::vector<int> in_force;          // the last processed frame at or before it (frames between
                                      // inferences inherit the last decision; the default rule)
  std::vector<int> in_force_latency;  // the last processed frame whose inference had finished by the
                                      // frame's time; -1 before the first result
};

// Frame times must be non-decreasing; latency >= 0.
RealtimeSchedule realtime_schedule(const std::vector<double>& times_s, double latency_ms);
// latency_ms(inference index, frame index): per-inference latency, e.g. measured ones.
RealtimeSchedule realtime_schedule(const std::vector<double>& times_s,
                                   const std::function<double(int, int)>& latency_ms);

enum class ResultTiming {
  AtCapture,     // a result is in force from its frame on; an alert is stamped on that frame
  AtCompletion,  // in force from the first frame at or after the inference finished; the alert is
                 // stamped there (lost if the video ends first)
};

// Runs deviating(frame) on the processed frames only, in order, feeds the results to an
// AlertConfirmer(confirm_frames), and fills predicted and alert_fired of `frames` (one record per
// frame of the schedule; time, stage and ground truth are left alone). AtCapture marks unprocessed
// frames Skipped (compute_warning_metrics inherits, which is exactly `in_force`); AtCompletion
// writes every frame explicitly (Skipped only before the first result).
void apply_realtime(const RealtimeSchedule& s, const std::function<bool(int)>& deviating, int confirm_frames,
                    std::vector<FrameRecord>& frames, ResultTiming timing = ResultTiming::AtCapture);

}  // namespace aerolite
