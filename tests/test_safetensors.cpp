// Tests for nn/safetensors.h: round trips, 16-bit storage, layout compatibility with
// tests/reference/st_io.py, validation of malformed files, and atomic writes.
#include "nn/safetensors.h"
#include "nn/atomic_file.h"

#include <unistd.h>

#include <algorithm>
#include <catch2/catch.hpp>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <string>
#include <vector>

namespace fs = std::filesystem;
using Catch::Contains;
using nn::DType;
using nn::Shape;
using nn::Tensor;

namespace {

// A fresh directory per test, removed afterwards.
struct TempDir {
  fs::path dir;
  TempDir() {
    static int counter = 0;
    std::random_device rd;
    dir = fs::temp_directory_path() / ("nn_st_test_" + std::to_string(::getpid()) + "_" +
                                       std::to_string(counter++) + "_" + std::to_string(rd()));
    fs::create_directories(dir);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
  std::string file(const std::string& name) const { return (dir / name).string(); }
  std::vector<std::string> list() const {
    std::vector<std::string> v;
    for (const auto& e : fs::directory_iterator(dir)) v.push_back(e.path().filename().string());
    std::sort(v.begin(), v.end());
    return v;
  }
};

void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  REQUIRE(f.good());
}

std::string read_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  REQUIRE(f.is_open());
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

std::string le64(uint64_t v) {
  std::string s(8, '\0');
  for (int i = 0; i < 8; ++i) s[i] = static_cast<char>((v >> (8 * i)) & 0xff);
  return s;
}

// A file with the given JSON header (padded with spaces to a multiple of 8) and data bytes.
std::string st_file(const std::string& header, const std::string& data) {
  std::string h = header;
  h.append((8 - h.size() % 8) % 8, ' ');
  return le64(h.size()) + h + data;
}

std::string f32_bytes(std::initializer_list<float> v) {
  std::string s;
  for (float f : v) s.append(reinterpret_cast<const char*>(&f), 4);
  return s;
}

// Element bit patterns in row-major order (exact comparison, NaN payloads and -0 included).
std::vector<uint64_t> bits_of(const Tensor& t) {
  const Tensor c = t.contiguous();
  std::vector<uint64_t> out(static_cast<size_t>(c.numel()));
  const size_t es = nn::dtype_size(c.dtype());
  const auto* p = static_cast<const unsigned char*>(c.raw_data());
  for (size_t i = 0; i < out.size(); ++i) {
    uint64_t b = 0;
    std::memcpy(&b, p + i * es, es);
    out[i] = b;
  }
  return out;
}

uint32_t fbits(float f) {
  uint32_t b;
  std::memcpy(&b, &f, 4);
  return b;
}
float from_fbits(uint32_t b) {
  float f;
  std::memcpy(&f, &b, 4);
  return f;
}

double from_dbits(uint64_t b) {
  double d;
  std::memcpy(&d, &b, 8);
  return d;
}

// Independent reference for rounding to a 16-bit binary format: nearest value from a table of
// all finite values built from the format's definition, ties to the even bit pattern.
struct Format16 {
  int E, M;
  std::vector<double> vals;  // non-negative finite values, ascending, index == bit pattern
  uint16_t inf_bits;
  double overflow;  // |x| >= overflow rounds to inf

  Format16(int e, int m) : E(e), M(m) {
    const int bias = (1 << (E - 1)) - 1;
    inf_bits = static_cast<uint16_t>(((1 << E) - 1) << M);
    for (uint32_t b = 0; b < inf_bits; ++b) {
      const int ex = static_cast<int>(b >> M);
      const double man = static_cast<double>(b & ((1u << M) - 1));
      vals.push_back(ex == 0 ? std::ldexp(man, 1 - bias - M) : std::ldexp(man + std::ldexp(1.0, M), ex - bias - M));
    }
    const double ulp_max = vals.back() - vals[vals.size() - 2];
    overflow = vals.back() + ulp_max / 2;
  }
  double value(uint16_t b) const {  // finite patterns only
    const double v = vals[b & 0x7fff];
    return (b & 0x8000) ? -v : v;
  }
  uint16_t round(double x) const {  // x not NaN
    const uint16_t sign = std::signbit(x) ? 0x8000 : 0;
    const double a = std::fabs(x);
    if (a >= overflow) return sign | inf_bits;
    const size_t i = static_cast<size_t>(std::upper_bound(vals.begin(), vals.end(), a) - vals.begin()) - 1;
    if (vals[i] == a || i + 1 == vals.size()) return static_cast<uint16_t>(sign | i);
    const double d_lo = a - vals[i], d_hi = vals[i + 1] - a;
    size_t r = d_lo < d_hi ? i : d_hi < d_lo ? i + 1 : ((i & 1) ? i + 1 : i);
    return static_cast<uint16_t>(sign | r);
  }
  bool is_nan(uint16_t b) const { return (b & inf_bits) == inf_bits && (b & ((1u << M) - 1)) != 0; }
};

// Inputs that stress rounding: every midpoint between neighbours, one double/float ulp either
// side of it, plus random float bit patterns and random doubles over the format's range.
std::vector<double> rounding_inputs(const Format16& fmt, bool as_float) {
  std::vector<double> xs;
  auto push = [&](double v) {
    if (as_float) REQUIRE(static_cast<double>(static_cast<float>(v)) == v);  // inputs are floats
    xs.push_back(v), xs.push_back(-v);
  };
  for (size_t i = 0; i + 1 < fmt.vals.size(); ++i) {
    const double mid = (fmt.vals[i] + fmt.vals[i + 1]) / 2;
    push(mid);
    if (as_float) {
      const float mf = static_cast<float>(mid);
      REQUIRE(static_cast<double>(mf) == mid);  // midpoints are exact in float
      push(std::nextafter(mf, 0.0f));
      push(std::nextafter(mf, std::numeric_limits<float>::infinity()));
    } else {
      push(std::nextafter(mid, 0.0));
      push(std::nextafter(mid, std::numeric_limits<double>::infinity()));
    }
  }
  push(fmt.overflow);
  if (as_float)
    push(std::nextafter(static_cast<float>(fmt.overflow), 0.0f));
  else
    push(std::nextafter(fmt.overflow, 0.0));
  std::mt19937_64 rng(1234);
  for (int k = 0; k < 200000; ++k) {
    if (as_float) {
      const float f = from_fbits(static_cast<uint32_t>(rng()));
      if (!std::isnan(f)) xs.push_back(f);
    } else {
      const double mant = std::uniform_real_distribution<double>(1.0, 2.0)(rng);
      const int ex = std::uniform_int_distribution<int>(-160, 140)(rng);
      xs.push_back((rng() & 1 ? -1 : 1) * std::ldexp(mant, ex));
    }
  }
  return xs;
}

void check_converter_against_reference(const Format16& fmt, uint16_t (*narrow)(double)) {
  for (bool as_float : {true, false}) {
    const auto xs = rounding_inputs(fmt, as_float);
    size_t bad = 0;
    for (double x : xs) {
      const uint16_t got = narrow(x), want = fmt.round(x);
      if (got != want && bad++ < 5) {
        INFO("x = " << x << " (" << (as_float ? "float" : "double") << ") got 0x" << std::hex << got
                    << " want 0x" << want);
        CHECK(got == want);
      }
    }
    INFO((as_float ? "float" : "double") << " inputs: " << xs.size());
    REQUIRE(bad == 0);
  }
}

const std::string kEntryW = R"({"dtype":"F32","shape":[2],"data_offsets":[0,8]})";

}  // namespace

