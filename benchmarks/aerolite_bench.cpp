// aerolite-bench: times this project's forward pass (inference path, BN fused) or full training
// step (forward, losses, backward, Adam) on random input after warm-up, and ends with one JSON line:
//   {"task":"infer","imgsz":640,"batch":1,"threads":2,"ms_per_iter":...,"img_per_s":...,"peak_rss_mb":...}
//   aerolite-bench infer|train [--imgsz N] [--batch B] [--threads T] [--iters K] [--cfg CFG] [--weights W]
//   aerolite-bench peak [--threads T]      measured FP32 FMA peak: {"task":"peak","gflops":...}
//   aerolite-bench infer --profile ...     also a table per layer kind (best time of each graph node
//                                          over the iterations, its GFLOP/s and share of the FMA peak)
// The infer/train line also carries the model's floating-point work per iteration (gflop_per_iter,
// conv_gflop_per_iter: the convolutions alone, deformable included) and the rate achieved on it.
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <cmath>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "aerolite/cli.h"
#include "aerolite/infer_model.h"
#include "aerolite/weights.h"
#include "fma_peak.h"
#include "aerolite/train/comm.h"
#include "aerolite/train/distributed.h"
#include "aerolite/train/loss.h"
#include "aerolite/train_model.h"
#include "nn/alloc_tuning.h"
#include "nn/omp_wait.h"
#include "nn/optim.h"

using namespace aerolite;

namespace {
bool is_conv(NodeKind k) {
  return k == NodeKind::ConvBnAct || k == NodeKind::ConvBias || k == NodeKind::DeformBnAct;
}

// The layer kinds of the profile table: convs by kernel and stride, the rest by node kind.
std::string profile_kind(const Node& n) {
  switch (n.kind) {
    case NodeKind::ConvBnAct:
      return "conv " + std::to_string(n.k) + "x" + std::to_string(n.k) + " s" + std::to_string(n.s) + " + SiLU";
    case NodeKind::ConvBias: return "head conv 1x1 + bias";
    case NodeKind::DeformBnAct: return "deformable conv (offsets, sampling, GEMM)";
    case NodeKind::ChannelAttn: return "channel attention";
    case NodeKind::SpatialAttn: return "spatial attention";
    case NodeKind::MaxPool: return "max pool (SPPF)";
    case NodeKind::Upsample:
    case NodeKind::Concat:
    case NodeKind::Add: return "upsample / concat / add";
    default: break;  // a block kind without a label of its own here: its name
  }
  return node_kind_name(n.kind);
}

// best_ms: per graph node, the best time over the iterations.
void print_profile(const Graph& g, const std::vector<nn::Shape>& shapes, const std::vector<double>& best_ms,
                   const std::vector<double>& flops, double peak_gflops, int threads, int top) {
  struct Row {
    std::string kind;
    int nodes = 0;
    double ms = 0, gflop = 0;
  };
  std::vector<Row> rows;
  double total_ms = 0, total_gflop = 0;
  for (size_t i = 0; i < g.nodes.size(); ++i) {
    if (g.nodes[i].kind == NodeKind::Input) continue;
    const std::string kind = profile_kind(g.nodes[i]);
    auto it = std::find_if(rows.begin(), rows.end(), [&](const Row& r) { return r.kind == kind; });
    if (it == rows.end()) it = rows.insert(rows.end(), Row{kind});
    it->nodes += 1, it->ms += best_ms[i], it->gflop += flops[i] * 1e-9;
    total_ms += best_ms[i], total_gflop += flops[i] * 1e-9;
  }
  std::sort(rows.begin(), rows.end(), [](const Row& a, const Row& b) { return a.ms > b.ms; });
  std::printf("\nProfile, %d thread%s (best time of each graph node over the iterations; FMA peak %.1f GFLOP/s):\n\n",
              threads, threads == 1 ? "" : "s", peak_gflops);
  std::printf("| layer kind | nodes | ms | %% of time | GFLOP | GFLOP/s | %% FMA peak |\n|---|---:|---:|---:|---:|---:|---:|\n");
  for (const Row& r : rows)
    std::printf("| %s | %d | %.2f | %.1f %% | %.3f | %.1f | %.1f %% |\n", r.kind.c_str(), r.nodes, r.ms,
                100.0 * r.ms / total_ms, r.gflop, r.ms > 0 ? r.gflop / (r.ms * 1e-3) : 0.0,
                r.ms > 0 ? 100.0 * r.gflop / (r.ms * 1e-3) / peak_gflops : 0.0);
  std::printf("| **all** | %zu | %.2f | 100 %% | %.3f | %.1f | %.1f %% |\n\n", g.nodes.size() - 1, total_ms, total_gflop,
              total_gflop / (total_ms * 1e-3), 100.0 * total_gflop / (total_ms * 1e-3) / peak_gflops);
  double conv_ms = 0, conv_gflop = 0;
  for (size_t i = 1; i < g.nodes.size(); ++i)
    if (is_conv(g.nodes[i].kind)) conv_ms += best_ms[i], conv_gflop += flops[i] * 1e-9;
  std::printf("Convolutions (deformable included): %.1f ms of %.1f (%.0f %%), %.1f GFLOP/s = %.1f %% of the FMA peak on "
              "their own; the memory-bound rest (attention, upsampling, concat, adds, pooling): %.1f ms (%.0f %%).\n\n",
              conv_ms, total_ms, 100.0 * conv_ms / total_ms, conv_gflop / (conv_ms * 1e-3),
              100.0 * conv_gflop / (conv_ms * 1e-3) / peak_gflops, total_ms - conv_ms, 100.0 * (total_ms - conv_ms) / total_ms);
  // The slowest nodes, with their shapes: where a kernel falls short of the peak.
  std::vector<size_t> order;
  for (size_t i = 1; i < g.nodes.size(); ++i) order.push_back(i);
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return best_ms[a] > best_ms[b]; });
  order.resize(std::min<size_t>(order.size(), static_cast<size_t>(std::max(top, 0))));
  std::printf("The %zu slowest nodes:\n\n| node | kind | input -> output | ms | GFLOP/s | %% FMA peak |\n|---|---|---|---:|---:|---:|\n", order.size());
  auto shape_str = [](const nn::Shape& s) {
    std::string r;
    for (size_t d = 1; d < s.size(); ++d) r += (d > 1 ? "x" : "") + std::to_string(s[d]);
    return r;
  };
  for (size_t i : order) {
    const Node& n = g.nodes[i];
    const double gf = flops[i] * 1e-9 / (best_ms[i] * 1e-3);
    const std::string name = n.name.empty() ? "#" + std::to_string(i) + " " + node_kind_name(n.kind) : n.name;
    std::printf("| %s | %s | %s -> %s | %.2f | %.1f | %.1f %% |\n", name.c_str(), profile_kind(n).c_str(),
                shape_str(shapes[n.inputs.empty() ? 0 : n.inputs[0]]).c_str(), shape_str(shapes[i]).c_str(), best_ms[i],
                gf, 100.0 * gf / peak_gflops);
  }
  std::printf("\n");
}

