#include "aerolite/calibrate.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <memory>

namespace aerolite {

namespace {

// What calibration gathers about one candidate's input: its range, then (percentile) a histogram of
// its values over that range.
struct InputStats {
  double lo = std::numeric_limits<double>::infinity(), hi = -std::numeric_limits<double>::infinity();
  std::vector<uint64_t> hist;
  uint64_t total = 0;

  void add_range(const float* v, int64_t n) {
    float l = static_cast<float>(lo), h = static_cast<float>(hi);
    for (int64_t i = 0; i < n; ++i) l = std::min(l, v[i]), h = std::max(h, v[i]);
    lo = l, hi = h;
  }
  void add_hist(const float* v, int64_t n) {
    const double w = (hi - lo) / CalibOptions::kBins;
    if (!(w > 0)) return;
    const double inv = 1.0 / w;
    const int last = CalibOptions::kBins - 1;
    for (int64_t i = 0; i < n; ++i)
      if (v[i] == v[i])  // not NaN
        ++hist[static_cast<size_t>(std::min(last, std::max(0, static_cast<int>((v[i] - lo) * inv))))];
    total += static_cast<uint64_t>(n);
  }
  // [the (100 - p)-th, the p-th percentile] from the histogram (bin edges), within [lo, hi]
  std::pair<double, double> percentile_range(double p) const {
    if (total == 0) return {lo, hi};
    const double w = (hi - lo) / CalibOptions::kBins;
    const double q_lo = (100.0 - p) / 100.0 * static_cast<double>(total), q_hi = p / 100.0 * static_cast<double>(total);
    double a = lo, b = hi, cum = 0;
    bool have_a = false;
    for (int i = 0; i < CalibOptions::kBins; ++i) {
      cum += static_cast<double>(hist[static_cast<size_t>(i)]);
      if (!have_a && cum > q_lo) a = lo + i * w, have_a = true;
      if (cum >= q_hi) {
        b = lo + (i + 1) * w;
        break;
      }
    }
    return {a, std::min(b, hi)};
  }
};

// Runs the n images through the float model, giving each candidate's input (contiguous) to `add`.
void calibration_pass(const InferModel& m, const std::function<nn::Tensor(int)>& image, int n, nn::Context& ctx,
                      const std::map<int, size_t>& at, const std::function<void(size_t, const float*, int64_t)>& add) {
  for (int i = 0; i < n; ++i) {
    const nn::Tensor x = image(i);
    m.run_observed(ctx, x, [&](int step, const nn::Tensor& in) {
      const auto it = at.find(step);
      if (it == at.end()) return;  // a candidate left float (a deformable or offset conv without int8_deform)
      const nn::Tensor c = in.contiguous();  // (a channel slice is a view)
      add(it->second, c.data<float>(), c.numel());
    });
  }
}

}  // namespace

QuantTable calibrate(const InferModel& m, const std::function<nn::Tensor(int)>& image, int n, const CalibOptions& opt,
                     int threads) {
  NN_CHECK(m.int8_convs() == 0, "calibrate: the model is an int8 model already (calibrate its float weights)");
  NN_CHECK(n >= 1, "calibrate: needs at least one calibration image, got " + std::to_string(n));
  NN_CHECK(opt.method == CalibMethod::MinMax || (opt.percentile > 50 && opt.percentile <= 100),
           "calibrate: percentile " + std::to_string(opt.percentile) + " must be in (50, 100]");
  std::vector<Int8Candidate> cands;
  for (const Int8Candidate& c : m.int8_candidates())
    if (opt.int8_deform || (!c.deformable && !c.offsets)) cands.push_back(c);
  std::map<int, size_t> at;
  for (size_t i = 0; i < cands.size(); ++i) at[cands[i].step] = i;
  std::vector<InputStats> stats(cands.size());
  nn::Context ctx(threads);
  calibration_pass(m, image, n, ctx, at, [&](size_t i, const float* v, int64_t k) { stats[i].add_range(v, k); });
  if (opt.method == CalibMethod::Percentile) {
    for (InputStats& s : stats) s.hist.assign(CalibOptions::kBins, 0);
    calibration_pass(m, image, n, ctx, at, [&](size_t i, const float* v, int64_t k) { stats[i].add_hist(v, k); });
  }
  QuantTable table;
  for (size_t i = 0; i < cands.size(); ++i) {
    const Int8Candidate& c = cands[i];
    NN_CHECK(std::isfinite(stats[i].lo) && std::isfinite(stats[i].hi),
             "calibrate: conv " + c.weight + " saw no finite input values");
    const auto [lo, hi] = opt.method == CalibMethod::Percentile ? stats[i].percentile_range(opt.percentile)
                                                                : std::make_pair(stats[i].lo, stats[i].hi);
    QuantConv qc;
    nn::kernels::Int8ConvWeights::quantize(c.w, &qc.q, &qc.scale);
    qc.bias = c.b.defined() ? c.b : nn::Tensor::zeros({c.w.size(0)});
    qc.input = nn::kernels::int8_quant_of_range(lo, hi);
    table[c.weight] = std::move(qc);
  }
  return table;
}

namespace {

// sum (a - b)^2 and sum (b - mean b)^2 over a tensor pair (the int8 and float outputs)
std::pair<double, double> error_and_variance(const nn::Tensor& a, const nn::Tensor& b) {
  NN_CHECK(a.shape() == b.shape(), "layer_sensitivity: int8 and float outputs differ in shape");
  const std::vector<double> x = a.to_vector(), y = b.to_vector();
  double mean = 0;
  for (double v : y) mean += v;
  mean /= static_cast<double>(std::max<size_t>(1, y.size()));
  double err = 0, var = 0;
  for (size_t i = 0; i < y.size(); ++i) err += (x[i] - y[i]) * (x[i] - y[i]), var += (y[i] - mean) * (y[i] - mean);
  return {err, var};
}

}  // namespace

std::vector<LayerSensitivity> layer_sensitivity(const Graph& g, const Weights& w, const QuantTable& table,
                                                const std::function<nn::Tensor(int)>& image, int n, int threads) {
  NN_CHECK(n >= 1, "layer_sensitivity: needs at least one image, got " + std::to_string(n));
  nn::Context ctx(threads);
  std::vector<nn::Tensor> inputs;
  std::vector<std::vector<nn::Tensor>> reference;  // the float model's outputs per image
  {
    const InferModel float_model(g, w);
    for (int i = 0; i < n; ++i) {
      inputs.push_back(image(i));
      reference.push_back(float_model.run(ctx, inputs.back()));
    }
  }
  std::vector<LayerSensitivity> out;
  for (const auto& [name, qc] : table) {
    InferOptions opt;
    opt.int8 = std::make_shared<const QuantTable>(QuantTable{{name, qc}});
    const InferModel one(g, w, opt);
    std::vector<double> err(reference[0].size(), 0.0), var(reference[0].size(), 0.0);
    for (size_t i = 0; i < inputs.size(); ++i) {
      const std::vector<nn::Tensor> y = one.run(ctx, inputs[i]);
      for (size_t o = 0; o < y.size(); ++o) {
        const auto [e, v] = error_and_variance(y[o], reference[i][o]);
        err[o] += e, var[o] += v;
      }
    }
    LayerSensitivity s{name, 0.0};
    for (size_t o = 0; o < err.size(); ++o) s.noise += var[o] > 0 ? err[o] / var[o] : 0.0;
    out.push_back(s);
  }
  std::stable_sort(out.begin(), out.end(),
                   [](const LayerSensitivity& a, const LayerSensitivity& b) { return a.noise > b.noise; });
  return out;
}

}  // namespace aerolite