// ---------------------------------------------------------------------------------------------

TEST_CASE("safetensors: F32 and F64 tensors round trip exactly - any layout", "[safetensors]") {
  TempDir td;
  const std::string path = td.file("model.safetensors");
  std::mt19937_64 rng(7);
  std::normal_distribution<double> nd(0.0, 3.0);
  auto rnd = [&](const Shape& s, DType dt) {
    Tensor t = Tensor::empty(s, dt);
    if (dt == DType::F32)
      for (int64_t i = 0; i < t.numel(); ++i) t.data<float>()[i] = static_cast<float>(nd(rng));
    else
      for (int64_t i = 0; i < t.numel(); ++i) t.data<double>()[i] = nd(rng);
    return t;
  };

  std::map<std::string, Tensor> in;
  in["a.scalar"] = Tensor::scalar(3.25);
  in["b.special"] = Tensor::from_data(
      {7}, std::vector<float>{-0.0f, std::numeric_limits<float>::denorm_min(), std::numeric_limits<float>::max(),
                              std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity(),
                              std::numeric_limits<float>::quiet_NaN(), 0.1f});
  in["c.mat64"] = rnd({3, 4}, DType::F64);
  in["d.empty"] = Tensor::zeros({2, 0, 3});
  const Tensor base = rnd({2, 3, 4}, DType::F32);
  in["e.permuted"] = base.permute({2, 0, 1});
  REQUIRE_FALSE(in["e.permuted"].is_contiguous());
  in["f.sliced64"] = rnd({5, 6}, DType::F64).slice(1, 1, 6, 2).slice(0, 1, 4);
  REQUIRE_FALSE(in["f.sliced64"].is_contiguous());
  in["g.expanded"] = rnd({3, 1}, DType::F32).expand({3, 4});
  in["h.scalar64"] = Tensor::scalar(-1.0 / 3.0, DType::F64);
  in["layer1.0.conv.weight"] = rnd({4, 3, 3, 3}, DType::F32);

  nn::save_safetensors(path, in);
  const nn::TensorFile tf = nn::load_safetensors(path);
  REQUIRE(tf.path == path);
  REQUIRE(tf.metadata.empty());
  REQUIRE(tf.tensors.size() == in.size());
  uint64_t total = 0;
  for (const auto& kv : in) {
    INFO("tensor " << kv.first);
    REQUIRE(tf.has(kv.first));
    const Tensor& got = tf.get(kv.first, kv.second.dim() ? kv.second.shape() : Shape{});
    REQUIRE(got.dtype() == kv.second.dtype());
    REQUIRE(got.shape() == kv.second.shape());
    // (Tensor::is_contiguous() reports false for freshly made tensors with a zero dim.)
    if (got.numel() > 0) REQUIRE(got.is_contiguous());
    REQUIRE(bits_of(got) == bits_of(kv.second));
    total += static_cast<uint64_t>(kv.second.numel()) * nn::dtype_size(kv.second.dtype());
  }
  // The permuted tensor really is stored in its logical (row-major) order.
  REQUIRE(tf.get("e.permuted").at({3, 1, 2}) == base.at({1, 2, 3}));

  // Layout: u64 header length (multiple of 8), header, then exactly the tensor bytes,
  // tensors in name order with increasing offsets.
  const std::string bytes = read_bytes(path);
  REQUIRE(bytes.size() >= 8);
  uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | static_cast<unsigned char>(bytes[i]);
  REQUIRE(n % 8 == 0);
  REQUIRE(bytes.size() == 8 + n + total);
  const std::string header = bytes.substr(8, n);
  size_t prev = 0;
  for (const auto& kv : in) {
    const size_t at = header.find("\"" + kv.first + "\":");
    REQUIRE(at != std::string::npos);
    REQUIRE(at >= prev);
    prev = at;
  }
  REQUIRE(header.find("__metadata__") == std::string::npos);
}

TEST_CASE("safetensors: metadata round trips", "[safetensors]") {
  TempDir td;
  const std::map<std::string, std::string> meta = {
      {"format", "pt"}, {"epoch", "12"}, {"empty", ""}, {"note", "caf\xc3\xa9 \xe2\x9c\x93 \"quoted\"\n\ttab\\"}};
  const std::string p1 = td.file("with_tensor.safetensors");
  nn::save_safetensors(p1, {{"w", Tensor::full({2}, 1.5)}}, meta);
  auto tf = nn::load_safetensors(p1);
  REQUIRE(tf.metadata == meta);
  REQUIRE(tf.get("w").to_vector() == std::vector<double>{1.5, 1.5});

  // Metadata only, no tensors.
  const std::string p2 = td.file("meta_only.safetensors");
  nn::save_safetensors(p2, {}, meta);
  tf = nn::load_safetensors(p2);
  REQUIRE(tf.tensors.empty());
  REQUIRE(tf.metadata == meta);

  // No tensors, no metadata: still a valid file.
  const std::string p3 = td.file("nothing.safetensors");
  nn::save_safetensors(p3, {});
  tf = nn::load_safetensors(p3);
  REQUIRE(tf.tensors.empty());
  REQUIRE(tf.metadata.empty());
}