// The training step by part: forward per layer kind (node_ms summed over the measured steps), the
// losses, backward per op (the tape's profile) and the optimiser, as ms per step and share.
void print_train_profile(const Graph& g, const std::vector<double>& node_ms, double loss_ms, const nn::TapeProfile& tp,
                         double opt_ms, int steps, int threads) {
  struct Row {
    std::string part, what;
    double ms;
  };
  std::vector<Row> rows;
  for (size_t i = 0; i < g.nodes.size(); ++i) {
    if (g.nodes[i].kind == NodeKind::Input) continue;
    const std::string kind = profile_kind(g.nodes[i]);
    auto it = std::find_if(rows.begin(), rows.end(), [&](const Row& r) { return r.what == kind; });
    if (it == rows.end()) it = rows.insert(rows.end(), Row{"forward", kind, 0});
    it->ms += node_ms[i] / steps;
  }
  rows.push_back({"losses", "detection + segmentation losses (forward)", loss_ms / steps});
  for (int op = 0; op < nn::kOpCount; ++op)
    if (tp.calls[op] > 0)
      rows.push_back({"backward", std::string(nn::op_name(nn::OpId(op))) + " (" +
                                      std::to_string(tp.calls[op] / steps) + " per step)",
                      tp.ms[op] / steps});
  rows.push_back({"optimiser", "Adam step + zero_grad", opt_ms / steps});
  double total = 0;
  for (const Row& r : rows) total += r.ms;
  std::stable_sort(rows.begin(), rows.end(), [](const Row& a, const Row& b) { return a.ms > b.ms; });
  std::printf("\nTraining step profile, %d thread%s (mean of %d steps; forward by layer kind, backward by op):\n\n",
              threads, threads == 1 ? "" : "s", steps);
  std::printf("| part | layer kind / op | ms per step | %% of step |\n|---|---|---:|---:|\n");
  for (const Row& r : rows)
    if (r.ms >= 0.05) std::printf("| %s | %s | %.1f | %.1f %% |\n", r.part.c_str(), r.what.c_str(), r.ms, 100.0 * r.ms / total);
  for (const char* part : {"forward", "losses", "backward", "optimiser"}) {
    double ms = 0;
    for (const Row& r : rows)
      if (r.part == part) ms += r.ms;
    std::printf("| **%s** | | **%.1f** | **%.1f %%** |\n", part, ms, 100.0 * ms / total);
  }
  std::printf("\n");
}

