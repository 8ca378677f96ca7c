// Rasterises a World through a Camera: ground homography warp, painter's algorithm over the
// projected 3D polygons, then per-pixel detail, lighting, fog, rain, motion blur and sensor noise.
#pragma once

#include "aerolite/synth/world.h"

#include <opencv2/core.hpp>

namespace aerolite::synth {

struct FrameEffects {
  uint64_t seed = 0;             // noise pattern and rain streaks of this frame
  uint64_t persistent_seed = 0;  // lens drops (constant over a video)
  cv::Point2d blur{0, 0};        // motion blur vector (pixels, full length)
};

// Per-thread scratch buffers; render() is deterministic for a given world, camera and effects.
class Renderer {
 public:
  void render(const World& w, const Camera& cam, const FrameEffects& fx, cv::Mat& out);

 private:
  void draw_faces(const World& w, const Camera& cam);
  void shade_pixels(const World& w, const Camera& cam);
  void apply_rain(const World& w, const Camera& cam, const FrameEffects& fx);
  void apply_motion_blur(cv::Point2d b);
  void apply_glare(const World& w, const Camera& cam);
  void apply_defocus(double radius_px);
  void finish(const World& w, const Camera& cam, const FrameEffects& fx, cv::Mat& out);
  cv::Mat color_, hmap_, mat_, tmp_, mask_, shadow_, f32_, acc_;
};

}  // namespace aerolite::synth