TEST_CASE("safetensors: F16 converter", "[safetensors]") {
  using nn::f16_from_double;
  using nn::f16_to_float;
  const double inf = std::numeric_limits<double>::infinity();
  // Known encodings.
  CHECK(f16_from_double(0.0) == 0x0000);
  CHECK(f16_from_double(-0.0) == 0x8000);
  CHECK(f16_from_double(1.0) == 0x3c00);
  CHECK(f16_from_double(-2.0) == 0xc000);
  CHECK(f16_from_double(0.5) == 0x3800);
  CHECK(f16_from_double(65504.0) == 0x7bff);                   // max finite
  CHECK(f16_from_double(65519.99) == 0x7bff);                  // just below max + ulp/2
  CHECK(f16_from_double(65520.0) == 0x7c00);                   // max + ulp/2 ties to inf
  CHECK(f16_from_double(1e6) == 0x7c00);
  CHECK(f16_from_double(inf) == 0x7c00);
  CHECK(f16_from_double(-inf) == 0xfc00);
  CHECK(f16_from_double(std::ldexp(1.0, -14)) == 0x0400);      // smallest normal
  CHECK(f16_from_double(std::ldexp(1023.0, -24)) == 0x03ff);   // largest subnormal
  CHECK(f16_from_double(std::ldexp(1023.5, -24)) == 0x0400);   // tie, rounds up into the normals
  CHECK(f16_from_double(std::ldexp(1.0, -24)) == 0x0001);      // smallest subnormal
  CHECK(f16_from_double(std::ldexp(1.0, -25)) == 0x0000);      // tie to even (zero)
  CHECK(f16_from_double(-std::ldexp(1.0, -25)) == 0x8000);
  CHECK(f16_from_double(std::ldexp(1.0000001, -25)) == 0x0001);
  CHECK(f16_from_double(std::ldexp(3.0, -25)) == 0x0002);      // tie between 1 and 2 -> 2
  CHECK(f16_from_double(std::ldexp(5.0, -25)) == 0x0002);      // tie between 2 and 3 -> 2
  CHECK(f16_from_double(1e-30) == 0x0000);
  CHECK(f16_from_double(std::numeric_limits<double>::denorm_min()) == 0x0000);
  CHECK(f16_from_double(1.0 + std::ldexp(1.0, -11)) == 0x3c00);      // tie -> even
  CHECK(f16_from_double(1.0 + 3 * std::ldexp(1.0, -11)) == 0x3c02);  // tie -> even (up)
  CHECK(f16_from_double(2047.0 / 1024 + std::ldexp(1.0, -11)) == 0x4000);  // carry into exponent
  // Rounded once from the double: via float this would tie and round down to 0x3c00.
  CHECK(f16_from_double(1.0 + std::ldexp(1.0, -11) + std::ldexp(1.0, -40)) == 0x3c01);
  // NaN stays NaN (also a signalling NaN whose payload sits below the kept bits), sign kept.
  const Format16 fmt(5, 10);
  CHECK(fmt.is_nan(f16_from_double(std::numeric_limits<double>::quiet_NaN())));
  CHECK(fmt.is_nan(f16_from_double(-std::numeric_limits<double>::quiet_NaN())));
  CHECK((f16_from_double(-std::numeric_limits<double>::quiet_NaN()) & 0x8000) != 0);
  CHECK(fmt.is_nan(f16_from_double(from_fbits(0x7f800001u))));
  CHECK(fmt.is_nan(f16_from_double(from_dbits(0x7ff0000000000001ull))));  // signalling, low payload
  CHECK(f16_from_double(from_dbits(0xfff0000000000001ull)) >= 0xfc01);    // negative NaN

  // Widening is exact for all 65536 patterns, and narrowing it back is the identity.
  for (uint32_t b = 0; b < 0x10000; ++b) {
    const uint16_t h = static_cast<uint16_t>(b);
    const float f = f16_to_float(h);
    if (fmt.is_nan(h)) {
      REQUIRE(std::isnan(f));
      REQUIRE(std::signbit(f) == ((h & 0x8000) != 0));
      REQUIRE(fmt.is_nan(f16_from_double(f)));
      continue;
    }
    if ((h & 0x7fff) == fmt.inf_bits) {
      REQUIRE(std::isinf(f));
      REQUIRE(std::signbit(f) == ((h & 0x8000) != 0));
    } else {
      REQUIRE(static_cast<double>(f) == fmt.value(h));
      REQUIRE(std::signbit(f) == ((h & 0x8000) != 0));
    }
    REQUIRE(f16_from_double(f) == h);
  }
  check_converter_against_reference(fmt, &nn::f16_from_double);

#ifdef __FLT16_MAX__
  // Cross-check with the compiler's own conversion where it has one.
  for (bool as_float : {true, false}) {
    for (double x : rounding_inputs(fmt, as_float)) {
      const _Float16 h = as_float ? static_cast<_Float16>(static_cast<float>(x)) : static_cast<_Float16>(x);
      uint16_t hb;
      std::memcpy(&hb, &h, 2);
      if (hb != f16_from_double(x)) {
        INFO("x = " << x);
        REQUIRE(hb == f16_from_double(x));
      }
    }
  }
#endif
}

TEST_CASE("safetensors: BF16 converter", "[safetensors]") {
  using nn::bf16_from_double;
  using nn::bf16_to_float;
  const double inf = std::numeric_limits<double>::infinity();
  CHECK(bf16_from_double(0.0) == 0x0000);
  CHECK(bf16_from_double(-0.0) == 0x8000);
  CHECK(bf16_from_double(1.0) == 0x3f80);
  CHECK(bf16_from_double(-2.0) == 0xc000);
  CHECK(bf16_from_double(3.140625) == 0x4049);
  CHECK(bf16_from_double(1.0 + std::ldexp(1.0, -8)) == 0x3f80);      // tie -> even
  CHECK(bf16_from_double(1.0 + 3 * std::ldexp(1.0, -8)) == 0x3f82);  // tie -> even (up)
  CHECK(bf16_from_double(std::ldexp(255.0, 120)) == 0x7f7f);         // max finite
  CHECK(bf16_from_double(std::numeric_limits<float>::max()) == 0x7f80);  // above max + ulp/2
  CHECK(bf16_from_double(1e39) == 0x7f80);
  CHECK(bf16_from_double(inf) == 0x7f80);
  CHECK(bf16_from_double(-inf) == 0xff80);
  CHECK(bf16_from_double(std::ldexp(1.0, -126)) == 0x0080);   // smallest normal
  CHECK(bf16_from_double(std::ldexp(1.0, -133)) == 0x0001);   // smallest subnormal
  CHECK(bf16_from_double(std::ldexp(1.0, -134)) == 0x0000);   // tie to even (zero)
  CHECK(bf16_from_double(std::ldexp(3.0, -134)) == 0x0002);
  CHECK(bf16_from_double(std::numeric_limits<float>::denorm_min()) == 0x0000);
  const Format16 fmt(8, 7);
  CHECK(fmt.is_nan(bf16_from_double(std::numeric_limits<double>::quiet_NaN())));
  CHECK((bf16_from_double(-std::numeric_limits<double>::quiet_NaN()) & 0x8000) != 0);
  CHECK(fmt.is_nan(bf16_from_double(from_fbits(0x7f800001u))));  // truncation would give inf
  CHECK(fmt.is_nan(bf16_from_double(from_fbits(0xffc00000u))));
  CHECK(fmt.is_nan(bf16_from_double(from_dbits(0x7ff0000000000001ull))));
  CHECK(bf16_from_double(from_dbits(0xfff0000000000001ull)) >= 0xff81);

  for (uint32_t b = 0; b < 0x10000; ++b) {
    const uint16_t h = static_cast<uint16_t>(b);
    const float f = bf16_to_float(h);
    REQUIRE(fbits(f) == (b << 16));  // bf16 is the top half of a float
    if (fmt.is_nan(h)) {
      REQUIRE(fmt.is_nan(bf16_from_double(f)));
      continue;
    }
    if ((h & 0x7fff) != fmt.inf_bits) REQUIRE(static_cast<double>(f) == fmt.value(h));
    REQUIRE(bf16_from_double(f) == h);
  }
  check_converter_against_reference(fmt, &nn::bf16_from_double);
}