double peak_rss_mb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_maxrss / 1024.0;  // kilobytes on Linux
}

// One synthetic batch of n images: uniform pixels, a few boxes per image and random masks, so that the
// losses do their full work.
struct SyntheticBatch {
  nn::Tensor x, targets, masks;
};
SyntheticBatch synthetic_batch(nn::Context& ctx, int n, int nc, int imgsz) {
  SyntheticBatch b;
  b.x = ctx.uniform({n, 3, imgsz, imgsz}, 0, 1);
  std::vector<double> t;
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < 4; ++k) t.insert(t.end(), {double(i), double(k % nc), 0.2 + 0.2 * k, 0.5, 0.1 + 0.05 * k, 0.08 + 0.04 * k});
  b.targets = nn::Tensor::from_data({n * 4, 6}, t).to(nn::DType::F32);
  b.masks = ctx.uniform({n, nc, imgsz, imgsz}, 0, 1);
  for (int64_t i = 0; i < b.masks.numel(); ++i) b.masks.data<float>()[i] = b.masks.data<float>()[i] > 0.8f;
  return b;
}

// The training step as aerolite-train runs it: forward, losses, backward, Adam. With replicas R > 1,
// R threads of threads / R threads each, each its own Context, model copy and Adam on batch / R images,
// the gradients summed over them before the step (aerolite-train --replicas, the same GradReducer).
struct TrainBench {
  const Graph& g;
  const ModelConfig& cfg;
  const Weights& w;
  int imgsz, batch, threads, replicas, iters;
  std::string precision;
  bool profile;
};

