#pragma once
/// \file connections.hpp
/// cpp-httplib 0.11.4's Server with the connection guards it lacks
/// (docs/hardening.md "Connections"):
///  - a per-client connection cap: one address cannot hold every connection
///    thread (over the cap: 503 `too-many-connections`, Retry-After, close);
///  - deadlines for reading a request: the request line and headers must
///    arrive within `header_timeout_s` of the connection's start or of the
///    previous response (plus the keep-alive idle time and the time to send
///    that response at `min_rate` bytes/s), and a body within
///    `header_timeout_s` + length / `min_rate`. A slow client is closed (with
///    408 when nothing was sent on the connection yet) instead of holding a
///    thread: cpp-httplib's read timeout applies to each read, not to the
///    request, so one header line every few seconds never trips it;
///  - a real close after a response that says `Connection: close`:
///    cpp-httplib 0.11.4 sends the header but keeps reading, so the unread
///    body of a rejected upload would be parsed as the next request. The
///    connection ends after such a response: the write side is shut down
///    and the socket closed after a short linger (so the client reads the
///    response before a reset for the bytes it kept sending);
///  - pipelined requests answered in order: cpp-httplib's stream reads
///    ahead into a buffer that is dropped after each request, losing the
///    next pipelined one; here one stream with its buffer serves the whole
///    connection.
/// The connection loop is cpp-httplib's own (process_request, which the
/// library makes protected for this), with a stream of ours.
/// The hooks below are called by the HTTP layer on the connection's thread.

#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <httplib.h>

namespace loopid::server {

struct ConnectionLimits {
  int header_timeout_s = 10;        ///< request line + headers [s]
  int keep_alive_timeout_s = 5;     ///< idle time between requests [s] (also cpp-httplib's)
  std::size_t max_per_client = 24;  ///< connections per remote address (0 = no cap)
  double min_rate = 16384.0;        ///< slowest accepted body/response transfer [bytes/s]
  int linger_ms = 2000;             ///< wait before closing a connection closed by the server [ms]
  int retry_after_s = 5;            ///< Retry-After of the 503 past the cap [s]
};

class GuardedServer final : public httplib::Server {
 public:
  /// `on_reject(status, remote)` is called for each 408/503 sent by the
  /// guards themselves (for logs and metrics); it may be empty.
  GuardedServer(ConnectionLimits limits, std::function<void(int, const std::string&)> on_reject);
  ~GuardedServer() override;

  /// Headers are in (pre-routing): the request is being handled. False when
  /// the deadline had already closed the connection.
  static bool headers_received();
  /// A body of `bytes` is to be read now: its deadline starts.
  static void reading_body(std::size_t bytes);
  /// The body is in: the handler runs (no deadline while it does).
  static void body_received();
  /// A response of `bytes` is about to be written (post-routing); with
  /// `close` the connection ends after it.
  static void responding(std::size_t bytes, bool close);

  /// Connections open now.
  std::size_t open_connections() const;

  struct Connection;  ///< one accepted socket (connections.cpp)

 private:
  bool process_and_close_socket(socket_t sock) override;
  void reap();

  ConnectionLimits limits_;
  std::function<void(int, const std::string&)> on_reject_;
  mutable std::mutex mutex_;
  std::vector<std::shared_ptr<Connection>> open_;
  void linger_close(int fd);
  struct Lingering {
    int fd;
    long long close_at_ms;
  };
  std::vector<Lingering> lingering_;
  std::condition_variable wake_;
  bool stopping_ = false;
  std::thread reaper_;
};

}  // namespace loopid::server
