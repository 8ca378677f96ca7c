#include "aerolite/synth/world.h"

#include <cmath>

namespace aerolite::synth {

const char* lighting_name(Lighting l) {
  switch (l) {
    case Lighting::Day: return "day";
    case Lighting::Overcast: return "overcast";
    case Lighting::LowLight: return "low";
    case Lighting::Night: return "night";
  }
  return "day";
}

bool parse_lighting(const std::string& s, Lighting& out) {
  if (s == "day") out = Lighting::Day;
  else if (s == "overcast") out = Lighting::Overcast;
  else if (s == "low" || s == "lowlight" || s == "low-light") out = Lighting::LowLight;
  else if (s == "night") out = Lighting::Night;
  else return false;
  return true;
}

const char* scene_name(SceneType t) {
  switch (t) {
    case SceneType::Urban: return "urban";
    case SceneType::Suburban: return "suburban";
    case SceneType::Industrial: return "industrial";
    case SceneType::Rural: return "rural";
  }
  return "urban";
}

namespace {
// Camera family: colour pipeline and optics errors of cheap and varied drone cameras.
void sample_camera_family(Conditions& c, Rng& rng) {
  const double t = rng.normal_clip(0, 0.07, -0.18, 0.18);  // colour temperature error
  c.white_balance = cv::Vec3f(static_cast<float>(1 - t), static_cast<float>(rng.uniform(0.97, 1.03)), static_cast<float>(1 + t));
  c.gamma = rng.uniform(0.8, 1.25);
  c.saturation *= rng.uniform(0.7, 1.35);
  c.vignette = rng.uniform(0.05, 0.45);
  c.noise_read *= rng.uniform(0.6, 2.0);
  c.noise_shot *= rng.uniform(0.6, 2.0);
  c.jpeg_quality = rng.integer(45, 95);
  if (rng.chance(0.15)) c.defocus_px = rng.uniform(1.0, 3.5);
  if (rng.chance(0.15)) {
    c.rolling_amp = rng.uniform(0.02, 0.08);
    c.rolling_period = rng.uniform(0.05, 0.4);
    c.rolling_phase = rng.uniform(0, 2 * kPi);
  }
  if (rng.chance(0.3)) c.rolling_ramp = rng.normal_clip(0, 0.08, -0.2, 0.2);
}
}  // namespace

Conditions sample_conditions(Rng& rng, const std::string& forced, int rain, int fog, int blur, const LookOptions& look) {
  Conditions c;
  // Weather first: rain rarely comes with bright sun.
  c.rain = rain < 0 ? rng.chance(0.14) : rain == 1;
  c.fog = fog < 0 ? rng.chance(0.12) : fog == 1;
  if (!forced.empty()) {
    parse_lighting(forced, c.lighting);
  } else {
    std::vector<double> w = {0.42, 0.25, 0.15, 0.18};
    if (c.rain) w = {0.05, 0.55, 0.2, 0.2};
    c.lighting = static_cast<Lighting>(rng.weighted(w));
  }
  c.sun_azimuth = rng.uniform(0, 2 * kPi);
  c.psf_sigma = rng.uniform(0.45, 0.85);
  c.vignette = rng.uniform(0.08, 0.3);
  c.jpeg_quality = rng.integer(86, 95);
  switch (c.lighting) {
    case Lighting::Day:
      c.sun_elevation = deg2rad(rng.uniform(32, 78));
      c.gain = rng.uniform(0.95, 1.12);
      c.tint = cv::Vec3f(static_cast<float>(rng.uniform(0.93, 1.0)), 1.f, static_cast<float>(rng.uniform(1.0, 1.06)));
      c.saturation = rng.uniform(0.95, 1.2);
      c.contrast = rng.uniform(1.0, 1.12);
      c.shadow_strength = rng.uniform(0.38, 0.55);
      c.noise_read = rng.uniform(0.8, 2.0);
      c.noise_shot = rng.uniform(0.01, 0.03);
      c.exposure_time = rng.uniform(1.0 / 1500, 1.0 / 300);
      break;
    case Lighting::Overcast:
      c.sun_elevation = deg2rad(rng.uniform(45, 80));
      c.gain = rng.uniform(0.72, 0.92);
      c.tint = cv::Vec3f(static_cast<float>(rng.uniform(1.0, 1.07)), 1.f, static_cast<float>(rng.uniform(0.92, 0.99)));
      c.saturation = rng.uniform(0.55, 0.8);
      c.contrast = rng.uniform(0.82, 0.95);
      c.shadow_strength = rng.uniform(0.08, 0.2);
      c.shadow_blur = rng.uniform(0.6, 1.5);
      c.noise_read = rng.uniform(1.5, 3.0);
      c.noise_shot = rng.uniform(0.02, 0.05);
      c.exposure_time = rng.uniform(1.0 / 500, 1.0 / 120);
      break;
    case Lighting::LowLight:
      c.sun_elevation = deg2rad(rng.uniform(5, 16));
      c.gain = rng.uniform(0.3, 0.5);
      if (rng.chance(0.5))
        c.tint = cv::Vec3f(static_cast<float>(rng.uniform(0.7, 0.85)), static_cast<float>(rng.uniform(0.88, 0.95)), 1.1f);
      else
        c.tint = cv::Vec3f(1.15f, static_cast<float>(rng.uniform(0.95, 1.0)), static_cast<float>(rng.uniform(0.78, 0.88)));
      c.saturation = rng.uniform(0.55, 0.85);
      c.contrast = rng.uniform(0.85, 1.0);
      c.shadow_strength = rng.uniform(0.15, 0.32);
      c.shadow_blur = rng.uniform(0.2, 0.6);
      c.streetlights = rng.chance(0.4);
      c.noise_read = rng.uniform(2.5, 5.5);
      c.noise_shot = rng.uniform(0.05, 0.12);
      c.exposure_time = rng.uniform(1.0 / 90, 1.0 / 30);
      break;
    case Lighting::Night:
      c.sun_elevation = deg2rad(60);
      c.gain = rng.uniform(0.8, 1.3);  // auto exposure target
      c.ambient = rng.uniform(0.03, 0.09);
      c.ambient_tint = cv::Vec3f(static_cast<float>(rng.uniform(1.1, 1.35)), 1.f, static_cast<float>(rng.uniform(0.75, 0.9)));
      c.tint = cv::Vec3f(1, 1, 1);
      c.saturation = rng.uniform(0.6, 0.9);
      c.contrast = 1.0;
      c.shadow_strength = 0;
      c.floodlight = true;
      c.streetlights = rng.chance(0.6);
      c.downlight = rng.chance(0.5);
      c.noise_read = rng.uniform(3.5, 8.0);
      c.noise_shot = rng.uniform(0.08, 0.2);
      c.exposure_time = rng.uniform(1.0 / 50, 1.0 / 20);
      break;
  }
  if (c.rain) {
    c.rain_density = rng.uniform(300, 1400);
    c.rain_alpha = rng.uniform(0.12, 0.3);
    c.wet = true;
    c.lens_drops = rng.integer(0, 4);
    c.contrast *= 0.93;
    if (!c.fog) c.fog_visibility = rng.uniform(250, 600);  // rain haze
  }
  if (c.fog) c.fog_visibility = rng.uniform(35, 160);
  switch (c.lighting) {
    case Lighting::Day: c.fog_color = cv::Vec3f(212, 210, 205); break;
    case Lighting::Overcast: c.fog_color = cv::Vec3f(196, 192, 186); break;
    case Lighting::LowLight: c.fog_color = cv::Vec3f(120, 118, 120); break;
    case Lighting::Night: c.fog_color = cv::Vec3f(30, 30, 34); break;
  }
  const bool blurred = blur < 0 ? rng.chance(0.15) : blur == 1;
  if (blurred) {
    c.blur_px = rng.uniform(3, 24);
    c.blur_angle = rng.uniform(0, kPi);
  }
  c.jitter_blur_px = c.lighting == Lighting::Night || c.lighting == Lighting::LowLight ? rng.uniform(0, 2.5) : 0;
  if (look.on(Family::Camera)) {
    // Own stream, forked without advancing `rng`: switching the camera family leaves the scene,
    // the trajectory and everything else drawn from `rng` unchanged.
    Rng fork = rng;
    Rng cam(mix_seed(fork.next(), 0xCA3E7A));
    sample_camera_family(c, cam);
  }
  return c;
}

}  // namespace aerolite::synth
