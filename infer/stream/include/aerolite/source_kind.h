// What a --source string names, and the image files of an image / folder source. Standard library
// only: shared by FrameSource (OpenCV build) and the minimal build's stb_image path, so both take
// the same files in the same order.
#pragma once

#include <string>
#include <vector>

namespace aerolite {

enum class SourceKind { Image, Folder, VideoFile, Camera, Stream };

// "scheme://..." = Stream, all digits = Camera, a folder, an image file (.jpg .jpeg .png .bmp,
// any case) or another file (VideoFile). Throws nn::Error naming the source when nothing exists.
SourceKind classify_source(const std::string& src);
const char* source_kind_name(SourceKind k);
bool is_image_path(const std::string& path);
// The images of an Image (itself) or Folder source (sorted by name); throws when a folder has none.
std::vector<std::string> list_source_images(const std::string& src);

}  // namespace aerolite
