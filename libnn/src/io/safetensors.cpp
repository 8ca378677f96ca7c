#include "nn/safetensors.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>
#include <nlohmann/json.hpp>
#include <vector>

#include "nn/atomic_file.h"

namespace nn {

// Tensor bytes are copied to and from the file unchanged.
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "safetensors I/O assumes a little-endian host");

namespace {

constexpr uint64_t kMaxHeaderBytes = 100ull << 20;  // same limit as the reference Rust reader
constexpr size_t kChunkElems = 1 << 16;             // elements per conversion chunk
constexpr int kMaxHeaderDepth = 16;

// ---------------------------------------------------------------------------------------------
// 16-bit float conversion

uint64_t double_bits(double v) {
  uint64_t b;
  std::memcpy(&b, &v, sizeof b);
  return b;
}

float float_from_bits(uint32_t b) {
  float f;
  std::memcpy(&f, &b, sizeof f);
  return f;
}

// x / 2^s rounded to nearest, ties to even.
uint64_t shift_rne(uint64_t x, int s) {
  if (s <= 0) return x;
  if (s >= 64) return 0;  // callers pass x < 2^53, so the quotient is < 1/2 here
  const uint64_t q = x >> s;
  const uint64_t rem = x & ((uint64_t(1) << s) - 1);
  const uint64_t half = uint64_t(1) << (s - 1);
  return (rem > half || (rem == half && (q & 1))) ? q + 1 : q;
}

// Binary float with E exponent bits and M mantissa bits (F16: 5/10, BF16: 8/7) from a double.
template <int E, int M>
uint16_t narrow_from_double(double v) {
  constexpr int kBias = (1 << (E - 1)) - 1;
  constexpr uint32_t kExpMask = ((uint32_t(1) << E) - 1) << M;
  const uint64_t b = double_bits(v);
  const uint32_t sign = static_cast<uint32_t>(b >> 63) << 15;
  const int dexp = static_cast<int>((b >> 52) & 0x7ff);
  const uint64_t dman = b & ((uint64_t(1) << 52) - 1);
  if (dexp == 0x7ff) {
    if (dman == 0) return static_cast<uint16_t>(sign | kExpMask);  // inf
    // NaN: keep the top payload bits and force the quiet bit so the result stays a NaN.
    return static_cast<uint16_t>(sign | kExpMask | (uint32_t(1) << (M - 1)) |
                                 static_cast<uint32_t>(dman >> (52 - M)));
  }
  // Zero, or a double subnormal (< 2^-1022): far below half the smallest 16-bit subnormal.
  if (dexp == 0) return static_cast<uint16_t>(sign);
  const int e = dexp - 1023;
  if (e > kBias) return static_cast<uint16_t>(sign | kExpMask);  // overflow before rounding
  const uint64_t sig = dman | (uint64_t(1) << 52);                // 53-bit significand
  uint32_t bits;
  if (e >= 1 - kBias) {
    // Normal: r in [2^M, 2^(M+1)]. Adding r to (biased exp - 1) << M lets a rounding carry
    // bump the exponent (and turn the largest finite value into inf) for free.
    const uint64_t r = shift_rne(sig, 52 - M);
    bits = (static_cast<uint32_t>(e + kBias - 1) << M) + static_cast<uint32_t>(r);
  } else {
    // Subnormal: value = r * 2^(1 - bias - M); r == 2^M becomes the smallest normal.
    const uint64_t r = shift_rne(sig, 52 - M + (1 - kBias - e));
    bits = static_cast<uint32_t>(r);
  }
  return static_cast<uint16_t>(sign | bits);
}

// ---------------------------------------------------------------------------------------------
// dtypes as they appear in files

enum class FileDType { F16, BF16, F32, F64, I8 };

struct FileDTypeInfo {
  const char* name;
  FileDType dt;
  size_t size;
};

constexpr FileDTypeInfo kSupported[] = {
    {"F16", FileDType::F16, 2}, {"BF16", FileDType::BF16, 2}, {"F32", FileDType::F32, 4}, {"F64", FileDType::F64, 8},
    {"I8", FileDType::I8, 1}};

// Valid safetensors dtypes that libnn does not load.
constexpr const char* kUnsupported[] = {"BOOL", "U8", "I16", "U16", "I32", "U32", "I64", "U64",
                                        "F8_E4M3", "F8_E5M2", "F8_E8M0", "F4", "F6_E2M3", "F6_E3M2", "C64"};

const FileDTypeInfo& info_of(FileDType dt) {
  for (const auto& i : kSupported)
    if (i.dt == dt) return i;
  return kSupported[2];
}

std::string squote(const std::string& s) { return "'" + s + "'"; }

// ---------------------------------------------------------------------------------------------
// Loading

[[noreturn]] void load_fail(const std::string& path, const std::string& msg) {
  throw Error("load_safetensors: " + squote(path) + ": " + msg);
}

[[noreturn]] void load_fail(const std::string& path, const std::string& name, const std::string& msg) {
  throw Error("load_safetensors: " + squote(path) + ": tensor " + squote(name) + ": " + msg);
}

std::string errno_str(int e) { return e ? std::strerror(e) : "unknown error"; }

struct Entry {
  std::string name;
  FileDType dt;
  Shape shape;
  uint64_t begin, end;
};

// Reads one non-negative JSON integer; false when `v` is not one.
bool get_u64(const nlohmann::json& v, uint64_t* out) {
  if (v.is_number_unsigned()) {
    *out = v.get<uint64_t>();
    return true;
  }
  if (v.is_number_integer()) {
    const int64_t s = v.get<int64_t>();
    if (s < 0) return false;
    *out = static_cast<uint64_t>(s);
    return true;
  }
  return false;
}

Entry parse_entry(const std::string& path, const std::string& name, const nlohmann::json& v,
                  uint64_t data_size) {
  if (!v.is_object()) load_fail(path, name, "header entry is not a JSON object");
  Entry en;
  en.name = name;

  auto it = v.find("dtype");
  if (it == v.end()) load_fail(path, name, "header entry has no \"dtype\"");
  if (!it->is_string()) load_fail(path, name, "\"dtype\" is not a string");
  const std::string dts = it->get<std::string>();
  const FileDTypeInfo* info = nullptr;
  for (const auto& s : kSupported)
    if (dts == s.name) info = &s;
  if (!info) {
    for (const char* u : kUnsupported)
      if (dts == u)
        load_fail(path, name, "unsupported dtype " + squote(dts) + " (libnn loads F16, BF16, F32 and F64)");
    load_fail(path, name, "unknown dtype " + squote(dts));
  }
  en.dt = info->dt;

  it = v.find("shape");
  if (it == v.end()) load_fail(path, name, "header entry has no \"shape\"");
  if (!it->is_array()) load_fail(path, name, "\"shape\" is not an array");
  for (const auto& d : *it) {
    if (!d.is_number_integer()) load_fail(path, name, "\"shape\" has a non-integer entry " + d.dump());
    if (d.is_number_unsigned()) {
      const uint64_t u = d.get<uint64_t>();
      if (u > static_cast<uint64_t>(std::numeric_limits<int64_t>::max()))
        load_fail(path, name, "dimension " + std::to_string(u) + " is too large");
      en.shape.push_back(static_cast<int64_t>(u));
    } else {
      const int64_t s = d.get<int64_t>();
      if (s < 0) load_fail(path, name, "negative dimension " + std::to_string(s) + " in \"shape\"");
      en.shape.push_back(s);
    }
  }
  // The product of max(dim, 1) must fit in int64 (Tensor::empty computes exactly these strides).
  int64_t span = 1;
  bool has_zero = false;
  for (int64_t d : en.shape) {
    if (d == 0) has_zero = true;
    if (__builtin_mul_overflow(span, std::max<int64_t>(d, 1), &span))
      load_fail(path, name, "shape " + shape_str(en.shape) + " is too large");
  }
  const uint64_t numel = has_zero ? 0 : static_cast<uint64_t>(span);
  uint64_t nbytes = 0;
  if (__builtin_mul_overflow(numel, static_cast<uint64_t>(info->size), &nbytes))
    load_fail(path, name, "shape " + shape_str(en.shape) + " is too large");

  it = v.find("data_offsets");
  if (it == v.end()) load_fail(path, name, "header entry has no \"data_offsets\"");
  if (!it->is_array() || it->size() != 2 || !get_u64((*it)[0], &en.begin) || !get_u64((*it)[1], &en.end))
    load_fail(path, name, "\"data_offsets\" must be an array of two non-negative integers, got " + it->dump());
  const std::string offs = "[" + std::to_string(en.begin) + "," + std::to_string(en.end) + "]";
  if (en.begin > en.end) load_fail(path, name, "data_offsets " + offs + " have begin > end");
  if (en.end > data_size)
    load_fail(path, name, "data_offsets " + offs + " extend beyond the data section (" +
                              std::to_string(data_size) + " bytes; file truncated?)");
  if (en.end - en.begin != nbytes)
    load_fail(path, name, "data_offsets " + offs + " hold " + std::to_string(en.end - en.begin) + " bytes, but " +
                              dts + " " + shape_str(en.shape) + " needs " + std::to_string(nbytes));
  return en;
}

// Where the loader's bytes come from: a file read piece by piece (weights are not held twice in memory) or a
// buffer. read() copies exactly n bytes at pos or raises nn::Error; `what` is "header" or "tensor 'name'".
class FileBytes {
 public:
  FileBytes(const std::string& path) : path_(path) {
    std::error_code ec;
    if (std::filesystem::is_directory(path, ec)) load_fail(path, "is a directory, not a file");
    errno = 0;
    f_.open(path, std::ios::binary);
    if (!f_.is_open()) load_fail(path, "cannot open: " + errno_str(errno));
    f_.seekg(0, std::ios::end);
    const std::streamoff end = f_.tellg();
    if (!f_ || end < 0) load_fail(path, "cannot determine the file size");
    size_ = static_cast<uint64_t>(end);
  }
  uint64_t size() const { return size_; }
  void read(const std::string& what, uint64_t pos, void* dst, uint64_t n) {
    if (n == 0) return;
    f_.clear();
    f_.seekg(static_cast<std::streamoff>(pos));
    f_.read(static_cast<char*>(dst), static_cast<std::streamsize>(n));
    if (!f_ || static_cast<uint64_t>(f_.gcount()) != n)
      load_fail(path_, what + ": read of " + std::to_string(n) + " bytes at offset " + std::to_string(pos) +
                           " failed (file changed while reading?)");
  }

