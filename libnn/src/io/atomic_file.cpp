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

// dir/.name.tmp.PID.N.ext: hidden, unique per process and call, the target's extension kept.
std::string temp_name(const std::string& path, unsigned n) {
  const std::filesystem::path p(path);
  const std::string ext = p.extension().string();
  std::filesystem::path t = p.parent_path() / ("." + p.filename().string() + ".tmp." +
                                               std::to_string(static_cast<long>(::getpid())) + "." +
                                               std::to_string(n) + ext);
  return t.string();
}

std::string parent_dir(const std::string& path) {
  std::string dir = std::filesystem::path(path).parent_path().string();
  return dir.empty() ? "." : dir;
}

std::atomic<unsigned> g_counter{0};

// A fresh temporary name that does not exist yet (O_EXCL), opened for writing.
int open_temp(const std::string& path, std::string* tmp) {
  for (int attempt = 0;; ++attempt) {
    *tmp = temp_name(path, g_counter.fetch_add(1));
    const int fd = ::open(tmp->c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd >= 0 || errno != EEXIST || attempt >= 1000) return fd;
  }
}

// fsync the finished temporary file, rename it over the target, fsync the directory.
void finish(const std::string& tmp, const std::string& path, const std::string& what) {
  auto fail = [&](const std::string& msg, int e) {
    ::unlink(tmp.c_str());
    throw Error(what + ": " + squote(path) + ": " + msg + ": " + errno_str(e));
  };
  const int fd = ::open(tmp.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) fail("cannot reopen temporary file " + squote(tmp), errno);
  const int rc = ::fsync(fd);
  const int e = errno;
  ::close(fd);
  if (rc != 0) fail("fsync of " + squote(tmp) + " failed", e);
  if (std::rename(tmp.c_str(), path.c_str()) != 0) fail("cannot rename " + squote(tmp) + " to the target", errno);
  if (const int de = fsync_parent_dir(path))
    throw Error(what + ": " + squote(path) + ": file written, but fsync of directory " + squote(parent_dir(path)) +
                " failed: " + errno_str(de));
}
}  // namespace

int fsync_parent_dir(const std::string& path) {
  const int fd = ::open(parent_dir(path).c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return 0;
  int rc;
  do rc = ::fsync(fd);
  while (rc != 0 && errno == EINTR);
  const int e = errno;
  ::close(fd);
  return rc != 0 && e != EINVAL && e != ENOTSUP && e != EROFS && e != EBADF ? e : 0;
}

AtomicFile::AtomicFile(const std::string& path, std::string what) : path_(path), what_(std::move(what)) {
  const int fd = open_temp(path_, &tmp_);
  if (fd < 0) fail("cannot create temporary file " + squote(tmp_), errno);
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

void AtomicFile::fail(const std::string& msg, int err) const {
  throw Error(what_ + ": " + squote(path_) + ": " + msg + ": " + errno_str(err));
}

void AtomicFile::write(const void* p, size_t n) {
  if (n == 0) return;
  errno = 0;
  if (std::fwrite(p, 1, n, fp_) != n) fail("write to " + squote(tmp_) + " failed", errno);
}

void AtomicFile::commit() {
  errno = 0;
  if (std::fflush(fp_) != 0) fail("write to " + squote(tmp_) + " failed", errno);
  FILE* f = fp_;
  fp_ = nullptr;
  errno = 0;
  if (std::fclose(f) != 0) fail("close of " + squote(tmp_) + " failed", errno);
  committed_ = true;  // finish() owns the temporary file now (and removes it on failure)
  finish(tmp_, path_, what_);
}

void write_file_atomic(const std::string& path, const std::string& bytes, const std::string& what) {
  AtomicFile f(path, what);
  f.write(bytes);
  f.commit();
}

void write_file_atomic_with(const std::string& path, const std::function<bool(const std::string& tmp)>& write,
                            const std::string& what) {
  std::string tmp;
  const int fd = open_temp(path, &tmp);  // reserves a unique name; the writer replaces the file
  if (fd < 0) throw Error(what + ": " + squote(path) + ": cannot create temporary file " + squote(tmp) + ": " +
                          errno_str(errno));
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
  finish(tmp, path, what);
}

}  // namespace nn
