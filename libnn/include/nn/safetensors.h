// Weights I/O in the safetensors format (https://github.com/huggingface/safetensors).
//
// Layout: an 8-byte little-endian u64 header length N, then N bytes of JSON padded with spaces
// to a multiple of 8, then the raw little-endian tensor data. The header maps each tensor name to
// {"dtype": "F32", "shape": [..], "data_offsets": [begin, end]} (offsets relative to the start of
// the data section) and may carry "__metadata__": {str: str}.
//
// Files written here are byte-identical to those of tests/reference/st_io.py for the same tensors
// and metadata given in sorted key order (compact JSON with non-ASCII escaped, keys per entry in
// the order dtype, shape, data_offsets, tensors sorted by name, metadata last, no data padding).
// Loading validates the whole header against the file size before reading any tensor data, so a
// malformed or truncated file raises nn::Error (naming the file and, where there is one, the
// tensor) and never reads out of bounds.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "nn/tensor.h"

namespace nn {

// Storage dtype on save. Keep: each tensor in its own dtype (F32 or F64).
// F16 and BF16 round to nearest, ties to even (directly from F64 data, without double rounding).
// I8: integer values in [-128, 127] only (an int8 model's weights); any other value is an error.
enum class StoreType { Keep, F32, F16, BF16, F64, I8 };

struct TensorFile {
  std::string path;                             // for error messages
  std::map<std::string, Tensor> tensors;        // by PyTorch-style dotted name
  std::map<std::string, std::string> metadata;  // the "__metadata__" object

  bool has(const std::string& name) const;
  // Throws nn::Error naming the file and the tensor when missing, or when the shape differs from
  // `expect` (an empty `expect` skips the shape check, so it cannot demand a 0-d shape).
  const Tensor& get(const std::string& name, const Shape& expect = {}) const;
};

// Reads F16, BF16, F32, F64 and I8 tensors: F16/BF16 and I8 (exact integers) are converted to F32,
// F32 stays F32, F64 stays F64. Other safetensors dtypes (I64, I32, U8, BOOL, ...) throw nn::Error
// naming the dtype.
// Every returned tensor is contiguous and owns its storage.
TensorFile load_safetensors(const std::string& path);
// The same parser over bytes in memory (the whole file's content); `source` names them in messages
// and becomes TensorFile::path. load_safetensors reads its file through this parser piece by piece.
TensorFile parse_safetensors(const void* data, size_t size, const std::string& source);

// Writes atomically: a temporary file next to `path` is written, flushed and fsync'ed, renamed
// over `path`, and the directory is fsync'ed. On failure the temporary file is removed and
// nn::Error names the path and the OS error; `path` is then either untouched or (if it did not
// exist) still absent. Tensors may have any layout (non-contiguous views are written densely).
// The name "__metadata__" is reserved and rejected. per_tensor: a tensor listed there is stored as
// given instead of `store`.
void save_safetensors(const std::string& path, const std::map<std::string, Tensor>& tensors,
                      const std::map<std::string, std::string>& metadata = {},
                      StoreType store = StoreType::Keep, const std::map<std::string, StoreType>& per_tensor = {});

// The 16-bit converters used by the loader and the writer, exposed for tests and tools.
// to_*: round to nearest, ties to even; overflow gives +-inf, NaN stays NaN (quiet, sign and top
// payload bits kept), subnormals of the target format are produced and read exactly. A double
// argument is rounded once, so float inputs (exact in double) give the float->16-bit result.
uint16_t f16_from_double(double v);
uint16_t bf16_from_double(double v);
float f16_to_float(uint16_t bits);   // exact
float bf16_to_float(uint16_t bits);  // exact

}  // namespace nn