TEST_CASE("safetensors: F16 / BF16 / F32 / F64 storage", "[safetensors]") {
  TempDir td;
  const float finf = std::numeric_limits<float>::infinity();
  // Exactly representable in both F16 and BF16 (<= 8 significant bits, within F16 range).
  const std::vector<float> exact = {0.0f, -0.0f, 1.0f, -2.0f, 0.5f, 1024.0f, 3.140625f, -0.09375f,
                                    std::ldexp(1.0f, -24), 57344.0f, finf, -finf};
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> ud(-1.0f, 1.0f);
  std::vector<float> inexact;
  for (int i = 0; i < 600; ++i) inexact.push_back(ud(rng) * std::ldexp(1.0f, i % 28 - 12));  // |x| < 2^16

  struct Case {
    nn::StoreType st;
    const char* name;
    double rel;
    double sub_half_ulp;
  };
  for (const Case c : {Case{nn::StoreType::F16, "F16", std::ldexp(1.0, -11), std::ldexp(1.0, -25)},
                       Case{nn::StoreType::BF16, "BF16", std::ldexp(1.0, -8), std::ldexp(1.0, -134)}}) {
    INFO("store " << c.name);
    const std::string path = td.file(std::string(c.name) + ".safetensors");
    std::vector<float> nanv = {std::numeric_limits<float>::quiet_NaN(), -std::numeric_limits<float>::quiet_NaN()};
    const Tensor t_exact = Tensor::from_data({static_cast<int64_t>(exact.size())}, exact);
    const Tensor t_inexact = Tensor::from_data({20, 30}, inexact).transpose(0, 1);  // non-contiguous
    nn::save_safetensors(path,
                         {{"exact", t_exact}, {"inexact", t_inexact}, {"nan", Tensor::from_data({2}, nanv)},
                          {"scalar64", Tensor::scalar(0.75, DType::F64)}},
                         {}, c.st);
    const std::string bytes = read_bytes(path);
    REQUIRE(bytes.find(std::string("\"dtype\":\"") + c.name + "\"") != std::string::npos);
    REQUIRE(bytes.find("\"F32\"") == std::string::npos);
    REQUIRE(bytes.find("\"F64\"") == std::string::npos);
    uint64_t n = 0;
    for (int i = 7; i >= 0; --i) n = (n << 8) | static_cast<unsigned char>(bytes[i]);
    REQUIRE(bytes.size() == 8 + n + 2 * (exact.size() + inexact.size() + 2 + 1));

    const auto tf = nn::load_safetensors(path);
    const Tensor& e = tf.get("exact", {static_cast<int64_t>(exact.size())});
    REQUIRE(e.dtype() == DType::F32);  // 16-bit data loads as F32
    REQUIRE(bits_of(e) == bits_of(t_exact));
    const Tensor& s64 = tf.get("scalar64");
    REQUIRE(s64.dtype() == DType::F32);
    REQUIRE(s64.dim() == 0);
    REQUIRE(s64.item() == 0.75);
    const Tensor& nanl = tf.get("nan", {2});
    REQUIRE(std::isnan(nanl.at({0})));
    REQUIRE(std::isnan(nanl.at({1})));
    REQUIRE_FALSE(std::signbit(nanl.at({0})));
    REQUIRE(std::signbit(nanl.at({1})));

    const Tensor& g = tf.get("inexact", {30, 20});
    const std::vector<double> want = t_inexact.to_vector(), got = g.to_vector();
    REQUIRE(got.size() == want.size());
    size_t changed = 0;
    for (size_t i = 0; i < got.size(); ++i) {
      INFO("element " << i << ": " << want[i] << " -> " << got[i]);
      // Relative precision in the normal range; half the smallest subnormal's spacing below it.
      REQUIRE(std::fabs(got[i] - want[i]) <= std::max(c.rel * std::fabs(want[i]), c.sub_half_ulp));
      if (got[i] != want[i]) ++changed;
    }
    REQUIRE(changed > got.size() / 2);  // the data really went through 16 bits
  }

  SECTION("F64 data rounds once to F16 (no double rounding through F32)") {
    const std::string path = td.file("once.safetensors");
    const double x = 1.0 + std::ldexp(1.0, -11) + std::ldexp(1.0, -40);
    nn::save_safetensors(path, {{"x", Tensor::from_data({1}, std::vector<double>{x})}}, {}, nn::StoreType::F16);
    REQUIRE(nn::load_safetensors(path).get("x").at({0}) == 1.0 + std::ldexp(1.0, -10));
  }
  SECTION("StoreType::F32 narrows F64 data, StoreType::F64 widens F32 data") {
    const std::string path = td.file("f32f64.safetensors");
    const std::vector<double> d = {0.1, -1.0 / 3.0, 1e300};
    const std::vector<float> f = {0.1f, -1.0f / 3.0f};
    nn::save_safetensors(path, {{"d", Tensor::from_data({3}, d)}, {"f", Tensor::from_data({2}, f)}}, {},
                         nn::StoreType::F32);
    auto tf = nn::load_safetensors(path);
    REQUIRE(tf.get("d").dtype() == DType::F32);
    REQUIRE(tf.get("d").at({0}) == static_cast<double>(static_cast<float>(0.1)));
    REQUIRE(tf.get("d").at({1}) == static_cast<double>(static_cast<float>(-1.0 / 3.0)));
    REQUIRE(std::isinf(tf.get("d").at({2})));
    REQUIRE(bits_of(tf.get("f")) == bits_of(Tensor::from_data({2}, f)));
    nn::save_safetensors(path, {{"d", Tensor::from_data({3}, d)}, {"f", Tensor::from_data({2}, f)}}, {},
                         nn::StoreType::F64);
    tf = nn::load_safetensors(path);
    REQUIRE(tf.get("f").dtype() == DType::F64);
    REQUIRE(tf.get("f").at({0}) == static_cast<double>(0.1f));
    REQUIRE(tf.get("f").at({1}) == static_cast<double>(-1.0f / 3.0f));
    REQUIRE(bits_of(tf.get("d")) == bits_of(Tensor::from_data({3}, d)));
  }
}

