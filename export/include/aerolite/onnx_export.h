// The ONNX export of a model (aerolite-export, docs/EMBEDDED.md): the primitive program that both
// executors run (aerolite/program.h, lower()) written node by node as an ONNX graph, one case per
// primitive, so the file computes what aerolite-infer computes and no third description of the network
// exists. Deformable convs are the standard DeformConv op, hence opset 19. The ONNX library (Debian
// libonnx-dev, protobuf) is used privately: this header has no ONNX types, and the lean inference
// binary does not link it.
#pragma once

#include <string>

#include "aerolite/graph.h"
#include "aerolite/weights.h"

namespace aerolite {

constexpr int kOnnxOpset = 19;  // the only opset written: DeformConv needs 19; later ones are not tested

struct OnnxExportOptions {
  int imgsz = 0;     // input height and width (a positive multiple of 32); 0: the config's imgsz
  int opset = kOnnxOpset;
  bool seg = true;   // false: without the "seg" output (and the nodes only it needs)
};

// What export_onnx wrote, for the tool's summary line.
struct OnnxExportInfo {
  int nodes = 0, deform_convs = 0, initializers = 0, imgsz = 0;
  std::vector<std::string> outputs;
};

// The serialized ModelProto: input "images" (batch, 3, imgsz, imgsz), batch dynamic; outputs named as
// aerolite-infer --dump-raw names them (det.0, det.1, det.2[, seg]); float32 initializers named as the
// weights; metadata_props names, strides, anchors, imgsz, config (JSON). The model is checked with the
// ONNX checker before it is returned. Throws nn::Error: weights that do not match the graph (naming
// `source` and the tensor), an opset other than kOnnxOpset, a bad imgsz, a checker failure.
std::string export_onnx(const Graph& g, const Weights& w, const OnnxExportOptions& opt, const std::string& source,
                        OnnxExportInfo* info = nullptr);

}  // namespace aerolite
