#include "aerolite/landing_memory.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>

namespace aerolite {

WarningRule parse_warning_rule(const std::string& name, const std::string& option) {
  if (name == "paper") return WarningRule::Paper;
  if (name == "memory") return WarningRule::Memory;
  throw std::invalid_argument(option + " " + name + ": expected \"memory\" (the default) or \"paper\"");
}

const char* warning_rule_name(WarningRule r) { return r == WarningRule::Paper ? "paper" : "memory"; }

// ---------------------------------------------------------------------------------------------
// Constant-velocity Kalman filter, one coordinate. F = [1 dt; 0 1]; the process noise is a white
// acceleration of variance q: Q = q [dt^3/3 dt^2/2; dt^2/2 dt].

void ConstantVelocity1D::init(double z) {
  x_ = z;
  v_ = 0;
  // The rate is unknown at the first sighting: a wide prior lets the next sightings set it.
  p_[0] = r_;
  p_[1] = 0;
  p_[2] = 100 * r_ + q_;
}

void ConstantVelocity1D::predict(double dt) {
  if (!(dt > 0)) return;
  x_ += v_ * dt;
  const double p00 = p_[0] + 2 * dt * p_[1] + dt * dt * p_[2], p01 = p_[1] + dt * p_[2];
  p_[0] = p00 + q_ * dt * dt * dt / 3;
  p_[1] = p01 + q_ * dt * dt / 2;
  p_[2] += q_ * dt;
}

void ConstantVelocity1D::update(double z) {
  const double s = p_[0] + r_, k0 = p_[0] / s, k1 = p_[1] / s, innov = z - x_;
  x_ += k0 * innov;
  v_ += k1 * innov;
  const double p00 = (1 - k0) * p_[0], p01 = (1 - k0) * p_[1], p11 = p_[2] - k1 * p_[1];
  p_[0] = p00;
  p_[1] = p01;
  p_[2] = p11;
}

// Units: fractions of the crop side, so the tuning holds at any model input size. The target
// moves by at most about half a crop per second (gusts near touchdown); a detected box center
// jitters by about 2 % of the crop (13 px of 640) from frame to frame, and trusting it more makes
// the rate, and with it the coasted position, follow that jitter.
TargetTrack::TargetTrack() : x_(0.6, 0.02), y_(0.6, 0.02), l_(0.3, 0.02) {}

void TargetTrack::init(double x, double y, double l) {
  x_.init(x);
  y_.init(y);
  l_.init(l);
}

void TargetTrack::predict(double dt) {
  x_.predict(dt);
  y_.predict(dt);
  l_.predict(dt);
}

void TargetTrack::update(double x, double y, double l) {
  x_.update(x);
  y_.update(y);
  l_.update(l);
}

double TargetTrack::position_sd() const { return std::sqrt(x_.variance() + y_.variance()); }

// ---------------------------------------------------------------------------------------------

LandingMemory::LandingMemory(const DeviationConfig& cfg) : cfg_(cfg) {
  if (!(cfg.coast_s >= 0)) throw std::invalid_argument("LandingMemory: coast_s must be >= 0");
  if (!(cfg.landing_reset_after_s >= 0)) throw std::invalid_argument("LandingMemory: landing_reset_after_s must be >= 0");
}

void LandingMemory::reset() {
  seen_ = false;
  any_decision_ = false;
  outliers_in_a_row_ = 0;
}

namespace {
bool sees_target(const Decision& d) { return d.rule == Decision::Case::NestOrQr; }

const char* target_word(bool nest) { return nest ? "nest" : "QR code"; }
}  // namespace

// A sighting far from where the track says the target is (a false detection elsewhere in the
// frame, or a flicker onto another object): farther than gate_l nest lengths plus three standard
// deviations of the prediction. Track units: fractions of the crop side.
bool LandingMemory::is_outlier(const FrameObservation& obs, const Decision& d) const {
  const double dist = std::hypot(d.target[0] / obs.width - track_.x(), d.target[1] / obs.height - track_.y());
  return dist > cfg_.gate_l * track_.l() + 3 * track_.position_sd();
}

void LandingMemory::accept(const FrameObservation& obs, const Decision& d, double time_s, bool restart) {
  const double x = d.target[0] / obs.width, y = d.target[1] / obs.height, l = d.l / obs.width;
  if (restart) track_.init(x, y, l);
  else track_.update(x, y, l);
  l_seen_ = l;
  seen_ = true;
  last_was_nest_ = d.nest >= 0;
  last_seen_s_ = time_s;
  outliers_in_a_row_ = 0;
}

// No usable sighting this frame: within coast_s of the last one the decision is Algorithm 1's
// d / l on the track's predicted target and length; later the target is lost, which is a deviation
// whatever houses the frame shows.
Decision LandingMemory::coast_or_lose(const FrameObservation& obs, double time_s, const Decision& frame,
                                      bool outlier) const {
  Decision D = frame;  // keeps the objects the frame showed (indices), for overlays
  D.since_seen_s = time_s - last_seen_s_;
  D.qr_in_nest = false;
  D.center_in_house = false;
  D.target[0] = static_cast<float>(track_.x() * obs.width);
  D.target[1] = static_cast<float>(track_.y() * obs.height);
  const char* what = target_word(last_was_nest_);
  char buf[256];
  if (D.since_seen_s <= cfg_.coast_s + 1e-9) {
    D.rule = Decision::Case::Coasting;
    // The size changes slowly (the descent), but its rate is noisy: the length switches between the
    // nest's and 4x the QR code's. Within a coast it stays within 25 % of the last sighting's.
    D.l = std::clamp(track_.l(), 0.75 * l_seen_, 1.25 * l_seen_) * obs.width;
    D.d = std::hypot(0.5 * obs.width - D.target[0], 0.5 * obs.height - D.target[1]);
    D.ratio = D.l > 0 ? D.d / D.l : (D.d > 0 ? INFINITY : 0.0);
    D.deviating = D.ratio > cfg_.delta;
    std::snprintf(buf, sizeof buf, "coasting (%s last seen %.1f s ago%s): predicted d/l = %.1f/%.1f = %.3f %s %.3f", what,
                  D.since_seen_s, outlier ? "; this sighting is off the track" : "", D.d, D.l, D.ratio,
                  D.deviating ? ">" : "<=", cfg_.delta);
  } else {
    D.rule = Decision::Case::TargetLost;
    D.d = D.l = D.ratio = 0;
    D.deviating = true;
    std::snprintf(buf, sizeof buf, "target lost (%s last seen %.1f s ago)", what, D.since_seen_s);
  }
  D.reason = buf;
  return D;
}

Decision LandingMemory::decide(const FrameObservation& obs, double time_s) {
  const Decision frame = aerolite::decide(obs, cfg_);
  if (cfg_.rule == WarningRule::Paper) return frame;
  // A new landing: time went backwards (a new source), or the target has been gone for so long that
  // whatever the camera sees now is not this landing any more.
  if (any_decision_ && time_s < last_time_s_) reset();
  if (seen_ && cfg_.landing_reset_after_s > 0 && time_s - last_seen_s_ > cfg_.landing_reset_after_s) reset();
  if (seen_) track_.predict(time_s - last_time_s_);
  any_decision_ = true;
  last_time_s_ = time_s;
  if (!seen_) {
    if (sees_target(frame)) accept(obs, frame, time_s, /*restart=*/true);
    return frame;  // before the first sighting: Algorithm 1 as is
  }
  const bool fresh = time_s - last_seen_s_ <= cfg_.coast_s + 1e-9;
  if (!sees_target(frame)) {
    outliers_in_a_row_ = 0;
    return coast_or_lose(obs, time_s, frame, false);
  }
  // One sighting off the track is bridged like a miss; a second one in a row is believed (the
  // track restarts on it), and so is any sighting after the track went stale.
  const bool off = fresh && is_outlier(obs, frame);
  if (off && outliers_in_a_row_ == 0) {
    ++outliers_in_a_row_;
    return coast_or_lose(obs, time_s, frame, true);
  }
  accept(obs, frame, time_s, /*restart=*/!fresh || off);
  return frame;
}

}  // namespace aerolite