TEST_CASE("safetensors: layout compatible with tests/reference/st_io.py", "[safetensors]") {
  TempDir td;
  SECTION("reads a hand-written file with F32, F16 and F64 tensors and metadata") {
    // st_io.save(path, {"bias": float32 [1.5, -2], "weight": float16 [[1, -2], [0.5, 65504]],
    //                   "z.scale": float64 0.1}, {"epoch": "3"})
    const std::string header =
        R"({"bias":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
        R"("weight":{"dtype":"F16","shape":[2,2],"data_offsets":[8,16]},)"
        R"("z.scale":{"dtype":"F64","shape":[],"data_offsets":[16,24]},"__metadata__":{"epoch":"3"}} )";
    REQUIRE(header.size() == 208);
    const std::string data = std::string("\x00\x00\xc0\x3f\x00\x00\x00\xc0", 8) +  // 1.5f, -2.0f
                             std::string("\x00\x3c\x00\xc0\x00\x38\xff\x7b", 8) +  // 1, -2, 0.5, 65504 (f16)
                             std::string("\x9a\x99\x99\x99\x99\x99\xb9\x3f", 8);  // 0.1
    const std::string path = td.file("ref.safetensors");
    write_bytes(path, std::string("\xd0\x00\x00\x00\x00\x00\x00\x00", 8) + header + data);
    const auto tf = nn::load_safetensors(path);
    REQUIRE(tf.tensors.size() == 3);
    REQUIRE(tf.metadata == std::map<std::string, std::string>{{"epoch", "3"}});
    const Tensor& b = tf.get("bias", {2});
    REQUIRE(b.dtype() == DType::F32);
    REQUIRE(b.to_vector() == std::vector<double>{1.5, -2.0});
    const Tensor& w = tf.get("weight", {2, 2});
    REQUIRE(w.dtype() == DType::F32);
    REQUIRE(w.to_vector() == std::vector<double>{1.0, -2.0, 0.5, 65504.0});
    const Tensor& z = tf.get("z.scale");
    REQUIRE(z.dtype() == DType::F64);
    REQUIRE(z.dim() == 0);
    REQUIRE(z.item() == 0.1);
  }
  SECTION("writes byte-for-byte what st_io.py writes") {
    // st_io.save(path, {"bias": float32 [1.5, -2], "café": float64 [[-0.25]], "z.scale": float64 0.1},
    //            {"epoch": "12", "note": "é✓", "z": "a\x7f\x01\t\"\\😀"})
    // json.dumps escapes non-ASCII and control characters as \uXXXX (surrogate pairs beyond the BMP).
    const std::string header =
        R"({"bias":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
        R"("caf\u00e9":{"dtype":"F64","shape":[1,1],"data_offsets":[8,16]},)"
        R"("z.scale":{"dtype":"F64","shape":[],"data_offsets":[16,24]},)"
        R"("__metadata__":{"epoch":"12","note":"\u00e9\u2713","z":"a\u007f\u0001\t\"\\\ud83d\ude00"}} )";
    REQUIRE(header.size() == 272);
    const std::string expected = std::string("\x10\x01\x00\x00\x00\x00\x00\x00", 8) + header +
                                 std::string("\x00\x00\xc0\x3f\x00\x00\x00\xc0", 8) +
                                 std::string("\x00\x00\x00\x00\x00\x00\xd0\xbf", 8) +
                                 std::string("\x9a\x99\x99\x99\x99\x99\xb9\x3f", 8);
    const std::string path = td.file("ours.safetensors");
    nn::save_safetensors(path,
                         {{"bias", Tensor::from_data({2}, std::vector<float>{1.5f, -2.0f})},
                          {"caf\xc3\xa9", Tensor::from_data({1, 1}, std::vector<double>{-0.25})},
                          {"z.scale", Tensor::scalar(0.1, DType::F64)}},
                         {{"epoch", "12"},
                          {"note", "\xc3\xa9\xe2\x9c\x93"},
                          {"z", "a\x7f\x01\t\"\\\xf0\x9f\x98\x80"}});
    REQUIRE(read_bytes(path) == expected);
    const auto tf = nn::load_safetensors(path);
    REQUIRE(tf.get("caf\xc3\xa9", {1, 1}).item() == -0.25);
    REQUIRE(tf.metadata.at("note") == "\xc3\xa9\xe2\x9c\x93");
    REQUIRE(tf.metadata.at("z") == "a\x7f\x01\t\"\\\xf0\x9f\x98\x80");
  }
  SECTION("a header that is already a multiple of 8 bytes gets no padding") {
    const std::string header = R"({"fc.0.weight":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
    REQUIRE(header.size() == 64);
    const std::string path = td.file("aligned.safetensors");
    nn::save_safetensors(path, {{"fc.0.weight", Tensor::from_data({2}, std::vector<float>{1.5f, -2.0f})}});
    REQUIRE(read_bytes(path) == le64(64) + header + f32_bytes({1.5f, -2.0f}));
  }
}