 private:
  std::string path_;
  std::ifstream f_;
  uint64_t size_ = 0;
};

class BufferBytes {
 public:
  BufferBytes(const void* data, size_t size, const std::string& source)
      : data_(static_cast<const unsigned char*>(data)), size_(size), source_(source) {}
  uint64_t size() const { return size_; }
  void read(const std::string& what, uint64_t pos, void* dst, uint64_t n) {
    if (n == 0) return;
    if (pos > size_ || n > size_ - pos)
      load_fail(source_, what + ": " + std::to_string(n) + " bytes at offset " + std::to_string(pos) +
                             " are beyond the end (" + std::to_string(size_) + " bytes)");
    std::memcpy(dst, data_ + pos, static_cast<size_t>(n));
  }

 private:
  const unsigned char* data_;
  uint64_t size_;
  std::string source_;
};

// ---------------------------------------------------------------------------------------------
// Saving

[[noreturn]] void save_fail(const std::string& path, const std::string& msg) {
  throw Error("save_safetensors: " + squote(path) + ": " + msg);
}


template <class S>
void write_converted(AtomicFile& out, const S* src, int64_t n, FileDType dt) {
  const size_t esize = info_of(dt).size;
  std::vector<unsigned char> buf(std::min<int64_t>(n, kChunkElems) * esize);
  for (int64_t i0 = 0; i0 < n; i0 += kChunkElems) {
    const int64_t m = std::min<int64_t>(kChunkElems, n - i0);
    unsigned char* b = buf.data();
    for (int64_t i = 0; i < m; ++i) {
      const S v = src[i0 + i];
      switch (dt) {
        case FileDType::F16: {
          const uint16_t h = f16_from_double(static_cast<double>(v));
          std::memcpy(b + i * 2, &h, 2);
          break;
        }
        case FileDType::BF16: {
          const uint16_t h = bf16_from_double(static_cast<double>(v));
          std::memcpy(b + i * 2, &h, 2);
          break;
        }
        case FileDType::F32: {
          const float f = static_cast<float>(v);
          std::memcpy(b + i * 4, &f, 4);
          break;
        }
        case FileDType::F64: {
          const double d = static_cast<double>(v);
          std::memcpy(b + i * 8, &d, 8);
          break;
        }
        case FileDType::I8: b[i] = static_cast<unsigned char>(static_cast<int8_t>(v)); break;  // checked by the caller
      }
    }
    out.write(b, static_cast<size_t>(m) * esize);
  }
}

}  // namespace

