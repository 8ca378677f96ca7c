// aerolite-info: layer table, parameter count and GFLOPs of a model config.
//   aerolite-info --config models/aerolite-mdnet.json [--imgsz N] [--variants]
//   aerolite-info --config CFG.json --save-init OUT.safetensors [--seed N]      (freshly initialised weights)
//   aerolite-info --weights IN.safetensors --save OUT.safetensors [--fp16] [--imgsz N]   (re-store weights)
#include <cstdio>
#include <iostream>
#include <map>
#include <string>

#include "aerolite/cli.h"
#include "aerolite/graph.h"
#include "aerolite/weights.h"
#include "nn/context.h"
#include "nn/safetensors.h"

using namespace aerolite;

namespace {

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
  CLI::App app{"Prints the layer table of a model (module, type, output shape, parameters, GFLOPs), the total\n"
               "parameter count and GFLOPs at N x N; writes freshly initialised weights (--save-init) or\n"
               "re-stores weights (--weights IN --save OUT).",
               "aerolite-info"};
  cli::setup(app,
             "Examples:\n"
             "  aerolite-info --config models/aerolite-mdnet.json --variants\n"
             "  aerolite-info --config CFG.json --save-init OUT.safetensors --seed 0\n"
             "  aerolite-info --weights IN.safetensors --save OUT.safetensors --fp16 --imgsz 256");
  auto* o_cfg = app.add_option("--config", cfg_path, "Model config (models/aerolite-mdnet.json)")->type_name("CFG.json");
  auto* o_weights = app.add_option("--weights", weights_in, "Weights to re-store (with --save); the model config comes from their metadata")
                        ->type_name("IN.safetensors")->excludes(o_cfg);
  app.add_option("--imgsz", imgsz,
                 "Input size of the table (default 0: the config's imgsz); with --save-init/--save also the size "
                 "recorded in the weights, which aerolite-infer uses by default")
      ->type_name("N");
  app.add_flag("--variants", variants, "Also print the parameter count of all 16 sca/ca/seg/dcn combinations");
  app.add_option("--save-init", save_init, "Write freshly initialised weights (YOLOv5 init; an untrained model, to try the tools)")
      ->type_name("OUT.safetensors")->needs(o_cfg);
  app.add_option("--seed", seed, "Seed of --save-init")->type_name("N");
  auto* o_save = app.add_option("--save", save_out, "Write the --weights again (float16 storage with --fp16)")
                     ->type_name("OUT.safetensors")->needs(o_weights);
  o_weights->needs(o_save);
  app.add_flag("--fp16", fp16, "--save in float16 storage (half the size; loaded back as float32)");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (cfg_path.empty() && weights_in.empty()) return cli::usage_error(app, "give --config CFG.json or --weights IN.safetensors");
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
      return cli::usage_error(app, "--imgsz " + std::to_string(imgsz) + " is not a positive multiple of 32");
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
      return cli::usage_error(app, "--imgsz " + std::to_string(imgsz) + " is not a positive multiple of 32");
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