// Rank 0's milliseconds per step (the gradient sum makes every rank wait for the slowest), after one
// warm-up step.
std::vector<double> time_train_steps(const TrainBench& tb) {
  const int R = tb.replicas, sub = tb.batch / R;
  std::vector<std::unique_ptr<ReplicaComm>> comms = thread_comms(R);
  std::vector<double> times;
  auto since = [](std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
  };
  auto replica = [&](int r) {
    nn::GradContext ctx(tb.threads / R, 1 + static_cast<uint64_t>(r));
    if (tb.precision == "bf16") ctx.set_gemm_precision(nn::GemmPrecision::BF16);
    Weights own;  // each replica steps its own copy of the weights
    for (const auto& [k, t] : tb.w) own[k] = t.clone();
    TrainModel m(tb.g, own);
    std::vector<nn::Var> ps;
    for (auto& [n, v] : m.parameters()) ps.push_back(v);
    nn::Adam opt(ps, 1e-3, 0.937, 0.999);
    opt.set_threads(tb.threads / R);  // as aerolite-train sets it
    std::unique_ptr<GradReducer> reducer;
    if (R > 1) reducer = std::make_unique<GradReducer>(*comms[static_cast<size_t>(r)], ps, int64_t(4) << 20);
    const SyntheticBatch sb = synthetic_batch(ctx, sub, tb.cfg.nc, tb.imgsz);
    const nn::Tensor &x = sb.x, &targets = sb.targets, &masks = sb.masks;
    std::vector<double> node_ms, node_sum(tb.g.nodes.size(), 0.0);
    nn::TapeProfile tape_prof;
    double loss_sum = 0, opt_sum = 0;
    for (int it = 0; it < tb.iters + 1; ++it) {
      const bool prof = tb.profile && it > 0;  // the first step is warm-up
      ctx.tape()->set_profile(prof ? &tape_prof : nullptr);
      const auto t0 = std::chrono::steady_clock::now();
      auto outs = m.forward(ctx, nn::Var(x), true, prof ? &node_ms : nullptr);
      const double t_fwd = since(t0);
      TotalLoss L = total_loss(ctx, outs, targets, masks, tb.cfg, tb.imgsz);
      const double t_loss = since(t0) - t_fwd;
      ctx.backward(L.total);
      if (reducer) reducer->sum_grads();
      const double t_bwd = since(t0) - t_fwd - t_loss;
      if (reducer && it == 0) reducer->reset_stats();  // the warm-up step's sum is not counted
      opt.step();
      opt.zero_grad();
      const double ms = since(t0);
      if (r != 0) continue;
      if (prof) {
        for (size_t i = 0; i < node_ms.size(); ++i) node_sum[i] += node_ms[i];
        loss_sum += t_loss, opt_sum += ms - t_fwd - t_loss - t_bwd;
      }
      if (it) times.push_back(ms);
      std::fprintf(stderr, "iter %d: %.1f ms (forward %.0f, losses %.0f, backward%s %.0f, Adam %.0f; loss %.4f)\n", it, ms,
                   t_fwd, t_loss, R > 1 ? " and gradient sum" : "", t_bwd, ms - t_fwd - t_loss - t_bwd, L.total.item());
    }
    ctx.tape()->set_profile(nullptr);
    if (reducer && r == 0 && reducer->calls() > 0)
      std::fprintf(stderr, "gradient sum: %.1f ms a step, %.1f ms of it waiting for the other replicas\n",
                   1e3 * reducer->seconds() / reducer->calls(), 1e3 * reducer->wait_seconds() / reducer->calls());
    if (tb.profile && r == 0) print_train_profile(tb.g, node_sum, loss_sum, tape_prof, opt_sum, tb.iters, tb.threads);
  };
  run_ranks(comms, replica);  // a replica that throws stops the others at their next gradient sum
  return times;
}

