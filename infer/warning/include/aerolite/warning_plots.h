// Pictures of the warning metrics (OpenCV; part of aerolite_stream): the per-stage comparison of
// the paper's Fig. "stage_compare" and a timeline per landing. Written atomically.
#pragma once

#include <string>
#include <vector>

#include "aerolite/warning_metrics.h"

namespace aerolite {

// Bars per stage P1..P5 and overall: ACC and FPR (left panel, %), AWD (right panel, seconds).
void plot_stage_compare(const std::string& path, const WarningMetrics& m, const std::string& title);

// One row per landing: ground truth deviating (top band), predicted deviating (bottom band),
// the true onset (black line) and the alerts (red triangles), over the landing's time axis.
void plot_timelines(const std::string& path, const std::vector<LandingRecord>& landings);

}  // namespace aerolite
