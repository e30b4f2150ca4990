// libFuzzer target: multipart job submissions through the in-process
// loopid-server (fuzz/http_harness.hpp). Input: the body of
// POST /v1/jobs with Content-Type multipart/form-data; boundary=kBoundary
// and its correct Content-Length; a first line starting with '?' is the
// query string instead (spec fields for the 'data' part). Findings as for
// fuzz_http.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "fuzz/http_harness.hpp"

namespace {
constexpr const char* kBoundary = "loopid-fuzz-boundary";
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::string_view body(reinterpret_cast<const char*>(data), size);
  std::string_view query;
  if (!body.empty() && body.front() == '?') {
    const auto end = body.find('\n');
    query = body.substr(0, end);
    body = end == std::string_view::npos ? std::string_view() : body.substr(end + 1);
  }
  std::string request = "POST /v1/jobs";
  request.append(query);
  request += " HTTP/1.1\r\nHost: fuzz\r\nAuthorization: Bearer ";
  request += loopid::fuzz::kApiKey;
  request += "\r\nContent-Type: multipart/form-data; boundary=";
  request += kBoundary;
  request += "\r\nContent-Length: " + std::to_string(body.size()) + "\r\n\r\n";
  request.append(body);
  loopid::fuzz::exchange_and_check(request);
  return 0;
}
