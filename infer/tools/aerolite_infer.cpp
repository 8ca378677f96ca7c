// aerolite-infer: the lean inference binary (links nn_core and the model definition only).
//   aerolite-infer --weights W.safetensors --input-tensor X.safetensors --dump-raw OUT.safetensors
//                  [--config CFG.json] [--threads T] [--no-fuse-bn]
// Reads the tensor named "input" (B,3,H,W) and writes the raw head outputs "det.0", "det.1",
// "det.2" and (with the segmentation head) "seg". The model config comes from the weights file's
// metadata ("config"), or from --config.
#include <cstdio>
#include <string>

#include "aerolite/infer_model.h"
#include "nn/safetensors.h"

using namespace aerolite;

namespace {
void usage(std::FILE* f) {
  std::fprintf(f,
               "usage: aerolite-infer --weights W.safetensors --input-tensor X.safetensors --dump-raw OUT.safetensors\n"
               "                      [--config CFG.json] [--threads T] [--no-fuse-bn]\n"
               "  Runs the model on the tensor \"input\" (B,3,H,W; H, W multiples of 32) and writes the raw\n"
               "  outputs det.0, det.1, det.2 and seg (when the model has a segmentation head).\n");
}
}  // namespace

int main(int argc, char** argv) {
  std::string weights, input, dump, config;
  int threads = 2;
  bool fuse = true;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "aerolite-infer: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--weights") weights = next();
    else if (a == "--input-tensor") input = next();
    else if (a == "--dump-raw") dump = next();
    else if (a == "--config") config = next();
    else if (a == "--threads") threads = std::atoi(next().c_str());
    else if (a == "--no-fuse-bn") fuse = false;
    else if (a == "-h" || a == "--help") {
      usage(stdout);
      return 0;
    } else {
      std::fprintf(stderr, "aerolite-infer: unknown argument '%s'\n", a.c_str());
      usage(stderr);
      return 2;
    }
  }
  if (weights.empty() || input.empty() || dump.empty()) {
    usage(stderr);
    return 2;
  }
  try {
    nn::TensorFile wf = nn::load_safetensors(weights);
    ModelConfig cfg;
    if (!config.empty()) {
      cfg = ModelConfig::load(config);
    } else if (wf.metadata.count("config")) {
      cfg = ModelConfig::from_json_text(wf.metadata.at("config"), weights + " (metadata \"config\")");
    } else {
      throw nn::Error(weights + ": no model config in the file's metadata; pass --config");
    }
    Graph g = build_graph(cfg);
    Weights w;
    for (auto& [name, t] : wf.tensors) w[name] = t;
    check_weights(g, w, weights);
    InferModel model(g, w, InferOptions{fuse});
    nn::TensorFile in = nn::load_safetensors(input);
    const nn::Tensor& x = in.get("input");
    NN_CHECK(x.dim() == 4 && x.size(1) == 3, input + ": tensor \"input\" must be (B,3,H,W), got " + x.str());
    nn::Context ctx(threads);
    auto outs = model.run(ctx, x);
    std::map<std::string, nn::Tensor> out;
    for (size_t i = 0; i < outs.size(); ++i) out[g.output_names[i]] = outs[i];
    nn::save_safetensors(dump, out, {{"config", cfg.to_json_text()}});
    std::fprintf(stderr, "aerolite-infer: wrote %s (", dump.c_str());
    for (size_t i = 0; i < outs.size(); ++i)
      std::fprintf(stderr, "%s%s %s", i ? ", " : "", g.output_names[i].c_str(), nn::shape_str(outs[i].shape()).c_str());
    std::fprintf(stderr, ")\n");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-infer: %s\n", e.what());
    return 1;
  }
  return 0;
}
