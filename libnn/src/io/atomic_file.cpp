#include "nn/atomic_file.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <filesystem>

#include "nn/tensor.h"

namespace nn {

namespace {
std::string errno_str(int e) { return e ? std::strerror(e) : "unknown error"; }
std::string squote(const std::string& s) { return "'" + s + "'"; }

std::string parent_dir(const std::string& path) {
  std::string dir = std::filesystem::path(path).parent_path().string();
  return dir.empty() ? "." : dir;
}

[[noreturn]] void throw_os(const std::string& what, const std::string& path, const std::string& msg, int err) {
  throw Error(what + ": " + squote(path) + ": " + msg + ": " + errno_str(err));
}

// dir/.name.tmp.PID.N[.ext]: hidden, unique per process and call; the target's extension kept when
// asked (for writers that choose the format from the name).
std::string temp_name(const std::string& path, unsigned n, bool keep_ext) {
  const std::filesystem::path p(path);
  const std::string ext = keep_ext ? p.extension().string() : "";
  return (p.parent_path() / ("." + p.filename().string() + ".tmp." + std::to_string(static_cast<long>(::getpid())) +
                             "." + std::to_string(n) + ext))
      .string();
}

std::atomic<unsigned> g_counter{0};

// A fresh temporary name that did not exist (O_EXCL), opened for writing; -1 with errno set.
int open_temp(const std::string& path, bool keep_ext, unsigned mode, std::string* tmp) {
  for (int attempt = 0;; ++attempt) {
    *tmp = temp_name(path, g_counter.fetch_add(1), keep_ext);
    const int fd = ::open(tmp->c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, mode);
    if (fd >= 0 || errno != EEXIST || attempt >= 1000) return fd;
  }
}

int fsync_retry(int fd) {
  int rc;
  do rc = ::fsync(fd);
  while (rc != 0 && errno == EINTR);
  return rc;
}

// The finished (fsync'ed, closed) temporary file renamed over the target, then the directory fsync.
void rename_over(const std::string& tmp, const std::string& path, const std::string& what, bool dir_required) {
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const int e = errno;
    ::unlink(tmp.c_str());
    throw_os(what, path, "cannot rename " + squote(tmp) + " to the target", e);
  }
  if (const int de = fsync_parent_dir(path); de != 0 && dir_required)
    throw_os(what, path, "file written, but fsync of directory " + squote(parent_dir(path)) + " failed", de);
}
}  // namespace

int fsync_parent_dir(const std::string& path) {
  const int fd = ::open(parent_dir(path).c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return 0;
  const int rc = fsync_retry(fd);
  const int e = errno;
  ::close(fd);
  return rc != 0 && e != EINVAL && e != ENOTSUP && e != EROFS && e != EBADF ? e : 0;
}

AtomicFile::AtomicFile(const std::string& path, std::string what, AtomicWriteOptions opt)
    : path_(path), what_(std::move(what)), opt_(opt) {
  const int fd = open_temp(path_, /*keep_ext=*/false, opt_.mode, &tmp_);
  if (fd < 0) {
    const int e = errno;
    fail("cannot create temporary file " + squote(tmp_), e);
  }
  fp_ = ::fdopen(fd, "wb");
  if (!fp_) {
    const int e = errno;
    ::close(fd);
    ::unlink(tmp_.c_str());
    fail("cannot open temporary file " + squote(tmp_), e);
  }
}

AtomicFile::~AtomicFile() {
  if (fp_) std::fclose(fp_);
  if (!committed_) ::unlink(tmp_.c_str());
}

void AtomicFile::fail(const std::string& msg, int err) const { throw_os(what_, path_, msg, err); }

void AtomicFile::write(const void* p, size_t n) {
  if (n == 0) return;
  NN_CHECK(fp_ != nullptr, what_ + ": " + squote(path_) + ": write after commit");
  errno = 0;
  if (std::fwrite(p, 1, n, fp_) != n) {
    const int e = errno;
    fail("write to " + squote(tmp_) + " failed", e);
  }
}

void AtomicFile::commit() {
  NN_CHECK(fp_ != nullptr && !committed_, what_ + ": " + squote(path_) + ": committed twice");
  errno = 0;
  if (std::fflush(fp_) != 0) {
    const int e = errno;
    fail("write to " + squote(tmp_) + " failed", e);
  }
  if (fsync_retry(::fileno(fp_)) != 0) {
    const int e = errno;
    fail("fsync of " + squote(tmp_) + " failed", e);
  }
  FILE* f = fp_;
  fp_ = nullptr;
  errno = 0;
  if (std::fclose(f) != 0) {
    const int e = errno;
    fail("close of " + squote(tmp_) + " failed", e);
  }
  committed_ = true;  // rename_over owns the temporary file now (and removes it on failure)
  rename_over(tmp_, path_, what_, opt_.dir_fsync_required);
}

void write_file_atomic(const std::string& path, const std::string& bytes, const std::string& what,
                       AtomicWriteOptions opt) {
  AtomicFile f(path, what, opt);
  f.write(bytes);
  f.commit();
}

void write_file_atomic_with(const std::string& path, const std::function<bool(const std::string& tmp)>& write,
                            const std::string& what, AtomicWriteOptions opt) {
  std::string tmp;
  const int fd = open_temp(path, /*keep_ext=*/true, opt.mode, &tmp);  // reserves a unique name
  if (fd < 0) {
    const int e = errno;
    throw_os(what, path, "cannot create temporary file " + squote(tmp), e);
  }
  ::close(fd);
  bool ok = false;
  try {
    ok = write(tmp);
  } catch (...) {
    ::unlink(tmp.c_str());
    throw;
  }
  if (!ok) {
    ::unlink(tmp.c_str());
    throw Error(what + ": " + squote(path) + ": writing " + squote(tmp) + " failed");
  }
  // the writer closed its own file: reopen it (the owner can, whatever the mode) to fsync it
  const int rfd = ::open(tmp.c_str(), O_RDONLY | O_CLOEXEC);
  const int rc = rfd < 0 ? -1 : fsync_retry(rfd);
  const int e = errno;
  if (rfd >= 0) ::close(rfd);
  if (rc != 0) {
    ::unlink(tmp.c_str());
    throw_os(what, path, "fsync of " + squote(tmp) + " failed", e);
  }
  rename_over(tmp, path, what, opt.dir_fsync_required);
}

}  // namespace nn
