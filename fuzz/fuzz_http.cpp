// libFuzzer target: the whole request handling of loopid-server in process
// (fuzz/http_harness.hpp). Input: raw bytes written to a fresh connection
// (one or more HTTP requests, or anything else). A crash, a leak, undefined
// behaviour, a hang, a 500 answer or a server that stops answering is a
// finding.

#include <cstddef>
#include <cstdint>
#include <string_view>

#include "fuzz/http_harness.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  loopid::fuzz::exchange_and_check(std::string_view(reinterpret_cast<const char*>(data), size));
  return 0;
}
