#include "aerolite/source_kind.h"

#include <algorithm>
#include <filesystem>

#include "nn/tensor.h"

namespace aerolite {

namespace fs = std::filesystem;

bool is_image_path(const std::string& path) {
  std::string e = fs::path(path).extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e == ".jpg" || e == ".jpeg" || e == ".png" || e == ".bmp";
}

SourceKind classify_source(const std::string& src) {
  if (src.find("://") != std::string::npos) return SourceKind::Stream;
  if (!src.empty() && std::all_of(src.begin(), src.end(), [](char c) { return c >= '0' && c <= '9'; }))
    return SourceKind::Camera;
  if (fs::is_directory(src)) return SourceKind::Folder;
  if (fs::is_regular_file(src)) return is_image_path(src) ? SourceKind::Image : SourceKind::VideoFile;
  throw nn::Error("--source " + src + ": no such file or folder (and not a camera index or stream URL)");
}

const char* source_kind_name(SourceKind k) {
  switch (k) {
    case SourceKind::Image: return "image";
    case SourceKind::Folder: return "folder";
    case SourceKind::VideoFile: return "video file";
    case SourceKind::Camera: return "camera";
    case SourceKind::Stream: return "stream";
  }
  return "?";
}

std::vector<std::string> list_source_images(const std::string& src) {
  if (classify_source(src) == SourceKind::Image) return {src};
  std::vector<std::string> images;
  for (const auto& e : fs::directory_iterator(src))
    if (e.is_regular_file() && is_image_path(e.path().string())) images.push_back(e.path().string());
  std::sort(images.begin(), images.end());
  if (images.empty()) throw nn::Error("--source " + src + ": no images (.jpg .jpeg .png .bmp) in the folder");
  return images;
}

}  // namespace aerolite
