// Int8 models: the quantization table of the convs that run on the int8 path, the .int8.safetensors
// file that stores it, and the model file loader every tool uses (float or int8, told apart by the
// file's metadata "format").
//
// Scheme (docs/PERFORMANCE.md, "Int8 inference"): weights BN-folded, then per-output-channel
// symmetric int8 (scale max|w| / 127); each quantized conv's input one u8 (scale, zero point) per
// tensor from calibration images. u8 with a zero point, not symmetric s8: the inputs are the image
// ([0, 1]) and post-SiLU activations ([-0.279, max]), one-sided ranges that symmetric s8 would fit
// into half its codes; and it is the operand VNNI's vpdpbusd wants (u8 x s8).
//
// Which convs: those that fold a BatchNorm and end in SiLU (the backbone, neck and attention-free
// convs of every block). Float by default, on int8 with aerolite-quantize --int8-deform: the
// deformable convs' GEMMs (their bilinear sampling at fractional offsets of the float input stays
// float) and the convs that predict their offsets and masks (an offset error moves the sampling
// point: a small error becomes a different pixel; the sensitivity pass, --keep-float, decides which
// of them stay float). Always float: the detection and
// segmentation outputs (1x1 + bias, no activation: the logits and box regressions themselves, 0.6 %
// of the time), and the attention blocks (linear, sigmoid, a 7x7 conv of 2 channels: tiny work).
//
// The file: the graph's float tensors except those of quantized convs and the BatchNorms folded into
// them, plus per quantized conv with weight name W:
//   quant.W         (OC,C,k,k) I8   the BN-folded weights
//   quant.W.scale   (OC) F32        their per-channel scales
//   quant.W.bias    (OC) F32        the folded bias
//   quant.W.input   (2) F32         the input's u8 scale and zero point
// metadata: "config" (the model), "format" kInt8Format, "quantization" (a JSON summary).
#pragma once

#include <map>
#include <memory>
#include <set>
#include <string>

#include "aerolite/graph.h"
#include "aerolite/model_config.h"
#include "aerolite/weights.h"
#include "nn/kernels.h"
#include "nn/safetensors.h"

namespace aerolite {

constexpr const char* kInt8Format = "aerolite-int8-1";

struct QuantConv {
  nn::Tensor q;      // (OC,C,k,k) float32 holding the int8 weights (BN folded)
  nn::Tensor scale;  // (OC)
  nn::Tensor bias;   // (OC) the folded bias
  nn::kernels::Int8Quant input;
};
using QuantTable = std::map<std::string, QuantConv>;  // by the conv's weight name

// The graph's tensors a quantization table replaces: each quantized conv's weight (and bias) and the
// BatchNorm folded into it. Throws naming the conv when a table entry is no conv of the graph.
std::set<std::string> quantized_params(const Graph& g, const QuantTable& table);

// Writes the int8 file atomically (nn/atomic_file.h via save_safetensors). w: the float weights
// (only those quantized_params does not list are written, in `float_store`); summary: the
// "quantization" metadata.
void save_int8_model(const std::string& path, const Graph& g, const Weights& w, const QuantTable& table,
                     const std::string& summary, nn::StoreType float_store = nn::StoreType::F32);

// A model file as the tools load it: the config (from the file's metadata, or config_path), the
// graph, the float weights, and for an int8 file its table (empty for float files).
struct ModelFile {
  ModelConfig cfg;
  Graph graph;
  Weights weights;
  std::shared_ptr<const QuantTable> quant;  // null: a float model
  std::string quant_summary;
  bool int8() const { return quant != nullptr; }
};
// Errors name the file and the tensor or key. config_path: a model config overriding the metadata's.
ModelFile load_model_file(const std::string& path, const std::string& config_path = "");
// The table of an int8 file's tensors (the file's format must be kInt8Format).
QuantTable read_quant_table(const nn::TensorFile& f);

}  // namespace aerolite