// -------------------------------------------------------------------------------------------------

uint16_t f16_from_double(double v) { return narrow_from_double<5, 10>(v); }
uint16_t bf16_from_double(double v) { return narrow_from_double<8, 7>(v); }

float f16_to_float(uint16_t h) {
  const uint32_t sign = static_cast<uint32_t>(h & 0x8000) << 16;
  const uint32_t exp = (h >> 10) & 0x1f;
  const uint32_t man = h & 0x3ff;
  if (exp == 0) {
    // Zero or subnormal: man * 2^-24, exact in float.
    uint32_t b;
    const float f = static_cast<float>(man) * (1.0f / 16777216.0f);
    std::memcpy(&b, &f, 4);
    return float_from_bits(b | sign);
  }
  if (exp == 0x1f) return float_from_bits(sign | 0x7f800000u | (man << 13));
  return float_from_bits(sign | ((exp + 112) << 23) | (man << 13));
}

float bf16_to_float(uint16_t b) { return float_from_bits(static_cast<uint32_t>(b) << 16); }

bool TensorFile::has(const std::string& name) const { return tensors.count(name) != 0; }

const Tensor& TensorFile::get(const std::string& name, const Shape& expect) const {
  auto it = tensors.find(name);
  if (it == tensors.end()) {
    std::string msg = "safetensors: " + squote(path) + ": no tensor named " + squote(name) + " (file has " +
                      std::to_string(tensors.size()) + " tensors";
    size_t shown = 0;
    for (const auto& kv : tensors) {
      if (shown == 8) {
        msg += ", ...";
        break;
      }
      msg += (shown++ ? ", " : ": ") + kv.first;
    }
    throw Error(msg + ")");
  }
  if (!expect.empty() && it->second.shape() != expect)
    throw Error("safetensors: " + squote(path) + ": tensor " + squote(name) + " has shape " +
                shape_str(it->second.shape()) + ", expected " + shape_str(expect));
  return it->second;
}

