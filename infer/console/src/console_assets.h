// The console's web page, embedded at build time (cmake/embed_files.cmake writes console_assets.cpp from the files
// in infer/console/web/), so the binary serves it with no file system and no network: it works offline at a dock.
#pragma once
#include <cstddef>
#include <string>

namespace aerolite::console {

struct Asset {
  const char* name;  // the file name in infer/console/web/
  const char* content_type;
  const unsigned char* data;
  size_t size;
};
const Asset* find_asset(const std::string& name);  // nullptr when there is no such file

}  // namespace aerolite::console
