// aerolite-export: trained (or freshly initialised) weights as an ONNX file for ONNX Runtime, TensorRT,
// OpenVINO (docs/EMBEDDED.md).
//   aerolite-export --weights W.safetensors --onnx OUT.onnx [--config CFG.json] [--imgsz N] [--opset 19] [--no-seg]
//   aerolite-export --int8 --weights W.int8.safetensors --onnx OUT.onnx ...   (aerolite-quantize's file, as QDQ)
// The graph is the model's primitive program (aerolite/onnx_export.h), the one aerolite-infer runs.
#include <cstdio>
#include <string>

#include "aerolite/cli.h"
#include "aerolite/onnx_export.h"
#include "aerolite/quant.h"
#include "nn/atomic_file.h"

using namespace aerolite;

int main(int argc, char** argv) {
  std::string weights, onnx, config;
  OnnxExportOptions opt;
  bool no_seg = false, int8 = false;
  CLI::App app{"Writes the model as an ONNX file (opset 19, DeformConv), the graph aerolite-infer runs.\n"
               "  aerolite-export --weights W.safetensors --onnx OUT.onnx [--imgsz N] [--no-seg]\n"
               "  aerolite-export --int8 --weights W.int8.safetensors --onnx OUT.onnx [--imgsz N] [--no-seg]",
               "aerolite-export"};
  cli::setup(app,
             "Input \"images\" (batch, 3, N, N), float32, RGB in [0, 1] as aerolite-infer feeds the model; outputs the raw\n"
             "head tensors det.0, det.1, det.2 (strides 8, 16, 32) and seg, named as aerolite-infer --dump-raw names\n"
             "them. The metadata holds the class names, strides, anchors, input size and model config.\n"
             "--int8: the int8 model aerolite-quantize wrote, as a QDQ file: each int8 conv's input through\n"
             "QuantizeLinear + DequantizeLinear (the file's u8 scale and zero point), its BN-folded int8 weights through\n"
             "DequantizeLinear (per output channel), its folded bias float; the convs, SiLUs and all other layers float,\n"
             "as on aerolite's int8 path (docs/PERFORMANCE.md, \"Int8 inference\"). Files quantized with --int8-deform\n"
             "are refused (ONNX's DeformConv cannot quantize its sampled columns).");
  cli::add_options_file(app);
  app.add_option("--weights", weights, "Model weights")->type_name("W.safetensors")->required();
  app.add_option("--onnx", onnx, "The ONNX file to write (atomically)")->type_name("OUT.onnx")->required();
  app.add_option("--config", config, "Model config (default: the one in the weights' metadata)")->type_name("CFG.json");
  app.add_option("--imgsz", opt.imgsz, "Input height and width, a multiple of 32 (0: the size the weights were trained at)")
      ->type_name("N");
  app.add_option("--opset", opt.opset, "ONNX opset of the default domain (DeformConv needs 19; only 19 is written)")->type_name("19");
  app.add_flag("--no-seg", no_seg, "Without the segmentation output (and the nodes only it needs)");
  app.add_flag("--int8", int8, "The weights are an int8 model (aerolite-quantize): write it as QDQ");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (opt.opset < kOnnxOpset)
    return cli::usage_error(app, "--opset " + std::to_string(opt.opset) + ": DeformConv needs opset " + std::to_string(kOnnxOpset));
  if (opt.opset != kOnnxOpset)
    return cli::usage_error(app, "--opset " + std::to_string(opt.opset) + ": unknown to this exporter (it writes opset " +
                                     std::to_string(kOnnxOpset) + ")");
  if (opt.imgsz < 0 || opt.imgsz % 32)
    return cli::usage_error(app, "--imgsz " + std::to_string(opt.imgsz) + " is not a positive multiple of 32");
  opt.seg = !no_seg;
  try {
    const ModelFile m = load_model_file(weights, config);
    if (int8 && !m.int8())
      throw nn::Error(weights + ": a float model, not an int8 one (its metadata \"format\" is not \"" + kInt8Format +
                      "\"): --int8 exports the file aerolite-quantize writes");
    if (!int8 && m.int8())
      throw nn::Error(weights + ": an int8 model (aerolite-quantize): export it with --int8 (a QDQ file)");
    opt.int8 = m.quant;
    OnnxExportInfo info;
    const std::string bytes =
        export_onnx(m.graph, m.weights, opt, weights + (config.empty() ? "" : " (with --config " + config + ")"), &info);
    nn::write_file_atomic(onnx, bytes, "aerolite-export --onnx");
    std::string outs;
    for (const auto& o : info.outputs) outs += (outs.empty() ? "" : ", ") + o;
    const std::string qdq = int8 ? ", " + std::to_string(info.int8_convs) + " int8 convs as QDQ" : "";
    std::fprintf(stderr, "aerolite-export: wrote %s (opset %d, %d nodes of which %d DeformConv%s, %d initializers, input images 1x3x%dx%d, outputs %s; %.1f MB)\n",
                 onnx.c_str(), opt.opset, info.nodes, info.deform_convs, qdq.c_str(), info.initializers, info.imgsz, info.imgsz,
                 outs.c_str(), static_cast<double>(bytes.size()) / 1e6);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-export: %s\n", e.what());
    return 1;
  }
  return 0;
}
