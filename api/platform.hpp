#pragma once
/// \file platform.hpp
/// Process-level helpers shared by the programs (Linux specifics, with
/// portable fallbacks): input files mapped instead of copied, and huge pages
/// for large allocations.

#include <memory>
#include <string>
#include <string_view>

namespace loopid::api {

/// The bytes of an input file. A regular file is mapped read-only and read
/// ahead by the kernel (no copy into a string, no page-by-page faults); a
/// pipe or other unmappable file is read into memory. The file must not be
/// truncated while the view is in use.
class FileText {
 public:
  /// Opens `path` ("-" is standard input). Throws InputError naming the file
  /// when it cannot be opened or read.
  static std::shared_ptr<const FileText> open(const std::string& path);
  ~FileText();
  FileText(const FileText&) = delete;
  FileText& operator=(const FileText&) = delete;
  std::string_view view() const { return view_; }

 private:
  FileText() = default;
  std::string owned_;
  void* map_ = nullptr;
  std::size_t map_size_ = 0;
  std::string_view view_;
};

/// Makes glibc's allocator back large allocations with transparent huge
/// pages (`GLIBC_TUNABLES=glibc.malloc.hugetlb=1`) by re-executing the
/// program once with that variable added, when all of these hold: Linux with
/// glibc ≥ 2.35, transparent huge pages in `madvise` mode, the variable not
/// already given, `LOOPID_HUGE_PAGES` not `0`, not under valgrind or a
/// sanitizer. A 1e6-sample identification takes about half the CPU time
/// with it (page faults dominate otherwise). Call first thing in main, before
/// any thread starts; returns normally when it does nothing or exec fails.
void use_huge_pages(char** argv);

/// Sets glibc's allocator up for a long-running multi-threaded server:
/// `arenas` arenas (at least 2), and fixed mmap (32 MiB) and trim (64 MiB)
/// thresholds instead of the adaptive ones. Otherwise a request that reads
/// a 1 MB upload on one of dozens of connection threads lands in an arena
/// whose free memory was handed back to the kernel, and faults in every
/// page again: 3-4 ms of a 10 ms request for a 0.8 MB CSV here. Memory kept
/// for reuse is bounded by arenas x 64 MiB. Each setting given in
/// `GLIBC_TUNABLES` (glibc.malloc.arena_max, .mmap_threshold,
/// .trim_threshold) is left as given. Call before any thread starts; does
/// nothing without glibc.
void tune_allocator_for_server(int arenas);

}  // namespace loopid::api