namespace {

// The whole parser; `path` names the bytes in messages.
template <class Bytes>
TensorFile parse_bytes(Bytes& f, const std::string& path) {
  TensorFile tf;
  tf.path = path;
  const uint64_t fsize = f.size();
  if (fsize < 8)
    load_fail(path, "file is " + std::to_string(fsize) + " bytes, too short for the 8-byte header length");

  unsigned char lenb[8];
  f.read("header", 0, lenb, 8);
  uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | lenb[i];
  if (n > kMaxHeaderBytes)
    load_fail(path, "header length " + std::to_string(n) + " exceeds the 100 MB limit (not a safetensors file?)");
  if (n > fsize - 8)
    load_fail(path, "header length " + std::to_string(n) + " exceeds the file size (" + std::to_string(fsize) +
                        " bytes; file truncated?)");
  std::string header(static_cast<size_t>(n), '\0');
  f.read("header", 8, header.data(), n);
  // nlohmann's lexer takes a NUL byte for the end of input, which would accept "{}\0<garbage>".
  const size_t nul = header.find('\0');
  if (nul != std::string::npos)
    load_fail(path, "header is not valid JSON: it contains a NUL byte at offset " + std::to_string(nul));

  // Parse, rejecting duplicate keys (nlohmann keeps the last one silently). keys_at[d] holds the
  // keys seen so far in the object whose keys are at depth d; depth 1 is the top level.
  std::vector<std::set<std::string>> keys_at;
  auto cb = [&](int depth, nlohmann::json::parse_event_t ev, nlohmann::json& parsed) {
    // A valid header nests 3 levels deep; refusing deep nesting early bounds time and memory.
    if (depth > kMaxHeaderDepth)
      load_fail(path, "header JSON nests deeper than " + std::to_string(kMaxHeaderDepth) + " levels");
    if (ev == nlohmann::json::parse_event_t::object_start) {
      if (keys_at.size() < static_cast<size_t>(depth) + 2) keys_at.resize(depth + 2);
      keys_at[depth + 1].clear();
    } else if (ev == nlohmann::json::parse_event_t::key) {
      if (keys_at.size() <= static_cast<size_t>(depth)) keys_at.resize(depth + 1);
      auto& seen = keys_at[depth];
      const std::string k = parsed.get<std::string>();
      if (!seen.insert(k).second) {
        if (depth == 1) load_fail(path, k, "duplicate tensor name in header");
        load_fail(path, "duplicate key " + squote(k) + " in header");
      }
    }
    return true;
  };
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(header.begin(), header.end(), cb);
  } catch (const nlohmann::json::exception& e) {
    load_fail(path, std::string("header is not valid JSON: ") + e.what());
  }
  if (!j.is_object()) load_fail(path, std::string("header is a JSON ") + j.type_name() + ", not an object");

