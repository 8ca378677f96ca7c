// The data of the ONNX parity test (tests/check_onnx_export.sh), weights and an input whose outputs depend
// on every part of the network:
//   onnx_parity_case --weights W.safetensors --out W2.safetensors --input X.safetensors --imgsz N [--seed S]
// W (freshly initialised, aerolite-info --save-init) has zero deformable offsets (the layer starts as a
// plain conv) and BatchNorms with statistics 0 / 1, through which the activations fade until the outputs
// are the head biases and hardly depend on the input. W2: the offset convs random (offsets of a pixel or
// two, masks spread over (0, 1)), the BN affine terms random, the conv and linear weights scaled up, and
// then every BN's running statistics set to the batch statistics of X (one forward in training mode of
// the training executor; the variance raised where the mean dominates, below), so each BN normalises what
// it sees, as a trained model's do. X: "input"
// (1,3,N,N) in [0, 1], smooth colour waves with flat rectangles and a little noise.
#include <cmath>
#include <cstdio>
#include <map>
#include <random>
#include <string>

#include "aerolite/cli.h"
#include "aerolite/train_model.h"
#include "nn/safetensors.h"

using namespace aerolite;

namespace {
bool ends_with(const std::string& s, const std::string& e) {
  return s.size() >= e.size() && s.compare(s.size() - e.size(), e.size(), e) == 0;
}
}  // namespace

int main(int argc, char** argv) {
  std::string weights, out, input;
  int imgsz = 0;
  unsigned seed = 3;
  CLI::App app{"Weights and an input for the ONNX parity test (tests/check_onnx_export.sh)", "onnx_parity_case"};
  cli::setup(app);
  app.add_option("--weights", weights, "Freshly initialised weights")->type_name("W.safetensors")->required();
  app.add_option("--out", out, "The weights to write")->type_name("W2.safetensors")->required();
  app.add_option("--input", input, "The input tensor to write")->type_name("X.safetensors")->required();
  app.add_option("--imgsz", imgsz, "Input size")->type_name("N")->required();
  app.add_option("--seed", seed, "Seed")->type_name("S");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  try {
    const nn::TensorFile wf = nn::load_safetensors(weights);
    const Graph g = build_graph(ModelConfig::from_json_text(wf.metadata.at("config"), weights));
    Weights w = load_weights(g, weights);
    std::mt19937 rng(seed);
    auto uniform = [&](double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(rng); };
    for (auto& [name, t] : w) {
      std::vector<double> v = t.to_vector();
      const double fan_in = t.dim() > 1 ? static_cast<double>(t.numel() / t.size(0)) : 1;
      if (ends_with(name, ".offset.weight")) {
        for (double& x : v) x = uniform(-2, 2) / std::sqrt(fan_in);
      } else if (ends_with(name, ".offset.bias")) {
        for (double& x : v) x = uniform(-1, 1);
      } else if (t.dim() == 4 || ends_with(name, ".fc.weight")) {
        for (double& x : v) x *= 2;  // PyTorch's init keeps a third of the variance per layer
      } else if (ends_with(name, ".bn.weight")) {
        for (double& x : v) x = uniform(0.5, 1.5);
      } else if (ends_with(name, ".bn.bias")) {
        for (double& x : v) x = uniform(-0.3, 0.3);
      } else {
        continue;
      }
      t = nn::Tensor::from_data(t.shape(), v);
    }
    const int64_t n = imgsz;
    std::vector<double> x(static_cast<size_t>(3 * n * n));
    double wave[3][3];
    for (auto& c : wave) c[0] = uniform(0.5, 3), c[1] = uniform(0.5, 3), c[2] = uniform(0, 2 * M_PI);
    double rect[6][7];
    for (auto& r : rect) {
      r[0] = uniform(0, n), r[1] = uniform(0, n);
      r[2] = r[0] + uniform(n / 16.0, n / 3.0), r[3] = r[1] + uniform(n / 16.0, n / 3.0);
      r[4] = uniform(0, 1), r[5] = uniform(0, 1), r[6] = uniform(0, 1);
    }
    for (int64_t c = 0; c < 3; ++c)
      for (int64_t i = 0; i < n; ++i)
        for (int64_t j = 0; j < n; ++j) {
          double v = 0.5 + 0.4 * std::sin(2 * M_PI * (wave[c][0] * j + wave[c][1] * i) / n + wave[c][2]);
          for (const auto& r : rect)
            if (j >= r[0] && j < r[2] && i >= r[1] && i < r[3]) v = r[4 + c];
          x[static_cast<size_t>((c * n + i) * n + j)] = std::min(1.0, std::max(0.0, v + uniform(-0.025, 0.025)));
        }
    const nn::Tensor xt = nn::Tensor::from_data({1, 3, n, n}, x).to(nn::DType::F32);

    // BN statistics: one training-mode forward updates running = (1 - m) running + m batch; solve for batch.
    std::map<std::string, std::vector<double>> before;  // copies: the model may share w's tensors
    for (const auto& [name, t] : w)
      if (ends_with(name, "running_mean") || ends_with(name, "running_var")) before[name] = t.to_vector();
    TrainModel tm(g, w);
    nn::Context ctx(1);
    tm.forward(ctx, nn::Var(xt), /*training=*/true);
    int calibrated = 0;
    std::map<std::string, std::vector<double>> stats;
    for (auto& [name, after] : tm.buffers()) {
      const std::vector<double> a = after.to_vector(), &b = before.at(name);
      std::vector<double> batch(a.size());
      for (size_t i = 0; i < a.size(); ++i) batch[i] = (a[i] - (1 - kBnMomentum) * b[i]) / kBnMomentum;
      stats[name] = batch;
    }
    // A channel whose mean is large against its spread would have BN amplify float32 rounding (of the mean's
    // size) by mean / std, and over 50 layers the outputs of two float32 executors (aerolite-infer with and
    // without its fusions, too) would differ by 1e-4 of their range: var + 4 mean^2 bounds that gain by
    // 1/2. Measured: exporter vs aerolite-infer 7e-8..7e-7 of the range at 160 (DCNv1 at 128: 4e-6..1.2e-5);
    // an exporter without the DeformConv mask, or Resize rounding instead of floor, 7e-3..0.6.
    const double k = 4;
    for (auto& [name, batch] : stats) {
      if (ends_with(name, "running_var")) {
        const std::vector<double>& mean = stats.at(name.substr(0, name.size() - 3) + "mean");
        for (size_t i = 0; i < batch.size(); ++i) batch[i] = std::max(batch[i], 0.0) + k * mean[i] * mean[i] + 1e-4;
      }
      w[name] = nn::Tensor::from_data(w.at(name).shape(), batch);
      ++calibrated;
    }
    save_weights(out, g, w);
    nn::save_safetensors(input, {{"input", xt}});
    std::fprintf(stderr, "onnx_parity_case: wrote %s (%d BN statistics from the input) and %s (1x3x%lldx%lld)\n", out.c_str(),
                 calibrated, input.c_str(), static_cast<long long>(n), static_cast<long long>(n));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "onnx_parity_case: %s\n", e.what());
    return 1;
  }
  return 0;
}