TEST_CASE("safetensors: malformed files raise nn::Error naming the file and tensor", "[safetensors]") {
  TempDir td;
  struct Bad {
    const char* label;
    std::string bytes;
    std::vector<std::string> needles;  // besides the path
  };
  const std::string d8 = f32_bytes({1.0f, 2.0f});
  auto entry = [](const std::string& name, const std::string& body) { return "\"" + name + "\":" + body; };
  const std::vector<Bad> cases = {
      {"empty file", "", {"too short"}},
      {"7 bytes", std::string(7, '\0'), {"too short"}},
      {"header length beyond file", le64(1000) + std::string(10, ' '), {"header length 1000", "exceeds the file size"}},
      {"header length absurd", le64(200ull << 20) + std::string(16, ' '), {"100 MB"}},
      {"header length u64 max", le64(~0ull) + std::string(16, ' '), {"100 MB"}},
      {"header length 0", le64(0), {"not valid JSON"}},
      {"not JSON", st_file("{not json", d8), {"not valid JSON"}},
      {"JSON cut short", st_file("{\"layer.w\":" + kEntryW.substr(0, 20), ""), {"not valid JSON"}},
      {"NUL padding", le64(8) + std::string("{}\0\0\0\0\0\0", 8), {"NUL byte"}},
      {"NUL then garbage", le64(16) + std::string("{}\0{\"x\":1}", 10) + std::string(6, ']'), {"NUL byte"}},
      {"JSON array", st_file("[1,2]", ""), {"not an object"}},
      {"deeply nested JSON", st_file(std::string(200000, '[') + std::string(200000, ']'), ""), {"nests deeper"}},
      {"deeply nested objects",
       st_file("{\"layer.w\":" + [] {
         std::string s;
         for (int i = 0; i < 1000; ++i) s += "{\"a\":";
         return s + "1" + std::string(1000, '}');
       }() + "}", ""),
       {"nests deeper"}},
      {"JSON string", st_file("\"layer.w\"", ""), {"not an object"}},
      {"entry not an object", st_file("{\"layer.w\":5}", ""), {"tensor 'layer.w'", "not a JSON object"}},
      {"missing dtype", st_file("{" + entry("layer.w", R"({"shape":[2],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "no \"dtype\""}},
      {"missing shape", st_file("{" + entry("layer.w", R"({"dtype":"F32","data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "no \"shape\""}},
      {"missing data_offsets", st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2]})") + "}", d8),
       {"tensor 'layer.w'", "no \"data_offsets\""}},
      {"dtype not a string",
       st_file("{" + entry("layer.w", R"({"dtype":4,"shape":[2],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "\"dtype\" is not a string"}},
      {"shape not an array",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":"2","data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "\"shape\" is not an array"}},
      {"shape with a float",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2.0],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "non-integer"}},
      {"shape with a bool",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[true],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "non-integer"}},
      {"negative dim",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[-2],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "negative dimension -2"}},
      {"negative dim with a zero",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[0,-1],"data_offsets":[0,0]})") + "}", ""),
       {"tensor 'layer.w'", "negative dimension -1"}},
      {"dim beyond int64",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[9223372036854775808],"data_offsets":[0,8]})") + "}",
               d8),
       {"tensor 'layer.w'", "too large"}},
      {"shape product overflows",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,8]})") +
                   "}",
               d8),
       {"tensor 'layer.w'", "too large"}},
      {"byte size overflows",
       st_file("{" + entry("layer.w", R"({"dtype":"F64","shape":[4611686018427387904],"data_offsets":[0,8]})") +
                   "}",
               d8),
       {"tensor 'layer.w'", "too large"}},
      {"unknown dtype",
       st_file("{" + entry("layer.w", R"({"dtype":"F17","shape":[2],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "unknown dtype 'F17'"}},
      {"unsupported I64",
       st_file("{" + entry("layer.w", R"({"dtype":"I64","shape":[1],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "unsupported dtype 'I64'"}},
      {"unsupported BOOL",
       st_file("{" + entry("layer.w", R"({"dtype":"BOOL","shape":[8],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "unsupported dtype 'BOOL'"}},
      {"data_offsets not an array",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2],"data_offsets":8})") + "}", d8),
       {"tensor 'layer.w'", "data_offsets"}},
      {"data_offsets with 3 entries",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2],"data_offsets":[0,8,8]})") + "}", d8),
       {"tensor 'layer.w'", "two non-negative integers"}},
      {"data_offsets negative",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2],"data_offsets":[-8,0]})") + "}", d8),
       {"tensor 'layer.w'", "two non-negative integers"}},
      {"data_offsets strings",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2],"data_offsets":["0","8"]})") + "}", d8),
       {"tensor 'layer.w'", "two non-negative integers"}},
      {"data_offsets floats",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2],"data_offsets":[0.0,8.0]})") + "}", d8),
       {"tensor 'layer.w'", "two non-negative integers"}},
      {"begin > end",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[0],"data_offsets":[8,4]})") + "}", d8),
       {"tensor 'layer.w'", "begin > end"}},
      {"end beyond data",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[4],"data_offsets":[0,16]})") + "}", d8),
       {"tensor 'layer.w'", "beyond the data section"}},
      {"huge offsets",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[2],"data_offsets":[18446744073709551608,18446744073709551615]})") + "}", d8),
       {"tensor 'layer.w'", "beyond the data section"}},
      {"byte size mismatch",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","shape":[3],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "needs 12"}},
      {"byte size mismatch F16",
       st_file("{" + entry("layer.w", R"({"dtype":"F16","shape":[2],"data_offsets":[0,8]})") + "}", d8),
       {"tensor 'layer.w'", "needs 4"}},
      {"overlap",
       st_file("{" + entry("a.w", R"({"dtype":"F32","shape":[2],"data_offsets":[0,8]})") + "," +
                   entry("b.w", R"({"dtype":"F32","shape":[2],"data_offsets":[4,12]})") + "}",
               f32_bytes({1, 2, 3})),
       {"'a.w'", "'b.w'", "overlap"}},
      {"identical ranges",
       st_file("{" + entry("a.w", kEntryW) + "," + entry("b.w", kEntryW) + "}", d8), {"'a.w'", "'b.w'", "overlap"}},
      {"duplicate name", st_file("{" + entry("layer.w", kEntryW) + "," + entry("layer.w", kEntryW) + "}", d8),
       {"tensor 'layer.w'", "duplicate tensor name"}},
      {"duplicate key in entry",
       st_file("{" + entry("layer.w", R"({"dtype":"F32","dtype":"F64","shape":[2],"data_offsets":[0,8]})") + "}",
               d8),
       {"duplicate key 'dtype'"}},
      {"metadata not an object", st_file(R"({"__metadata__":[1]})", ""), {"\"__metadata__\" is not a JSON object"}},
      {"metadata value not a string", st_file(R"({"__metadata__":{"epoch":3}})", ""),
       {"__metadata__", "key 'epoch'", "not a string"}},
  };
  int k = 0;
  for (const auto& c : cases) {
    INFO("case: " << c.label);
    const std::string path = td.file("bad" + std::to_string(k++) + ".safetensors");
    write_bytes(path, c.bytes);
    REQUIRE_THROWS_AS(nn::load_safetensors(path), nn::Error);
    REQUIRE_THROWS_WITH(nn::load_safetensors(path), Contains(path));
    for (const auto& needle : c.needles) REQUIRE_THROWS_WITH(nn::load_safetensors(path), Contains(needle));
  }

  SECTION("missing file") {
    const std::string path = td.file("does_not_exist.safetensors");
    REQUIRE_THROWS_AS(nn::load_safetensors(path), nn::Error);
    REQUIRE_THROWS_WITH(nn::load_safetensors(path), Contains(path) && Contains("cannot open") &&
                                                        Contains(std::strerror(ENOENT)));
  }
  SECTION("a directory") {
    const std::string path = td.file("adir");
    fs::create_directory(path);
    REQUIRE_THROWS_AS(nn::load_safetensors(path), nn::Error);
    REQUIRE_THROWS_WITH(nn::load_safetensors(path), Contains(path) && Contains("directory"));
  }
  SECTION("the same headers are fine when well formed") {
    // Guards the cases above: they fail for the stated reason, not because of the helpers.
    const std::string path = td.file("good.safetensors");
    write_bytes(path, st_file("{" + entry("a.w", kEntryW) + "," +
                                  entry("b.w", R"({"dtype":"F32","shape":[0,5],"data_offsets":[4,4]})") + "," +
                                  entry("c.w", R"({"dtype":"F32","shape":[1],"data_offsets":[8,12]})") +
                                  R"(,"__metadata__":{"epoch":"3"}})",
                              f32_bytes({1, 2, 3})));
    const auto tf = nn::load_safetensors(path);
    REQUIRE(tf.get("a.w", {2}).to_vector() == std::vector<double>{1, 2});
    REQUIRE(tf.get("b.w", {0, 5}).numel() == 0);
    REQUIRE(tf.get("c.w", {1}).to_vector() == std::vector<double>{3});
    REQUIRE(tf.metadata.at("epoch") == "3");
  }
}

