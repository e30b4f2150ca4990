#pragma once
/// \file http_harness.hpp
/// The in-process loopid-server of the HTTP fuzz targets (fuzz_http,
/// fuzz_multipart): one HttpApi wired as server/main.cpp wires it (SQLite
/// store in a temporary folder, job service, metrics, one API key), started
/// on the first call on 127.0.0.1 at a free port, with short socket
/// timeouts. No worker runs, so submitted jobs stay queued (the queue holds
/// a few; later submissions are answered 503) and no identification runs
/// on fuzz data.

#include <string_view>

namespace loopid::fuzz {

/// The key the server accepts: send "Authorization: Bearer " + kApiKey.
inline constexpr const char* kApiKey = "fuzz-key-0123456789";

/// Writes `request` (any bytes) to a fresh connection and reads the answer
/// until the server closes it (after a partial request the writing side is
/// shut down, so that the server stops waiting for the rest). Aborts — a finding — when the answer does not end
/// within a few seconds, when it contains a 500 (an unexpected exception
/// in a handler), or when the server does not answer GET /livez afterwards.
/// With LOOPID_FUZZ_ECHO set in the environment the answer goes to stderr.
void exchange_and_check(std::string_view request);

}  // namespace loopid::fuzz