// --grad-error: the same batch's gradient in fp32 and in bf16 precision from the same weights, per
// parameter tensor the relative error ||g_bf16 - g_fp32|| / ||g_fp32|| (float64 sums), the largest first:
// what bf16 does to the step, layer by layer (a layer far above the others would be a defect, not rounding).
// The control column: fp32 on the input rounded to bf16 (a perturbation of 2^-9 relative, of the input
// alone): how much any perturbation of that size moves this network's gradient (large at random
// initialisation: deep random nets amplify it).
void print_grad_error(const TrainBench& tb, int top) {
  std::map<std::string, std::vector<float>> grads[3];
  std::vector<std::vector<float>> outputs[3];  // the model's outputs (det.0-2, seg), training mode
  double losses[3] = {0, 0, 0};
  for (int pass = 0; pass < 3; ++pass) {
    nn::GradContext ctx(tb.threads, 1);
    if (pass == 1) ctx.set_gemm_precision(nn::GemmPrecision::BF16);
    Weights own;
    for (const auto& [k, t] : tb.w) own[k] = t.clone();
    TrainModel m(tb.g, own);
    nn::GradContext data(1, 7);  // the same input and targets for every pass
    SyntheticBatch sb = synthetic_batch(data, tb.batch, tb.cfg.nc, tb.imgsz);
    nn::Tensor &x = sb.x, &targets = sb.targets, &masks = sb.masks;
    if (pass == 2)
      for (int64_t i = 0; i < x.numel(); ++i) {
        float& v = x.data<float>()[i];
        const uint32_t u = static_cast<uint32_t>(nn::bf16_round(v)) << 16;
        std::memcpy(&v, &u, sizeof v);
      }
    auto outs = m.forward(ctx, nn::Var(x), true);
    for (const nn::Var& o : outs) {
      const nn::Tensor oc = o.value().contiguous();
      outputs[pass].emplace_back(oc.data<float>(), oc.data<float>() + oc.numel());
    }
    TotalLoss L = total_loss(ctx, outs, targets, masks, tb.cfg, tb.imgsz);
    losses[pass] = L.total.item();
    ctx.backward(L.total);
    for (auto& [name, v] : m.parameters()) {
      if (!v.grad().defined()) continue;
      const nn::Tensor gc = v.grad().contiguous();
      grads[pass][name].assign(gc.data<float>(), gc.data<float>() + gc.numel());
    }
  }
  struct Row {
    std::string name;
    double rel[2];  // bf16, control
    int64_t n;
  };
  std::vector<Row> rows;
  double num[2] = {0, 0}, den = 0;
  auto err = [](const std::vector<float>& a, const std::vector<float>& ref, double* d, double* r) {
    *d = 0, *r = 0;
    for (size_t i = 0; i < ref.size(); ++i) *d += (double(a[i]) - ref[i]) * (double(a[i]) - ref[i]), *r += double(ref[i]) * ref[i];
  };
  for (const auto& [name, g32] : grads[0]) {
    Row row{name, {0, 0}, static_cast<int64_t>(g32.size())};
    double r = 0;
    for (int j = 0; j < 2; ++j) {
      double d = 0;
      err(grads[1 + j].at(name), g32, &d, &r);
      num[j] += d;
      row.rel[j] = r > 0 ? std::sqrt(d / r) : (d > 0 ? INFINITY : 0.0);
    }
    den += r;
    rows.push_back(row);
  }
  std::sort(rows.begin(), rows.end(), [](const Row& a, const Row& b) { return a.rel[0] > b.rel[0]; });
  auto median = [&](int j) {
    std::vector<double> v;
    for (const Row& r : rows) v.push_back(r.rel[j]);
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
  };
  std::printf("bf16 vs fp32 gradient of one batch (%d x %dx%d, the same weights), %zu tensors; loss fp32 %.6f, bf16 %.6f, "
              "control %.6f\n",
              tb.batch, tb.imgsz, tb.imgsz, rows.size(), losses[0], losses[1], losses[2]);
  std::printf("relative error over all parameters: bf16 %.4f, control %.4f; per tensor median: bf16 %.4f, control %.4f\n"
              "(control: fp32 on the input rounded to bf16, a 2^-9 perturbation of the input alone)\n\n",
              den > 0 ? std::sqrt(num[0] / den) : 0.0, den > 0 ? std::sqrt(num[1] / den) : 0.0, median(0), median(1));
  std::printf("forward outputs, relative error bf16 / control:");
  for (size_t k = 0; k < outputs[0].size(); ++k) {
    double d[2], r = 0;
    for (int j = 0; j < 2; ++j) err(outputs[1 + j][k], outputs[0][k], &d[j], &r);
    std::printf(" output %zu %.4f / %.4f;", k, std::sqrt(d[0] / r), std::sqrt(d[1] / r));
  }
  std::printf("\n\n| parameter | elements | bf16 relative error | control |\n|---|---:|---:|---:|\n");
  for (int i = 0; i < top && i < static_cast<int>(rows.size()); ++i)
    std::printf("| %s | %lld | %.4f | %.4f |\n", rows[i].name.c_str(), static_cast<long long>(rows[i].n), rows[i].rel[0],
                rows[i].rel[1]);
}
}  // namespace

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  nn::keep_freed_memory_for_reuse();
  int imgsz = 0, batch = 0, threads = 2, iters = 5, replicas = 1;  // imgsz, batch 0: the task's default
  bool profile = false, unfused = false;
  int profile_top = 20;
  std::string precision = "fp32";
  std::string cfg_path = std::string(AEROLITE_SOURCE_DIR) + "/models/aerolite-mdnet.json", weights_path;
  CLI::App app{"Times this project's forward pass (inference path, BN fused) or full training step (forward, losses,\n"
               "backward, Adam) on random input after warm-up, and ends with one JSON line:\n"
               "  {\"task\":\"infer\",\"imgsz\":640,\"batch\":1,\"threads\":2,\"ms_per_iter\":...,\"img_per_s\":...}\n"
               "  aerolite-bench infer|train [options]\n"
               "  aerolite-bench peak [--threads T]      the measured FP32 FMA peak: {\"task\":\"peak\",\"gflops\":...}",
               "aerolite-bench"};
  cli::setup(app, "The options may come before or after the task.");
  app.require_subcommand(1);
  CLI::App* infer = app.add_subcommand("infer", "The forward pass of the inference path");
  CLI::App* train = app.add_subcommand("train", "One training step: forward, losses, backward, Adam");
  CLI::App* peak = app.add_subcommand("peak", "The measured FP32 FMA peak");
  for (CLI::App* sub : {infer, train, peak})  // the options below belong to aerolite-bench
    sub->fallthrough()->footer("The options: aerolite-bench --help.\n\n" + app.get_footer());
  app.add_option("--imgsz", imgsz, "Input size (default: infer 640, train 320)")->type_name("N");
  app.add_option("--batch", batch, "Batch (default: infer 1, train 8)")->type_name("B");
  app.add_option("--threads", threads, "Threads")->type_name("T")->check(CLI::PositiveNumber);
  app.add_option("--iters", iters, "Timed iterations after the warm-up")->type_name("K")->check(CLI::PositiveNumber);
  app.add_option("--cfg", cfg_path, "Model config")->type_name("CFG");
  app.add_option("--weights", weights_path, "Safetensors weights of the --cfg model (default: seeded random init)")->type_name("W");
  app.add_flag("--profile", profile,
               "infer: a Markdown table of the time per layer kind (best of the iterations per graph node), GFLOP/s "
               "and % of the measured FMA peak, before the JSON line; train: the step by part (forward per layer kind, "
               "losses, backward per op, Adam)");
  auto* o_top = app.add_option("--profile-top", profile_top, "--profile with the N slowest nodes listed")->type_name("N");
  app.add_flag("--unfused", unfused,
               "infer only: without the load-time weight packing and layer fusions (InferOptions::fuse_layers = false), "
               "to measure what they bring");
  app.add_option("--replicas", replicas,
                 "train only: data-parallel in the process as aerolite-train --replicas R: R model replicas of "
                 "threads/R threads each, on batch/R images each, their gradients summed before Adam")
      ->type_name("R")
      ->check(CLI::PositiveNumber);
  bool grad_error = false;
  app.add_flag("--grad-error", grad_error,
               "train only: instead of timing, the gradient of one batch in bf16 against fp32 from the same weights, "
               "the relative error per parameter tensor (the --profile-top largest)");
  app.add_option("--precision", precision,
                 "train only: the GEMMs' arithmetic, fp32 or bf16 (bfloat16 products, float32 sums; AVX512_BF16), as "
                 "aerolite-train --set precision=...")
      ->check(CLI::IsMember({"fp32", "bf16"}));
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  const std::string task = infer->parsed() ? "infer" : train->parsed() ? "train" : "peak";
  if (o_top->count()) profile = true;
  if (unfused && task != "infer") return cli::usage_error(app, "--unfused is for the infer task only");
  if (profile && task == "peak") return cli::usage_error(app, "--profile is for the infer and train tasks");
  if (precision != "fp32" && task != "train") return cli::usage_error(app, "--precision is for the train task only");
  if (replicas > 1 && task != "train") return cli::usage_error(app, "--replicas is for the train task only");
  if (grad_error && task != "train") return cli::usage_error(app, "--grad-error is for the train task only");
  if (replicas > 1 && profile) return cli::usage_error(app, "--profile times one model: use it without --replicas");
  if (threads % replicas) return cli::usage_error(app, "--threads must be a multiple of --replicas (threads/R each)");
  if (imgsz == 0) imgsz = task == "infer" ? 640 : 320;
  if (batch == 0) batch = task == "infer" ? 1 : 8;
  if (batch % replicas) return cli::usage_error(app, "--batch must be a multiple of --replicas (batch/R images each)");
  try {
    if (task == "peak") {
      const bench::FmaPeak p = bench::measure_fma_peak(threads);
      std::printf("{\"task\":\"peak\",\"threads\":%d,\"isa\":\"%s\",\"lanes\":%d,\"gflops\":%.1f}\n", threads, p.isa,
                  p.lanes, p.gflops);
      return 0;
    }
    if (imgsz % 32 || imgsz <= 0) throw nn::Error("--imgsz must be a positive multiple of 32");
    nn::use_huge_pages_for_big_buffers(task == "train");  // as aerolite-train does (and the inference tools do not)
    // --weights: a float or an int8 file (aerolite-quantize) of the --cfg model
    const ModelFile mf = weights_path.empty() ? ModelFile{} : load_model_file(weights_path, cfg_path);
    if (mf.int8() && task != "infer") throw nn::Error(weights_path + ": an int8 model is for the infer task only");
    const ModelConfig cfg = weights_path.empty() ? ModelConfig::load(cfg_path) : mf.cfg;
    const Graph g = build_graph(cfg);
    nn::GradContext ctx(threads, 1);
    if (precision == "bf16") ctx.set_gemm_precision(nn::GemmPrecision::BF16);
    const Weights w = weights_path.empty() ? init_weights(g, ctx) : mf.weights;
    // Work per iteration from the graph's own count (forward); a training step is counted as 3x the
    // forward (input and weight gradients each cost about one forward), as is usual.
    double gflop = 0, conv_gflop = 0;
    const std::vector<nn::Shape> shapes = g.infer_shapes(batch, imgsz, imgsz);
    const std::vector<double> fl = g.node_flops(shapes);
    {
      for (size_t i = 0; i < g.nodes.size(); ++i) {
        gflop += fl[i] * 1e-9;
        const NodeKind k = g.nodes[i].kind;
        if (is_conv(k)) conv_gflop += fl[i] * 1e-9;
      }
      if (task == "train") gflop *= 3, conv_gflop *= 3;
    }
    const nn::Tensor x = ctx.uniform({batch, 3, imgsz, imgsz}, 0, 1);
    std::vector<double> times;
    int int8_convs = 0;  // convs the int8 path ran (an int8 file)
    if (task == "infer") {
      InferOptions io;
      io.fuse_layers = !unfused;
      io.int8 = mf.quant;
      InferModel m(g, w, io);
      int8_convs = m.int8_convs();
      InferStats stats;
      const std::vector<double>& node_ms = stats.node_ms;
      std::vector<double> best_ms(g.nodes.size(), 1e300);
      for (int it = 0; it < iters + 1; ++it) {
        const auto t0 = std::chrono::steady_clock::now();
        m.run(ctx, x, &stats);
        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        if (it) {  // the first run is warm-up
          times.push_back(ms);
          for (size_t i = 0; i < node_ms.size(); ++i) best_ms[i] = std::min(best_ms[i], node_ms[i]);
        }
        std::fprintf(stderr, "iter %d: %.1f ms\n", it, ms);
      }
      // The work actually done: 1x1 convs that ran before an upsampling did 1/scale^2 of theirs.
      std::vector<double> done = fl;
      const std::vector<int64_t>& scale = stats.input_scales;
      for (size_t i = 0; i < done.size() && i < scale.size(); ++i) done[i] /= double(scale[i] * scale[i]);
      // An Add computed in the epilogue of the conv before it takes no time of its own: its work
      // counts with that conv.
      const std::vector<int> producer = m.fused_add_producers();
      for (size_t i = 0; i < done.size(); ++i)
        if (producer[i] >= 0) done[producer[i]] += done[i], done[i] = 0;
      double saved = 0, conv_saved = 0;
      for (size_t i = 0; i < done.size(); ++i) {
        saved += (fl[i] - done[i]) * 1e-9;
        if (is_conv(g.nodes[i].kind)) conv_saved += (fl[i] - done[i]) * 1e-9;
      }
      gflop -= saved, conv_gflop -= conv_saved;  // (the fused adds' work now counts as convolution work)
      if (profile) print_profile(g, shapes, best_ms, done, bench::measure_fma_peak(threads).gflops, threads,
                                profile_top);
    } else {
      TrainBench tb{g, cfg, w, imgsz, batch, threads, replicas, iters, precision, profile};
      if (grad_error) {
        print_grad_error(tb, profile_top);
        return 0;
      }
      times = time_train_steps(tb);
    }
    std::sort(times.begin(), times.end());
    const double med = times[times.size() / 2];
    std::printf("{\"task\":\"%s\",\"impl\":\"aerolite\",\"imgsz\":%d,\"batch\":%d,\"threads\":%d,\"ms_per_iter\":%.2f,"
                "\"img_per_s\":%.3f,\"peak_rss_mb\":%.0f,\"gflop_per_iter\":%.3f,\"conv_gflop_per_iter\":%.3f,\"gflops\":%.1f,"
                "\"omp_wait_policy\":\"%s\",\"int8\":%s,\"int8_convs\":%d,\"precision\":\"%s\",\"replicas\":%d}\n",
                task.c_str(), imgsz, batch, threads, med, batch * 1000.0 / med, peak_rss_mb(), gflop, conv_gflop,
                gflop / (med * 1e-3), std::getenv("OMP_WAIT_POLICY") ? std::getenv("OMP_WAIT_POLICY") : "default",
                mf.int8() ? "true" : "false", int8_convs, precision.c_str(), replicas);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