  const uint64_t data_start = 8 + n;
  const uint64_t data_size = fsize - data_start;
  std::vector<Entry> entries;
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (it.key() == "__metadata__") {
      if (it->is_null()) continue;
      if (!it->is_object()) load_fail(path, "\"__metadata__\" is not a JSON object");
      for (auto m = it->begin(); m != it->end(); ++m) {
        if (!m->is_string())
          load_fail(path, "\"__metadata__\" value for key " + squote(m.key()) + " is not a string");
        tf.metadata[m.key()] = m->get<std::string>();
      }
      continue;
    }
    entries.push_back(parse_entry(path, it.key(), *it, data_size));
  }

  // Overlap check over the byte ranges (empty ranges hold no bytes and overlap nothing).
  std::vector<const Entry*> order;
  for (const auto& e : entries)
    if (e.end > e.begin) order.push_back(&e);
  std::sort(order.begin(), order.end(), [](const Entry* a, const Entry* b) {
    return a->begin != b->begin ? a->begin < b->begin : a->end < b->end;
  });
  for (size_t i = 1; i < order.size(); ++i) {
    const Entry* a = order[i - 1];
    const Entry* b = order[i];
    if (b->begin < a->end)
      load_fail(path, b->name, "data overlaps tensor " + squote(a->name) + " (data_offsets [" +
                                   std::to_string(b->begin) + "," + std::to_string(b->end) + "] and [" +
                                   std::to_string(a->begin) + "," + std::to_string(a->end) + "])");
  }

  for (const auto& e : entries) {
    const uint64_t pos = data_start + e.begin;
    const uint64_t nbytes = e.end - e.begin;
    Tensor t;
    switch (e.dt) {
      case FileDType::F32:
        t = Tensor::empty(e.shape, DType::F32);
        f.read("tensor " + squote(e.name), pos, t.raw_data(), nbytes);
        break;
      case FileDType::F64:
        t = Tensor::empty(e.shape, DType::F64);
        f.read("tensor " + squote(e.name), pos, t.raw_data(), nbytes);
        break;
      case FileDType::F16:
      case FileDType::BF16: {
        t = Tensor::empty(e.shape, DType::F32);
        float* dst = t.data<float>();
        const int64_t numel = static_cast<int64_t>(nbytes / 2);
        std::vector<uint16_t> buf(std::min<int64_t>(numel, kChunkElems));
        for (int64_t i0 = 0; i0 < numel; i0 += kChunkElems) {
          const int64_t m = std::min<int64_t>(kChunkElems, numel - i0);
          f.read("tensor " + squote(e.name), pos + static_cast<uint64_t>(i0) * 2, buf.data(),
                     static_cast<uint64_t>(m) * 2);
          if (e.dt == FileDType::F16)
            for (int64_t i = 0; i < m; ++i) dst[i0 + i] = f16_to_float(buf[i]);
          else
            for (int64_t i = 0; i < m; ++i) dst[i0 + i] = bf16_to_float(buf[i]);
        }
        break;
      }
      case FileDType::I8: {
        t = Tensor::empty(e.shape, DType::F32);
        std::vector<int8_t> buf(static_cast<size_t>(nbytes));
        f.read("tensor " + squote(e.name), pos, buf.data(), nbytes);
        float* dst = t.data<float>();
        for (size_t i = 0; i < buf.size(); ++i) dst[i] = buf[i];
        break;
      }
    }
    tf.tensors.emplace(e.name, std::move(t));
  }
  return tf;
}

}  // namespace

