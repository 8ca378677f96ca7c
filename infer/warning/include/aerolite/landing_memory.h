// The warning decision with memory of the landing (docs/WARNING.md, "Decision with memory").
//
// The paper's Algorithm 1 (decide(), deviation.h) looks at one frame. On a landing whose nest sits
// on a roof and drifts off it, the nest leaves the crop while the vision center stays over the roof,
// and "houses only, center inside" then says safe. LandingMemory remembers that the target (nest or
// QR code) was seen in this landing: frames without it are no longer safe by house. A brief miss is
// bridged by a constant-velocity track of the target's position and length, coasted for at most
// coast_s seconds (time-based, so the same at any fps); after that the target is lost: deviating.
//
// Standard library only, like deviation.h: the embedded build compiles it.
#pragma once

#include <string>

#include "aerolite/deviation.h"

namespace aerolite {

// "paper" | "memory" -> WarningRule; anything else throws std::invalid_argument naming `option`.
WarningRule parse_warning_rule(const std::string& name, const std::string& option = "--rule");
const char* warning_rule_name(WarningRule r);

// One coordinate under a constant-velocity Kalman filter (state: value, rate). Time steps come
// from the frame times, so the filter behaves the same at 5 or 30 fps.
class ConstantVelocity1D {
 public:
  // accel_sd: standard deviation of the unmodelled acceleration (units / s^2);
  // meas_sd: standard deviation of one measurement (units).
  ConstantVelocity1D(double accel_sd, double meas_sd) : q_(accel_sd * accel_sd), r_(meas_sd * meas_sd) {}
  void init(double z);
  void predict(double dt);  // dt >= 0 seconds
  void update(double z);
  double value() const { return x_; }
  double rate() const { return v_; }
  double variance() const { return p_[0]; }  // of value()

 private:
  double q_, r_;
  double x_ = 0, v_ = 0;
  double p_[3] = {0, 0, 0};  // symmetric covariance: var(x), cov(x, v), var(v)
};

// The target's track: box center (x, y) and length l, each ConstantVelocity1D, in fractions of
// the crop side (so one tuning serves every model input size).
class TargetTrack {
 public:
  TargetTrack();
  void init(double x, double y, double l);
  void predict(double dt);
  void update(double x, double y, double l);
  double x() const { return x_.value(); }
  double y() const { return y_.value(); }
  double l() const { return l_.value(); }
  double position_sd() const;  // combined standard deviation of (x, y)

 private:
  ConstantVelocity1D x_, y_, l_;
};

// decide() plus memory. Call decide() once per decision, in time order, with the frame's time in
// seconds; reset() between landings.
class LandingMemory {
 public:
  explicit LandingMemory(const DeviationConfig& cfg);
  Decision decide(const FrameObservation& obs, double time_s);
  void reset();
  bool target_seen() const { return seen_; }

 private:
  Decision coast_or_lose(const FrameObservation& obs, double time_s, const Decision& frame, bool outlier) const;
  bool is_outlier(const FrameObservation& obs, const Decision& d) const;
  void accept(const FrameObservation& obs, const Decision& d, double time_s, bool restart);

  DeviationConfig cfg_;
  TargetTrack track_;
  bool seen_ = false;            // the nest or its QR code has been seen in this landing
  bool last_was_nest_ = true;    // what was seen last (for the reason line)
  double l_seen_ = 0;            // the length measured at the last sighting (bounds the coasted length)
  double last_seen_s_ = 0;       // time of the last accepted sighting
  double last_time_s_ = 0;       // time of the previous decision (the track is predicted to it)
  bool any_decision_ = false;
  int outliers_in_a_row_ = 0;
};

}  // namespace aerolite