TEST_CASE("safetensors: truncated or corrupted files never crash", "[safetensors]") {
  TempDir td;
  const std::string good = td.file("good.safetensors");
  nn::save_safetensors(good,
                       {{"a", Tensor::from_data({2, 3}, std::vector<float>{1, 2, 3, 4, 5, 6})},
                        {"b", Tensor::scalar(2.5, DType::F64)},
                        {"c", Tensor::from_data({3}, std::vector<float>{7, 8, 9})}},
                       {{"k", "v"}});
  const std::string bytes = read_bytes(good);
  const std::string path = td.file("cut.safetensors");
  // Every strict prefix is invalid: the last tensor ends at the end of the file.
  for (size_t len = 0; len < bytes.size(); ++len) {
    INFO("prefix of " << len << " / " << bytes.size() << " bytes");
    write_bytes(path, bytes.substr(0, len));
    REQUIRE_THROWS_WITH(nn::load_safetensors(path), Contains(path));
  }
  // Single-byte corruptions of the length and header: either loads or throws nn::Error
  // (any other exception fails the test; out-of-bounds reads fail under the sanitizers).
  size_t thrown = 0, tried = 0;
  for (size_t pos = 0; pos < bytes.size(); ++pos) {
    for (unsigned char v : {0x00, 0x01, 0x22, 0x2c, 0x30, 0x39, 0x5b, 0x7d, 0x80, 0xff}) {
      if (static_cast<unsigned char>(bytes[pos]) == v) continue;
      std::string b = bytes;
      b[pos] = static_cast<char>(v);
      write_bytes(path, b);
      ++tried;
      try {
        nn::load_safetensors(path);
      } catch (const nn::Error& e) {
        ++thrown;
        REQUIRE_THAT(e.what(), Contains(path));
      }
    }
  }
  REQUIRE(thrown > tried / 4);
}

TEST_CASE("safetensors: parse_safetensors reads bytes in memory as load_safetensors reads the file", "[safetensors]") {
  TempDir td;
  const std::string path = td.file("m.safetensors");
  nn::save_safetensors(path,
                       {{"a", Tensor::from_data({2, 3}, std::vector<float>{1, 2, 3, 4, 5, 6})},
                        {"b", Tensor::scalar(2.5, DType::F64)},
                        {"h", Tensor::from_data({3}, std::vector<float>{0.5f, -1, 65504})}},
                       {{"k", "v"}}, nn::StoreType::Keep);
  const std::string bytes = read_bytes(path);
  const nn::TensorFile f = nn::load_safetensors(path);
  const nn::TensorFile m = nn::parse_safetensors(bytes.data(), bytes.size(), "weights in memory");
  CHECK(m.path == "weights in memory");
  CHECK(m.metadata == f.metadata);
  REQUIRE(m.tensors.size() == f.tensors.size());
  for (const auto& [name, t] : f.tensors) {
    const Tensor& u = m.get(name, t.shape());
    REQUIRE(u.dtype() == t.dtype());
    CHECK(std::memcmp(u.raw_data(), t.raw_data(), static_cast<size_t>(t.numel()) * (t.dtype() == DType::F64 ? 8 : 4)) == 0);
  }
  // The same checks, the source named in the message: a truncated buffer, and no bytes at all.
  REQUIRE_THROWS_WITH(nn::parse_safetensors(bytes.data(), bytes.size() - 1, "weights in memory"),
                      Contains("'weights in memory'") && Contains("file truncated?"));
  REQUIRE_THROWS_WITH(nn::parse_safetensors(nullptr, 0, "nothing"), Contains("'nothing'") && Contains("too short"));
}

TEST_CASE("safetensors: TensorFile::get and has", "[safetensors]") {
  TempDir td;
  const std::string path = td.file("m.safetensors");
  nn::save_safetensors(path, {{"layer.w", Tensor::full({2, 3}, 0.5)}, {"layer.b", Tensor::zeros({3})}});
  const auto tf = nn::load_safetensors(path);
  REQUIRE(tf.has("layer.w"));
  REQUIRE_FALSE(tf.has("layer.x"));
  REQUIRE(tf.get("layer.w").shape() == Shape{2, 3});
  REQUIRE(tf.get("layer.w", {2, 3}).at({1, 2}) == 0.5);
  REQUIRE_THROWS_AS(tf.get("layer.x"), nn::Error);
  REQUIRE_THROWS_WITH(tf.get("layer.x"), Contains(path) && Contains("'layer.x'") && Contains("layer.b"));
  REQUIRE_THROWS_AS(tf.get("layer.w", {3, 2}), nn::Error);
  REQUIRE_THROWS_WITH(tf.get("layer.w", {3, 2}),
                      Contains(path) && Contains("'layer.w'") && Contains("[2,3]") && Contains("[3,2]"));
  REQUIRE_THROWS_WITH(tf.get("layer.b", {3, 1}), Contains("'layer.b'") && Contains("[3]") && Contains("[3,1]"));
}

