// Atomic file writes, the one implementation every AeroLite tool uses: the bytes go to a unique
// temporary file next to the target, which is flushed, fsync'ed and renamed over the target, and the
// directory is fsync'ed, so a crash at any point leaves the old file or the new one, never a torn
// one, and a failure removes the temporary file and leaves the target as it was. Errors are
// nn::Error naming the operation (`what`), the target and the system's reason.
#pragma once

#include <cstdio>
#include <functional>
#include <string>

namespace nn {

// A file being written: write() any number of times, then commit(). Destroyed without commit(),
// the temporary file is removed and the target is untouched.
class AtomicFile {
 public:
  // what: the operation named in errors ("save_safetensors"). The temporary file's name ends with
  // the target's extension (writers such as cv::imwrite choose the format from it).
  AtomicFile(const std::string& path, std::string what);
  ~AtomicFile();
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  void write(const void* p, size_t n);
  void write(const std::string& s) { write(s.data(), s.size()); }
  // flush + fsync + close + rename over the target + fsync of the directory.
  void commit();
  const std::string& temp_path() const { return tmp_; }

 private:
  [[noreturn]] void fail(const std::string& msg, int err) const;
  std::string path_, what_, tmp_;
  FILE* fp_ = nullptr;
  bool committed_ = false;
};

// The whole file at once.
void write_file_atomic(const std::string& path, const std::string& bytes, const std::string& what = "write");

// For writers that create the file themselves (cv::imwrite): write(tmp) must write the complete
// file at tmp (a name next to path with path's extension) and return false on failure; it is then
// fsync'ed and renamed over path.
void write_file_atomic_with(const std::string& path, const std::function<bool(const std::string& tmp)>& write,
                            const std::string& what = "write");

// fsync of path's directory, so that a created, renamed or removed entry is durable. Best effort where
// the directory cannot be opened or does not support fsync; returns the errno of a real I/O error
// (0 otherwise).
int fsync_parent_dir(const std::string& path);

}  // namespace nn
