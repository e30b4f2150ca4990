#pragma once
/// \file http.hpp
/// The HTTP side of loopid-server (docs/api.md "HTTP API") on cpp-httplib 0.11.4,
/// with the hardening that version needs (docs/architecture.md "Known sharp edges"):
/// size and length checks before the body is read, socket timeouts,
/// keep-alive limits, a bounded connection pool, an exception handler that
/// never leaks internals, and a problem document for every error.

#include <memory>
#include <string>

#include "server/auth.hpp"
#include "server/config.hpp"
#include "server/jobs.hpp"
#include "server/metrics.hpp"
#include "server/store.hpp"

namespace httplib {
class Server;
}

namespace loopid::server {

class HttpApi {
 public:
  HttpApi(const ServerConfig& config, JobService& jobs, JobStore& store, Metrics& metrics, const ApiKeys& keys);
  ~HttpApi();
  HttpApi(const HttpApi&) = delete;
  HttpApi& operator=(const HttpApi&) = delete;

  /// Binds the listening socket; returns the bound port, or -1 with `error`.
  int bind(std::string* error);
  /// Serves until stop(); returns false when the accept loop failed.
  bool serve();
  void stop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The embedded api/openapi.yaml.
const std::string& openapi_document();

}  // namespace loopid::server