TensorFile load_safetensors(const std::string& path) {
  FileBytes f(path);
  return parse_bytes(f, path);
}

TensorFile parse_safetensors(const void* data, size_t size, const std::string& source) {
  BufferBytes b(data, size, source);
  return parse_bytes(b, source);
}

namespace {
// I8 storage holds integers in [-128, 127] only: anything else is an error naming the tensor.
void check_int8_values(const std::string& path, const std::string& name, const Tensor& t) {
  const std::vector<double> v = t.to_vector();
  for (size_t i = 0; i < v.size(); ++i)
    if (!(v[i] == std::nearbyint(v[i]) && v[i] >= -128 && v[i] <= 127))
      save_fail(path, "tensor " + squote(name) + " stored as I8 holds " + std::to_string(v[i]) + " at element " +
                          std::to_string(i) + " (not an integer in [-128, 127])");
}
}  // namespace

void save_safetensors(const std::string& path, const std::map<std::string, Tensor>& tensors,
                      const std::map<std::string, std::string>& metadata, StoreType store_all,
                      const std::map<std::string, StoreType>& per_tensor) {
  struct Item {
    const std::string* name;
    Tensor t;
    FileDType dt;
    uint64_t nbytes;
  };
  std::vector<Item> items;
  using ojson = nlohmann::ordered_json;  // keeps st_io.py's key order: dtype, shape, data_offsets
  ojson header = ojson::object();
  uint64_t off = 0;
  for (const auto& kv : tensors) {  // std::map: sorted by name
    const std::string& name = kv.first;
    const Tensor& t = kv.second;
    if (name == "__metadata__") save_fail(path, "tensor name '__metadata__' is reserved for the metadata");
    if (!t.defined()) save_fail(path, "tensor " + squote(name) + " is undefined");
    FileDType dt = FileDType::F32;
    const auto own = per_tensor.find(name);
    const StoreType store = own != per_tensor.end() ? own->second : store_all;
    switch (store) {
      case StoreType::Keep: dt = t.dtype() == DType::F64 ? FileDType::F64 : FileDType::F32; break;
      case StoreType::F32: dt = FileDType::F32; break;
      case StoreType::F16: dt = FileDType::F16; break;
      case StoreType::BF16: dt = FileDType::BF16; break;
      case StoreType::F64: dt = FileDType::F64; break;
      case StoreType::I8:
        check_int8_values(path, name, t);
        dt = FileDType::I8;
        break;
    }
    const uint64_t nbytes = static_cast<uint64_t>(t.numel()) * info_of(dt).size;
    ojson e = ojson::object();
    e["dtype"] = info_of(dt).name;
    e["shape"] = ojson::array();
    for (int64_t d : t.shape()) e["shape"].push_back(d);
    e["data_offsets"] = ojson::array({off, off + nbytes});
    header[name] = std::move(e);
    items.push_back({&name, t, dt, nbytes});
    off += nbytes;
  }
  if (!metadata.empty()) {
    ojson m = ojson::object();
    for (const auto& kv : metadata) m[kv.first] = kv.second;
    header["__metadata__"] = std::move(m);
  }
  std::string hs;
  try {
    hs = header.dump(-1, ' ', /*ensure_ascii=*/true);
  } catch (const nlohmann::json::exception& e) {
    save_fail(path, std::string("tensor names and metadata must be valid UTF-8: ") + e.what());
  }
  hs.append((8 - hs.size() % 8) % 8, ' ');

  unsigned char lenb[8];
  for (int i = 0; i < 8; ++i) lenb[i] = static_cast<unsigned char>(static_cast<uint64_t>(hs.size()) >> (8 * i));

  AtomicFile out(path, "save_safetensors");
  out.write(lenb, 8);
  out.write(hs.data(), hs.size());
  for (const auto& it : items) {
    const Tensor c = it.t.contiguous();
    const bool same = (it.dt == FileDType::F32 && c.dtype() == DType::F32) ||
                      (it.dt == FileDType::F64 && c.dtype() == DType::F64);
    if (same)
      out.write(c.raw_data(), static_cast<size_t>(it.nbytes));
    else if (c.dtype() == DType::F32)
      write_converted(out, c.data<float>(), c.numel(), it.dt);
    else
      write_converted(out, c.data<double>(), c.numel(), it.dt);
  }
  out.commit();
}

}  // namespace nn
