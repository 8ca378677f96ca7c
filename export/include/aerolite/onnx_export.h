// The ONNX export of a model (aerolite-export, docs/EMBEDDED.md): the primitive program that both
// executors run (aerolite/program.h, lower()) written node by node as an ONNX graph, one case per
// primitive, so the file computes what aerolite-infer computes and no third description of the network
// exists. Deformable convs are the standard DeformConv op, hence opset 19. The ONNX library (Debian
// libonnx-dev, protobuf) is used privately: this header has no ONNX types, and the lean inference
// binary does not link it.
//
// An int8 model (aerolite-quantize, aerolite/quant.h) is written as a QDQ file: each conv of its table
// reads QuantizeLinear -> DequantizeLinear of its input (the table's u8 scale and zero point) and
// DequantizeLinear of its BN-folded int8 weights (per output channel, zero point 0), plus its folded
// float bias; its BatchNorm is gone (folded). The conv itself, its SiLU and every other layer stay float,
// as on aerolite's int8 path, whose int8 convs also output float (dequantized in their epilogue).
#pragma once

#include <string>

#include <memory>

#include "aerolite/graph.h"
#include "aerolite/quant.h"
#include "aerolite/weights.h"

namespace aerolite {

constexpr int kOnnxOpset = 19;  // the only opset written: DeformConv needs 19; later ones are not tested

struct OnnxExportOptions {
  int imgsz = 0;     // input height and width (a positive multiple of 32); 0: the config's imgsz
  int opset = kOnnxOpset;
  bool seg = true;   // false: without the "seg" output (and the nodes only it needs)
  // An int8 model's table (ModelFile::quant): its convs written as QDQ; null: a float model. The weights
  // then need not hold the tensors it replaces (quantized_params). Its deformable convs cannot be
  // written (--int8-deform quantizes the sampled columns, which ONNX's DeformConv does not expose).
  std::shared_ptr<const QuantTable> int8;
};

// What export_onnx wrote, for the tool's summary line.
struct OnnxExportInfo {
  int nodes = 0, deform_convs = 0, initializers = 0, imgsz = 0, int8_convs = 0;  // int8_convs: written as QDQ
  std::vector<std::string> outputs;
};

// The serialized ModelProto: input "images" (batch, 3, imgsz, imgsz), batch dynamic; outputs named as
// aerolite-infer --dump-raw names them (det.0, det.1, det.2[, seg]); float32 initializers named as the
// weights (an int8 conv's as in the int8 file: quant.W int8, quant.W.scale, quant.W.bias); metadata_props
// names, strides, anchors, imgsz, config (JSON), for an int8 model quantization (JSON). The model is
// checked with the ONNX checker before it is returned. Throws nn::Error: weights that do not match the graph (naming
// `source` and the tensor), an opset other than kOnnxOpset, a bad imgsz, a checker failure, an int8
// table with a deformable conv (naming `source` and the conv).
std::string export_onnx(const Graph& g, const Weights& w, const OnnxExportOptions& opt, const std::string& source,
                        OnnxExportInfo* info = nullptr);

}  // namespace aerolite
