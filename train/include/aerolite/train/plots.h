// PNG plots a person looks at after a run: curves per epoch, PR curves, confusion matrix, and
// validation images with predictions. Drawn with OpenCV, written atomically.
#pragma once

#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "aerolite/plot_axis.h"  // nice_ticks, write_png_atomic (shared with the warning plots)
#include "aerolite/train/metrics.h"
#include "aerolite/train/validator.h"

namespace aerolite {

struct Series {
  std::string name;
  std::vector<double> x, y;
};
struct Panel {
  std::string title;
  std::vector<Series> series;
};

// A grid of line-plot panels (cols per row), e.g. results.png.
void plot_panels(const std::string& path, const std::vector<Panel>& panels, int cols = 5);
void plot_pr_curves(const std::string& path, const ApResult& ap, const std::vector<std::string>& names);
void plot_confusion(const std::string& path, const ConfusionMatrix& cm, const std::vector<std::string>& names);
// Predictions (boxes with class and score, predicted masks tinted) next to the labels.
void plot_val_images(const std::string& path, const std::vector<ValImage>& images, const std::vector<std::string>& names);

}  // namespace aerolite
