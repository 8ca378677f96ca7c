// Hot-op benchmark at AeroLite-MDNet's real shapes (benchmarks/op_shapes.json): conv2d and
// deformable conv, forward and backward, timed after warm-up (median of --iters runs).
// Prints one JSON line per (case, pass) with ms and GFLOP/s (GEMM flops: 2*B*OC*OH*OW*C/G*K*K;
// backward counts input and weight gradients, 2x forward).
//   bench_ops [--shapes FILE] [--threads T] [--iters K] [--filter SUBSTR]
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include "aerolite/cli.h"
#include "nn/kernels.h"

using namespace nn;

namespace {

template <class F>
double median_ms(int iters, F&& f) {
  f();  // warm-up (also grows the scratch arena)
  std::vector<double> t;
  for (int i = 0; i < iters; ++i) {
    auto a = std::chrono::steady_clock::now();
    f();
    auto b = std::chrono::steady_clock::now();
    t.push_back(std::chrono::duration<double, std::milli>(b - a).count());
  }
  std::sort(t.begin(), t.end());
  return t[t.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  std::string shapes = std::string(AEROLITE_BENCH_DIR) + "/op_shapes.json", filter;
  int threads = 2, iters = 5;
  CLI::App app{"Hot-op benchmark at AeroLite-MDNet's real shapes: conv2d and deformable conv, forward and backward,\n"
               "timed after warm-up (median of --iters runs); one JSON line per (case, pass) with ms and GFLOP/s.",
               "bench_ops"};
  aerolite::cli::setup(app);
  app.add_option("--shapes", shapes, "The cases (benchmarks/op_shapes.json)")->type_name("FILE");
  app.add_option("--threads", threads, "Threads")->type_name("T")->check(CLI::PositiveNumber);
  app.add_option("--iters", iters, "Timed runs per case and pass")->type_name("K")->check(CLI::PositiveNumber);
  app.add_option("--filter", filter, "Only the cases whose name contains SUBSTR")->type_name("SUBSTR");
  if (auto rc = aerolite::cli::parse(app, argc, argv)) return *rc;
  std::ifstream in(shapes);
  if (!in) {
    std::cerr << "bench_ops: cannot open " << shapes << "\n";
    return 1;
  }
  nlohmann::json cfg = nlohmann::json::parse(in);
  Context ctx(threads, 42);
  for (const auto& c : cfg["cases"]) {
    const std::string name = c["name"], op = c["op"];
    if (!filter.empty() && name.find(filter) == std::string::npos) continue;
    const int64_t B = c["B"], C = c["C"], H = c["H"], W = c["W"], OC = c["OC"], k = c["k"], s = c["s"], p = c["p"];
    const int64_t OH = (H + 2 * p - k) / s + 1, OW = (W + 2 * p - k) / s + 1;
    const double gflop = 2.0 * B * OC * OH * OW * C * k * k / 1e9;
    Tensor x = ctx.randn({B, C, H, W}), w = ctx.randn({OC, C, k, k}, DType::F32, 0.1);
    Tensor gy = ctx.randn({B, OC, OH, OW});
    double fwd = 0, bwd = 0;
    if (op == "conv2d") {
      Conv2dParams cp;
      cp.stride = {s, s};
      cp.padding = {p, p};
      fwd = median_ms(iters, [&] { kernels::conv2d(ctx, x, w, Tensor(), cp); });
      bwd = median_ms(iters, [&] { kernels::conv2d_backward(ctx, x, w, gy, cp, true, true, false); });
    } else {
      DeformConv2dParams dp;
      dp.stride = {s, s};
      dp.padding = {p, p};
      Tensor off = ctx.randn({B, 2 * k * k, OH, OW}, DType::F32, 0.5);
      Tensor mask = ctx.uniform({B, k * k, OH, OW}, 0, 1);
      fwd = median_ms(iters, [&] { kernels::deform_conv2d(ctx, x, off, mask, w, Tensor(), dp); });
      bwd = median_ms(iters, [&] { kernels::deform_conv2d_backward(ctx, x, off, mask, w, gy, dp, false); });
    }
    for (int pass = 0; pass < 2; ++pass) {
      const double ms = pass ? bwd : fwd, fl = pass ? 2 * gflop : gflop;
      nlohmann::json j = {{"impl", "aerolite"}, {"name", name}, {"op", op}, {"pass", pass ? "backward" : "forward"},
                          {"threads", threads}, {"ms", ms}, {"gflops", fl / (ms / 1e3)}};
      std::cout << j.dump() << std::endl;
    }
  }
  return 0;
}
