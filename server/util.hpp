#pragma once
/// \file util.hpp
/// Small helpers shared by the server files: clock, ids, encodings.

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

namespace loopid::server {

/// Milliseconds since the Unix epoch (system clock, UTC).
std::int64_t now_ms();
/// RFC 3339 UTC time with milliseconds: 2024-05-01T12:30:00.123Z.
std::string rfc3339(std::int64_t ms);
/// `bytes` random bytes from the OS generator, hex encoded.
std::string random_hex(std::size_t bytes);
std::string base64url_encode(std::string_view data);
std::optional<std::string> base64url_decode(std::string_view text);
/// Parses a whole string as a finite double / non-negative integer.
std::optional<double> parse_double(const std::string& text);
std::optional<long long> parse_int(const std::string& text);

/// A store URL fit for logs: the password of `scheme://user:password@…`,
/// and any `password=` of a query or key=value connection string, as `***`.
std::string redact_store_url(const std::string& url);

/// Lap timer for the phase timings of log lines: lap() returns the
/// milliseconds since the previous lap (or construction).
class LapTimer {
 public:
  LapTimer() : last_(std::chrono::steady_clock::now()) {}
  double lap() {
    const auto now = std::chrono::steady_clock::now();
    const double ms = std::chrono::duration<double, std::milli>(now - last_).count();
    last_ = now;
    return ms;
  }

 private:
  std::chrono::steady_clock::time_point last_;
};

}  // namespace loopid::server
