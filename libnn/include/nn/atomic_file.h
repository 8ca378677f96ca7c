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

struct AtomicWriteOptions {
  unsigned mode = 0666;  // permissions of the new file (before the umask); 0600 for private files
  // A failed directory fsync after the rename throws (the new file is in place, but the rename may
  // not survive a crash); false: the caller only needs the new content in place (the alert journal,
  // which must not report a written journal as unwritten).
  bool dir_fsync_required = true;
};

// A file being written: write() any number of times, then commit() once. Destroyed without
// commit(), the temporary file is removed and the target is untouched.
class AtomicFile {
 public:
  // what: the operation named in errors ("save_safetensors").
  AtomicFile(const std::string& path, std::string what, AtomicWriteOptions opt = {});
  ~AtomicFile();
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  void write(const void* p, size_t n);
  void write(const std::string& s) { write(s.data(), s.size()); }
  // flush + fsync + close + rename over the target + fsync of the directory. A second call throws.
  void commit();
  const std::string& temp_path() const { return tmp_; }

 private:
  [[noreturn]] void fail(const std::string& msg, int err) const;
  std::string path_, what_, tmp_;
  AtomicWriteOptions opt_;
  FILE* fp_ = nullptr;
  bool committed_ = false;
};

// The whole file at once.
void write_file_atomic(const std::string& path, const std::string& bytes, const std::string& what = "write",
                       AtomicWriteOptions opt = {});

// For writers that create the file themselves (cv::imwrite): write(tmp) must write the complete
// file at tmp (a hidden name next to path that keeps path's extension, so the writer picks the
// format from it) and return false on failure; it is then fsync'ed and renamed over path.
void write_file_atomic_with(const std::string& path, const std::function<bool(const std::string& tmp)>& write,
                            const std::string& what = "write", AtomicWriteOptions opt = {});

// fsync of path's directory, so that a created, renamed or removed entry is durable. Best effort where
// the directory cannot be opened or does not support fsync; returns the errno of a real I/O error
// (0 otherwise).
int fsync_parent_dir(const std::string& path);

}  // namespace nn
