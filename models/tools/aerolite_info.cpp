// aerolite-info: layer table, parameter count and GFLOPs of a model config.
//   aerolite-info --config models/aerolite-mdnet.json [--imgsz N] [--variants]
//   aerolite-info --config CFG.json --save-init OUT.safetensors [--seed N]      (freshly initialised weights)
//   aerolite-info --weights IN.safetensors --save OUT.safetensors [--fp16] [--imgsz N]   (re-store weights)
#include <cstdio>
#include <iostream>
#include <map>
#include <string>

#include "aerolite/graph.h"
#include "aerolite/weights.h"
#include "nn/context.h"
#include "nn/safetensors.h"

using namespace aerolite;

namespace {

void usage(std::FILE* f) {
  std::fprintf(f,
               "usage: aerolite-info --config CFG.json [--imgsz N] [--variants]\n"
               "  Prints the layer table (module, type, output shape, parameters, GFLOPs), the total\n"
               "  parameter count and GFLOPs at N x N (default: the config's imgsz).\n"
               "  --variants  also prints the parameter count of all 16 sca/ca/seg/dcn combinations.\n"
               "       aerolite-info --config CFG.json --save-init OUT.safetensors [--seed 0] [--imgsz N]\n"
               "  Writes freshly initialised weights (YOLOv5 init; an untrained model, to try the tools).\n"
               "       aerolite-info --weights IN.safetensors --save OUT.safetensors [--fp16] [--imgsz N]\n"
               "  Re-stores weights: float16 storage with --fp16 (half the size; loaded back as float32), and\n"
               "  --imgsz records the input size aerolite-infer uses by default. Prints the table of the model.\n");
}

std::string with_commas(int64_t v) {
  std::string s = std::to_string(v);
  for (int i = static_cast<int>(s.size()) - 3; i > 0; i -= 3) s.insert(i, ",");
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  std::string cfg_path, save_init, weights_in, save_out;
  int imgsz = 0;
  uint64_t seed = 0;
  bool variants = false, fp16 = false;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a == "--config" && i + 1 < argc) cfg_path = argv[++i];
    else if (a == "--imgsz" && i + 1 < argc) imgsz = std::atoi(argv[++i]);
    else if (a == "--variants") variants = true;
    else if (a == "--save-init" && i + 1 < argc) save_init = argv[++i];
    else if (a == "--seed" && i + 1 < argc) seed = std::stoull(argv[++i]);
    else if (a == "--weights" && i + 1 < argc) weights_in = argv[++i];
    else if (a == "--save" && i + 1 < argc) save_out = argv[++i];
    else if (a == "--fp16") fp16 = true;
    else if (a == "-h" || a == "--help") {
      usage(stdout);
      return 0;
    } else {
      std::fprintf(stderr, "aerolite-info: unknown argument '%s'\n", a.c_str());
      usage(stderr);
      return 2;
    }
  }
  if (cfg_path.empty() == weights_in.empty() || weights_in.empty() != save_out.empty() || (!save_init.empty() && cfg_path.empty())) {
    usage(stderr);
    return 2;
  }
  try {
    ModelConfig cfg;
    Weights loaded;
    if (!weights_in.empty()) {
      nn::TensorFile wf = nn::load_safetensors(weights_in);
      if (!wf.metadata.count("config")) throw nn::Error(weights_in + ": no model config in the file's metadata");
      cfg = ModelConfig::from_json_text(wf.metadata.at("config"), weights_in + " (metadata \"config\")");
      for (auto& [name, t] : wf.tensors) loaded[name] = t;
    } else {
      cfg = ModelConfig::load(cfg_path);
    }
    if (imgsz != 0 && (imgsz < 0 || imgsz % 32 != 0)) {
      std::fprintf(stderr, "aerolite-info: --imgsz %d is not a positive multiple of 32\n", imgsz);
      return 2;
    }
    if (imgsz != 0 && (!save_init.empty() || !save_out.empty())) cfg.imgsz = imgsz;
    if (!save_init.empty()) {
      const Graph g = build_graph(cfg);
      nn::Context ctx(1, seed);
      save_weights(save_init, g, init_weights(g, ctx));
      std::fprintf(stderr, "aerolite-info: wrote freshly initialised weights (seed %llu) to %s\n",
                   static_cast<unsigned long long>(seed), save_init.c_str());
    }
    if (!save_out.empty()) {
      const Graph g = build_graph(cfg);
      save_weights(save_out, g, loaded, fp16 ? nn::StoreType::F16 : nn::StoreType::F32);
      std::fprintf(stderr, "aerolite-info: wrote %s (%s, imgsz %d)\n", save_out.c_str(), fp16 ? "float16" : "float32", cfg.imgsz);
    }
    if (imgsz == 0) imgsz = cfg.imgsz;
    if (imgsz <= 0 || imgsz % 32 != 0) {
      std::fprintf(stderr, "aerolite-info: --imgsz %d is not a positive multiple of 32\n", imgsz);
      return 2;
    }
    Graph g = build_graph(cfg);
    auto shapes = g.infer_shapes(1, imgsz, imgsz);
    auto flops = g.node_flops(shapes);
    // Parameters per node (by name prefix).
    std::map<std::string, int64_t> params_of_module;
    std::map<std::string, std::string> module_of_prefix;
    for (const Node& n : g.nodes) module_of_prefix[n.name] = n.module;
    for (const ParamSpec& p : g.params()) {
      if (!p.trainable()) continue;
      // The longest node name that prefixes the parameter name owns it.
      std::string best;
      for (const auto& [prefix, module] : module_of_prefix)
        if (!prefix.empty() && p.name.compare(0, prefix.size() + 1, prefix + ".") == 0 && prefix.size() > best.size())
          best = prefix;
      params_of_module[module_of_prefix[best]] += nn::shape_numel(p.shape);
    }
    std::printf("model %s (%s), nc %d, width %.4g, depth %.4g, input 1x3x%dx%d\n\n", cfg.name.c_str(),
                cfg.variant_tag().c_str(), cfg.nc, cfg.width_multiple, cfg.depth_multiple, imgsz, imgsz);
    std::printf("%-3s %-18s %-10s %-22s %12s %9s\n", "#", "module", "type", "output", "params", "GFLOPs");
    int row = 0;
    double total_flops = 0;
    for (size_t i = 1; i < g.nodes.size();) {
      const std::string& m = g.nodes[i].module;
      size_t j = i;
      double f = 0;
      while (j < g.nodes.size() && g.nodes[j].module == m) f += flops[j++];
      total_flops += f;
      std::printf("%-3d %-18s %-10s %-22s %12s %9.3f\n", row++, m.c_str(), g.nodes[j - 1].module_type.c_str(),
                  nn::shape_str(shapes[j - 1]).c_str(), with_commas(params_of_module[m]).c_str(), f / 1e9);
      i = j;
    }
    std::printf("\nparameters: %s trainable (%s tensors incl. BN running stats)\n",
                with_commas(g.trainable_parameters()).c_str(), with_commas(g.params().size()).c_str());
    std::printf("GFLOPs at %dx%d: %.2f (multiply and add counted separately; deformable sampling included)\n",
                imgsz, imgsz, total_flops / 1e9);
    if (variants) {
      std::printf("\n| sca | ca | seg | dcn | trainable params |\n|---|---|---|---|---:|\n");
      for (int v = 0; v < 16; ++v) {
        ModelConfig c = cfg;
        c.sca = !(v & 8), c.ca = !(v & 4), c.seg = !(v & 2), c.dcn = !(v & 1);
        std::printf("| %d | %d | %d | %d | %s |\n", c.sca, c.ca, c.seg, c.dcn,
                    with_commas(build_graph(c).trainable_parameters()).c_str());
      }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-info: %s\n", e.what());
    return 1;
  }
  return 0;
}
