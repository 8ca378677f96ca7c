// Post-training quantization of a float model (aerolite-quantize): the int8 candidates' weights
// per output channel from their BN-folded float weights, their inputs' u8 ranges from calibration
// images run through the float model (aerolite/quant.h has the scheme and the file).
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "aerolite/infer_model.h"
#include "aerolite/quant.h"

namespace aerolite {

enum class CalibMethod { MinMax, Percentile };

struct CalibOptions {
  CalibMethod method = CalibMethod::MinMax;
  // Percentile: each input's range is [the (100 - p)-th, the p-th percentile] of its values over all
  // calibration images (a histogram of kBins bins over the min-max range of a first pass).
  double percentile = 99.99;
  // The deformable convs' GEMMs and the convs predicting their offsets and masks on int8 too (the
  // sampling stays float either way). Off by default: on the single-look model, with every candidate on
  // int8, it cost 1.7 points of equal per-frame decisions; with the sensitivity pass (--keep-float) on
  // the randomized model it cost none (docs/PERFORMANCE.md).
  bool int8_deform = false;
  static constexpr int kBins = 2048;
};

// image(i), i < n: the i-th calibration image, (1,3,H,W) float in [0,1] as the model runs it.
// Percentile asks for every image twice (min-max pass, then the histogram). threads: the kernels'.
QuantTable calibrate(const InferModel& float_model, const std::function<nn::Tensor(int)>& image, int n,
                     const CalibOptions& opt, int threads);

// How much one table entry alone moves the model's outputs: that conv on int8, every other float.
// noise: over the outputs (det.*, seg) and images, sum ||y_int8 - y||^2 / sum ||y - mean(y)||^2 of
// each output tensor, added over the outputs (the inverse signal-to-quantization-noise ratio).
struct LayerSensitivity {
  std::string weight;  // the conv's weight name (the table's key)
  double noise = 0;
};
// Every entry of `table` (a float model's graph g and weights w), on images 0..n-1, sorted from the
// most sensitive. aerolite-quantize --keep-float N leaves the first N float.
std::vector<LayerSensitivity> layer_sensitivity(const Graph& g, const Weights& w, const QuantTable& table,
                                                const std::function<nn::Tensor(int)>& image, int n, int threads);

}  // namespace aerolite