TEST_CASE("safetensors: atomic writes", "[safetensors]") {
  TempDir td;
  const std::string path = td.file("model.safetensors");
  using Files = std::vector<std::string>;

  SECTION("a successful save leaves no temporary file") {
    nn::save_safetensors(path, {{"w", Tensor::full({4, 4}, 1.0)}});
    REQUIRE(td.list() == Files{"model.safetensors"});
    nn::save_safetensors(path, {{"w", Tensor::full({4, 4}, 2.0)}}, {}, nn::StoreType::BF16);
    REQUIRE(td.list() == Files{"model.safetensors"});
  }
  SECTION("saving over an existing file replaces it completely") {
    nn::save_safetensors(path, {{"big", Tensor::full({100, 100}, 1.0, DType::F64)}, {"other", Tensor::zeros({7})}},
                         {{"old", "yes"}});
    const size_t big_size = read_bytes(path).size();
    nn::save_safetensors(path, {{"small", Tensor::full({2}, 3.0)}});
    const std::string bytes = read_bytes(path);
    REQUIRE(bytes.size() < big_size);
    REQUIRE(bytes.size() == 8 + 64 + 8);  // header of one small entry pads to 64 bytes
    const auto tf = nn::load_safetensors(path);
    REQUIRE(tf.tensors.size() == 1);
    REQUIRE(tf.get("small").to_vector() == std::vector<double>{3.0, 3.0});
    REQUIRE(tf.metadata.empty());
    REQUIRE(td.list() == Files{"model.safetensors"});
  }
  SECTION("saving into a missing directory throws naming the path and leaves nothing") {
    const std::string bad = td.file("no_such_dir") + "/model.safetensors";
    REQUIRE_THROWS_AS(nn::save_safetensors(bad, {{"w", Tensor::zeros({2})}}), nn::Error);
    REQUIRE_THROWS_WITH(nn::save_safetensors(bad, {{"w", Tensor::zeros({2})}}),
                        Contains(bad) && Contains(std::strerror(ENOENT)));
    REQUIRE_FALSE(fs::exists(td.file("no_such_dir")));
    REQUIRE(td.list().empty());
  }
  SECTION("a failure after the temporary file was written removes it and keeps the target") {
    // The target is a non-empty directory, so the final rename fails.
    const std::string target = td.file("adir");
    fs::create_directory(target);
    write_bytes(target + "/keep", "x");
    REQUIRE_THROWS_AS(nn::save_safetensors(target, {{"w", Tensor::zeros({2})}}), nn::Error);
    REQUIRE_THROWS_WITH(nn::save_safetensors(target, {{"w", Tensor::zeros({2})}}),
                        Contains(target) && Contains("rename"));
    REQUIRE(td.list() == Files{"adir"});
    REQUIRE(fs::is_directory(target));
    REQUIRE(read_bytes(target + "/keep") == "x");
  }
  SECTION("invalid input throws before touching the target") {
    nn::save_safetensors(path, {{"w", Tensor::full({2}, 1.0)}});
    const std::string before = read_bytes(path);
    REQUIRE_THROWS_WITH(nn::save_safetensors(path, {{"a", Tensor::zeros({1})}, {"undef", Tensor()}}),
                        Contains(path) && Contains("'undef'") && Contains("undefined"));
    REQUIRE_THROWS_WITH(nn::save_safetensors(path, {{"__metadata__", Tensor::zeros({1})}}),
                        Contains(path) && Contains("reserved"));
    REQUIRE_THROWS_WITH(nn::save_safetensors(path, {{"bad\xff", Tensor::zeros({1})}}),
                        Contains(path) && Contains("UTF-8"));
    REQUIRE_THROWS_WITH(nn::save_safetensors(path, {{"w", Tensor::zeros({1})}}, {{"k", "\xc3"}}),
                        Contains(path) && Contains("UTF-8"));
    REQUIRE(read_bytes(path) == before);
    REQUIRE(td.list() == Files{"model.safetensors"});
  }
}

// The one atomic-write helper (nn/atomic_file.h) that the tools use for every file they write.
TEST_CASE("atomic file writes: whole files, writer callbacks, failures leave the target", "[atomic_file]") {
  TempDir td;
  using Files = std::vector<std::string>;
  const std::string path = td.file("results.csv");
  nn::write_file_atomic(path, "a,b\n1,2\n", "test");
  CHECK(read_bytes(path) == "a,b\n1,2\n");
  nn::write_file_atomic(path, "x", "test");  // replaces completely
  CHECK(read_bytes(path) == "x");
  CHECK(td.list() == Files{"results.csv"});
  // a writer that creates the file itself sees a temporary name with the target's extension
  std::string seen;
  nn::write_file_atomic_with(td.file("plot.png"), [&](const std::string& tmp) {
    seen = tmp;
    write_bytes(tmp, "PNG");
    return true;
  });
  CHECK(fs::path(seen).extension() == ".png");
  CHECK(fs::path(seen).parent_path() == td.dir);
  CHECK(read_bytes(td.file("plot.png")) == "PNG");
  CHECK(td.list() == Files{"plot.png", "results.csv"});
  // a failing writer, a throwing writer and an abandoned AtomicFile leave nothing behind and the target intact
  REQUIRE_THROWS_WITH(nn::write_file_atomic_with(td.file("plot.png"), [](const std::string&) { return false; }, "plot"),
                      Contains("plot") && Contains("plot.png") && Contains("failed"));
  REQUIRE_THROWS_AS(nn::write_file_atomic_with(td.file("plot.png"),
                                               [](const std::string&) -> bool { throw std::runtime_error("boom"); }),
                    std::runtime_error);
  {
    nn::AtomicFile f(path, "test");
    f.write("partial");
  }
  CHECK(read_bytes(td.file("plot.png")) == "PNG");
  CHECK(read_bytes(path) == "x");
  CHECK(td.list() == Files{"plot.png", "results.csv"});
  // a missing directory is named with the system's reason
  REQUIRE_THROWS_WITH(nn::write_file_atomic(td.file("nope") + "/f.txt", "x", "aerolite-train"),
                      Contains("aerolite-train") && Contains("nope") && Contains(std::strerror(ENOENT)));
  // private files keep private permissions (the alert journal: 0600); a second commit is refused
  const std::string journal = td.file("alerts.journal");
  nn::write_file_atomic(journal, "line\n", "alert journal", nn::AtomicWriteOptions{0600, false});
  CHECK((fs::status(journal).permissions() & fs::perms::all) == (fs::perms::owner_read | fs::perms::owner_write));
  nn::AtomicFile f(td.file("once.txt"), "test");
  f.write("a");
  f.commit();
  REQUIRE_THROWS_WITH(f.commit(), Contains("committed twice"));
  REQUIRE_THROWS_WITH(f.write("b"), Contains("write after commit"));
  CHECK(read_bytes(td.file("once.txt")) == "a");
}
