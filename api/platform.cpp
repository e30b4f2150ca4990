#include "api/platform.hpp"

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <iterator>
#include <sstream>

#include "api/errors.hpp"

#if defined(__GLIBC__)
#include <malloc.h>
#endif

#if defined(__unix__)
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#define LOOPID_HAVE_MMAP 1
#endif

namespace loopid::api {

namespace {

[[noreturn]] void cannot_read(const std::string& path, const char* what) {
  ErrorDetail d;
  d.source = path;
  d.message = std::string(what) + ": " + std::strerror(errno);
  throw InputError("cannot read input", {d});
}

}  // namespace

std::shared_ptr<const FileText> FileText::open(const std::string& path) {
  std::shared_ptr<FileText> file(new FileText());
  if (path == "-") {
    file->owned_.assign(std::istreambuf_iterator<char>(std::cin), std::istreambuf_iterator<char>());
    file->view_ = file->owned_;
    return file;
  }
#ifdef LOOPID_HAVE_MMAP
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) cannot_read(path, "cannot open file");
  struct stat st {};
  if (::fstat(fd, &st) == 0 && S_ISREG(st.st_mode) && st.st_size > 0) {
    const auto size = static_cast<std::size_t>(st.st_size);
    int flags = MAP_PRIVATE;
#ifdef MAP_POPULATE
    flags |= MAP_POPULATE;  // read ahead and map every page in one call
#endif
    void* p = ::mmap(nullptr, size, PROT_READ, flags, fd, 0);
    if (p != MAP_FAILED) {
      ::close(fd);
      file->map_ = p;
      file->map_size_ = size;
      file->view_ = std::string_view(static_cast<const char*>(p), size);
      return file;
    }
  }
  ::close(fd);
#endif
  // Not mappable (a pipe, an empty or special file): read it to the end.
  std::ifstream in(path, std::ios::binary);
  if (!in) cannot_read(path, "cannot open file");
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) cannot_read(path, "cannot read file");
  file->owned_ = ss.str();
  file->view_ = file->owned_;
  return file;
}

FileText::~FileText() {
#ifdef LOOPID_HAVE_MMAP
  if (map_ != nullptr) ::munmap(map_, map_size_);
#endif
}

void use_huge_pages(char** argv) {
#if defined(__linux__) && defined(__GLIBC__) && (__GLIBC__ > 2 || (__GLIBC__ == 2 && __GLIBC_MINOR__ >= 35)) && \
    !defined(__SANITIZE_ADDRESS__)
  const char* opt_out = std::getenv("LOOPID_HUGE_PAGES");
  if (opt_out != nullptr && std::strcmp(opt_out, "0") == 0) return;
  const char* tunables = std::getenv("GLIBC_TUNABLES");
  if (tunables != nullptr && std::strstr(tunables, "glibc.malloc.hugetlb") != nullptr) return;
  const char* preload = std::getenv("LD_PRELOAD");
  if (preload != nullptr && std::strstr(preload, "vgpreload") != nullptr) return;  // valgrind
  std::ifstream thp("/sys/kernel/mm/transparent_hugepage/enabled");
  std::string mode;
  if (!std::getline(thp, mode) || mode.find("[madvise]") == std::string::npos) return;
  const std::string value =
      tunables != nullptr && *tunables != '\0' ? std::string(tunables) + ":glibc.malloc.hugetlb=1" : "glibc.malloc.hugetlb=1";
  if (::setenv("GLIBC_TUNABLES", value.c_str(), 1) != 0) return;
  ::execv("/proc/self/exe", argv);
  // exec failed: run on without; the variable keeps a later exec from retrying.
#else
  static_cast<void>(argv);
#endif
}

void tune_allocator_for_server(int arenas) {
#if defined(__GLIBC__)
  const char* tunables = std::getenv("GLIBC_TUNABLES");
  const auto given = [tunables](const char* name) { return tunables != nullptr && std::strstr(tunables, name) != nullptr; };
  if (!given("glibc.malloc.arena_max")) ::mallopt(M_ARENA_MAX, std::max(2, arenas));
  if (!given("glibc.malloc.mmap_threshold")) ::mallopt(M_MMAP_THRESHOLD, 32 << 20);
  if (!given("glibc.malloc.trim_threshold")) ::mallopt(M_TRIM_THRESHOLD, 64 << 20);
#else
  static_cast<void>(arenas);
#endif
}

}  // namespace loopid::api
