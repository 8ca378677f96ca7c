// Image headers (size without decoding) and decoding to RGB.
#include <cstring>
#include <fstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "aerolite/data/coco.h"

namespace aerolite::data {

namespace {

uint32_t be16(const unsigned char* p) { return (uint32_t(p[0]) << 8) | p[1]; }
uint32_t be32(const unsigned char* p) { return (uint32_t(p[0]) << 24) | (uint32_t(p[1]) << 16) | (uint32_t(p[2]) << 8) | p[3]; }
uint32_t le16(const unsigned char* p) { return uint32_t(p[0]) | (uint32_t(p[1]) << 8); }
uint32_t le32(const unsigned char* p) { return le16(p) | (le16(p + 2) << 16); }

std::optional<cv::Size> jpeg_size(std::ifstream& f) {
  // Walk the marker segments up to the first start-of-frame.
  f.seekg(2);
  unsigned char b[8];
  for (int guard = 0; guard < 10000; ++guard) {
    int c = f.get();
    if (c == EOF) return std::nullopt;
    if (c != 0xFF) continue;  // tolerate fill bytes / garbage between segments
    int marker = f.get();
    while (marker == 0xFF) marker = f.get();
    if (marker == EOF) return std::nullopt;
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) continue;  // no length
    if (marker == 0xD9 || marker == 0xDA) return std::nullopt;  // end / scan before any frame header
    if (!f.read(reinterpret_cast<char*>(b), 2)) return std::nullopt;
    const uint32_t len = be16(b);
    if (len < 2) return std::nullopt;
    const bool sof = marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (sof) {
      if (!f.read(reinterpret_cast<char*>(b), 5)) return std::nullopt;
      const int h = static_cast<int>(be16(b + 1)), w = static_cast<int>(be16(b + 3));
      if (w <= 0 || h <= 0) return std::nullopt;
      return cv::Size(w, h);
    }
    f.seekg(len - 2, std::ios::cur);
    if (!f) return std::nullopt;
  }
  return std::nullopt;
}

}  // namespace

std::optional<cv::Size> read_image_size(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return std::nullopt;
  unsigned char h[32];
  std::memset(h, 0, sizeof h);
  f.read(reinterpret_cast<char*>(h), sizeof h);
  const std::streamsize n = f.gcount();
  f.clear();
  if (n >= 24 && std::memcmp(h, "\x89PNG\r\n\x1a\n", 8) == 0 && std::memcmp(h + 12, "IHDR", 4) == 0) {
    const uint32_t w = be32(h + 16), hh = be32(h + 20);
    if (w == 0 || hh == 0 || w > 1u << 30 || hh > 1u << 30) return std::nullopt;
    return cv::Size(static_cast<int>(w), static_cast<int>(hh));
  }
  if (n >= 4 && h[0] == 0xFF && h[1] == 0xD8) return jpeg_size(f);
  if (n >= 26 && h[0] == 'B' && h[1] == 'M') {
    const int32_t w = static_cast<int32_t>(le32(h + 18)), hh = static_cast<int32_t>(le32(h + 22));
    if (w <= 0 || hh == 0) return std::nullopt;
    return cv::Size(w, hh < 0 ? -hh : hh);
  }
  if (n >= 10 && (std::memcmp(h, "GIF87a", 6) == 0 || std::memcmp(h, "GIF89a", 6) == 0)) {
    const int w = static_cast<int>(le16(h + 6)), hh = static_cast<int>(le16(h + 8));
    if (w <= 0 || hh <= 0) return std::nullopt;
    return cv::Size(w, hh);
  }
  if (n >= 30 && std::memcmp(h, "RIFF", 4) == 0 && std::memcmp(h + 8, "WEBP", 4) == 0) {
    if (std::memcmp(h + 12, "VP8 ", 4) == 0) {
      const int w = static_cast<int>(le16(h + 26) & 0x3fff), hh = static_cast<int>(le16(h + 28) & 0x3fff);
      if (w > 0 && hh > 0) return cv::Size(w, hh);
    } else if (std::memcmp(h + 12, "VP8L", 4) == 0) {
      const uint32_t bits = le32(h + 21);
      return cv::Size(static_cast<int>((bits & 0x3fff) + 1), static_cast<int>(((bits >> 14) & 0x3fff) + 1));
    } else if (std::memcmp(h + 12, "VP8X", 4) == 0) {
      const int w = static_cast<int>((h[24] | (h[25] << 8) | (h[26] << 16)) + 1);
      const int hh = static_cast<int>((h[27] | (h[28] << 8) | (h[29] << 16)) + 1);
      return cv::Size(w, hh);
    }
  }
  return std::nullopt;
}

cv::Mat decode_image_rgb(const std::string& path, int expected_width, int expected_height) {
  {
    std::ifstream probe(path, std::ios::binary);  // before imread, which would print its own warning
    if (!probe) throw DataError("cannot open image '" + path + "': no such file or not readable");
  }
  cv::Mat bgr;
  try {
    bgr = cv::imread(path, cv::IMREAD_COLOR);
  } catch (const cv::Exception& e) {
    throw DataError("cannot decode image '" + path + "': " + e.what());
  }
  if (bgr.empty()) {
    std::ifstream f(path, std::ios::binary | std::ios::ate);
    if (!f) throw DataError("cannot open image '" + path + "': no such file or not readable");
    if (f.tellg() == 0) throw DataError("cannot decode image '" + path + "': the file is empty (0 bytes)");
    throw DataError("cannot decode image '" + path + "': not a readable JPEG/PNG image (corrupt or unsupported)");
  }
  if (expected_width > 0 && expected_height > 0 && (bgr.cols != expected_width || bgr.rows != expected_height)) {
    if (bgr.cols == expected_height && bgr.rows == expected_width) {
      // The annotations were made on the stored pixels; the decoder applied an EXIF rotation.
      cv::Mat raw = cv::imread(path, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
      if (raw.cols == expected_width && raw.rows == expected_height) bgr = raw;
    }
    if (bgr.cols != expected_width || bgr.rows != expected_height)
      throw DataError("image '" + path + "' is " + std::to_string(bgr.cols) + "x" + std::to_string(bgr.rows) +
                      " but the annotations say " + std::to_string(expected_width) + "x" +
                      std::to_string(expected_height));
  }
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  return rgb;
}

}  // namespace aerolite::data
