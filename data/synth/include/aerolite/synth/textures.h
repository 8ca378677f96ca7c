// Procedural textures: value-noise fBm, periodic detail tiles, ground, roofs, nest lids, panels.
#pragma once

#include "aerolite/synth/rng.h"
#include "aerolite/synth/world.h"

#include <opencv2/core.hpp>

namespace aerolite::synth {

// Value-noise fBm, CV_32F, values around [0, 1] (mean 0.5). cell_px: size of the coarsest cell.
cv::Mat fbm(cv::Size size, double cell_px, int octaves, double persistence, Rng& rng);

// Periodic (tileable) 1/f^beta noise, n x n, CV_32F normalised to mean 0, std 1.
cv::Mat periodic_noise(int n, double beta, uint64_t seed);

// Builds a mip chain (sizes are rounded up to multiples of 2^(levels-1) first).
Texture make_texture(const cv::Mat& img, double mpp, int max_levels = 6);

// The ground texture of a world: base materials, fields, parking lots, roads, pads, stains.
cv::Mat render_ground_texture(const World& w, double x0, double y1, double mpp, cv::Size size, Rng& rng);

// Roof texture for a house (one image used by all its roof planes), size in texels.
cv::Mat render_roof_texture(const HouseModel& h, cv::Size size, double mpp, Rng& rng);
// Multiplies stains and grain of relative strength `amount` (0: nothing, no random draws) into a
// roof texture of `mpp` metres per texel (World::roof_grime).
void add_roof_grime(cv::Mat& img, double mpp, float amount, Rng& rng);

// Nest lid: white, faint noise and dirt (the original look).
cv::Mat render_lid_texture(cv::Size size, Rng& rng);
// The top of a nest of any design / colour / weathering (size in texels of `mpp` metres; texture x
// along the nest's length): the lid, or a deck inside a frame (open: dark mat; pad: border stripe;
// hangar: ribbed retracted roof halves around a landing plate).
cv::Mat render_nest_top(const NestModel& n, cv::Size size, double mpp, Rng& rng);

// One solar panel (cells, busbars, frame), the long side horizontal.
cv::Mat render_panel_texture(Rng& rng);

// Corrugated side/top of a container.
cv::Mat render_ribbed_texture(cv::Size size, const cv::Vec3f& color, double period_px, Rng& rng);

}  // namespace aerolite::synth
