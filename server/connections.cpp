#include "server/connections.hpp"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <poll.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>

#include "server/problem.hpp"

namespace loopid::server {

namespace {

long long now_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

std::string peer_address(int fd) {
  sockaddr_storage addr{};
  socklen_t len = sizeof addr;
  if (::getpeername(fd, reinterpret_cast<sockaddr*>(&addr), &len) != 0) return "?";
  char text[INET6_ADDRSTRLEN] = {0};
  if (addr.ss_family == AF_INET) {
    ::inet_ntop(AF_INET, &reinterpret_cast<sockaddr_in*>(&addr)->sin_addr, text, sizeof text);
  } else if (addr.ss_family == AF_INET6) {
    ::inet_ntop(AF_INET6, &reinterpret_cast<sockaddr_in6*>(&addr)->sin6_addr, text, sizeof text);
  }
  return text;
}

/// Time to move `bytes` at `rate` bytes/s [ms], at most a day.
long long transfer_ms(std::size_t bytes, double rate) {
  return static_cast<long long>(std::min(86400e3, 1000.0 * static_cast<double>(bytes) / rate));
}

/// Best-effort raw response on a connection nothing was written to yet.
void send_raw_problem(int fd, int status, const std::string& slug, const std::string& detail, int retry_after_s) {
  const std::string body = make_problem(status, slug, status_title(status), detail).dump();
  std::string head = "HTTP/1.1 " + std::to_string(status) + " " + status_title(status) +
                     "\r\nContent-Type: application/problem+json\r\nContent-Length: " + std::to_string(body.size()) +
                     "\r\nConnection: close\r\nCache-Control: no-store\r\n";
  if (retry_after_s > 0) head += "Retry-After: " + std::to_string(retry_after_s) + "\r\n";
  const std::string text = head + "\r\n" + body;
  static_cast<void>(::send(fd, text.data(), text.size(), MSG_NOSIGNAL | MSG_DONTWAIT));
}

}  // namespace

struct GuardedServer::Connection {
  enum Phase { kReading = 0, kHandling = 1, kClosed = 2 };
  int fd = -1;  ///< the socket; closed only after this connection is forgotten
  std::string remote;
  std::atomic<int> phase{kReading};
  std::atomic<long long> deadline_ms{0};
  std::atomic<bool> responded{false};  ///< something was written on the connection
  bool close_requested = false;        ///< the server ends the connection after this response
};

namespace {

thread_local GuardedServer::Connection* t_connection = nullptr;
thread_local const ConnectionLimits* t_limits = nullptr;

/// Waits until `fd` is ready for `events` or `timeout_ms` passed (EINTR retried).
bool wait_ready(int fd, short events, long long timeout_ms) {
  pollfd p{fd, events, 0};
  const long long end = now_ms() + timeout_ms;
  for (;;) {
    const long long left = std::max(0LL, end - now_ms());
    const int rc = ::poll(&p, 1, static_cast<int>(std::min(left, 1LL << 30)));
    if (rc > 0) return true;
    if (rc == 0) return false;
    if (errno != EINTR) return false;
  }
}

/// The stream of one connection: reads through a buffer that lives as long
/// as the connection, so bytes of a pipelined next request read ahead with
/// this one are not lost.
class ConnectionStream final : public httplib::Stream {
 public:
  ConnectionStream(int fd, long long read_timeout_ms, long long write_timeout_ms)
      : fd_(fd), read_timeout_ms_(read_timeout_ms), write_timeout_ms_(write_timeout_ms) {}

  bool buffered() const { return off_ < len_; }

  bool is_readable() const override { return buffered() || wait_ready(fd_, POLLIN, read_timeout_ms_); }
  bool is_writable() const override { return wait_ready(fd_, POLLOUT, write_timeout_ms_); }

  ssize_t read(char* ptr, size_t size) override {
    if (!buffered()) {
      if (!is_readable()) return -1;
      if (size >= sizeof buf_) return receive(ptr, size);
      const ssize_t n = receive(buf_, sizeof buf_);
      if (n <= 0) return n;
      off_ = 0;
      len_ = static_cast<size_t>(n);
    }
    const size_t n = std::min(size, len_ - off_);
    std::memcpy(ptr, buf_ + off_, n);
    off_ += n;
    return static_cast<ssize_t>(n);
  }

  ssize_t write(const char* ptr, size_t size) override {
    if (!is_writable()) return -1;
    for (;;) {
      const ssize_t n = ::send(fd_, ptr, size, MSG_NOSIGNAL);
      if (n >= 0 || errno != EINTR) return n;
    }
  }

  void get_remote_ip_and_port(std::string& ip, int& port) const override { address(true, ip, port); }
  void get_local_ip_and_port(std::string& ip, int& port) const override { address(false, ip, port); }
  socket_t socket() const override { return fd_; }

 private:
  ssize_t receive(char* ptr, size_t size) {
    for (;;) {
      const ssize_t n = ::recv(fd_, ptr, size, 0);
      if (n >= 0 || errno != EINTR) return n;
    }
  }

  void address(bool remote, std::string& ip, int& port) const {
    sockaddr_storage addr{};
    socklen_t len = sizeof addr;
    port = 0;
    ip.clear();
    if ((remote ? ::getpeername(fd_, reinterpret_cast<sockaddr*>(&addr), &len)
                : ::getsockname(fd_, reinterpret_cast<sockaddr*>(&addr), &len)) != 0) {
      return;
    }
    char text[INET6_ADDRSTRLEN] = {0};
    if (addr.ss_family == AF_INET) {
      const auto* a = reinterpret_cast<sockaddr_in*>(&addr);
      ::inet_ntop(AF_INET, &a->sin_addr, text, sizeof text);
      port = ntohs(a->sin_port);
    } else if (addr.ss_family == AF_INET6) {
      const auto* a = reinterpret_cast<sockaddr_in6*>(&addr);
      ::inet_ntop(AF_INET6, &a->sin6_addr, text, sizeof text);
      port = ntohs(a->sin6_port);
    }
    ip = text;
  }

  int fd_;
  long long read_timeout_ms_, write_timeout_ms_;
  char buf_[4096];
  size_t off_ = 0, len_ = 0;
};

}  // namespace

GuardedServer::GuardedServer(ConnectionLimits limits, std::function<void(int, const std::string&)> on_reject)
    : limits_(limits), on_reject_(std::move(on_reject)) {
  reaper_ = std::thread([this] { reap(); });
}

GuardedServer::~GuardedServer() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  reaper_.join();
  for (const Lingering& l : lingering_) ::close(l.fd);
}

std::size_t GuardedServer::open_connections() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return open_.size();
}

void GuardedServer::linger_close(int fd) {
  ::shutdown(fd, SHUT_WR);
  std::lock_guard<std::mutex> lock(mutex_);
  lingering_.push_back({fd, now_ms() + limits_.linger_ms});
}

bool GuardedServer::process_and_close_socket(socket_t sock) {
  auto conn = std::make_shared<Connection>();
  conn->fd = sock;
  conn->remote = peer_address(sock);
  conn->deadline_ms = now_ms() + 1000LL * limits_.header_timeout_s;
  bool over_cap = false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (limits_.max_per_client > 0) {
      const auto same = std::count_if(open_.begin(), open_.end(),
                                      [&](const std::shared_ptr<Connection>& c) { return c->remote == conn->remote; });
      over_cap = static_cast<std::size_t>(same) >= limits_.max_per_client;
    }
    if (!over_cap) open_.push_back(conn);
  }
  if (over_cap) {
    send_raw_problem(sock, 503, "too-many-connections",
                     "this address already has " + std::to_string(limits_.max_per_client) +
                         " open connections (--max-client-connections); close some or retry later",
                     limits_.retry_after_s);
    if (on_reject_) on_reject_(503, conn->remote);
    linger_close(sock);
    return true;
  }

  ConnectionStream stream(sock, 1000LL * read_timeout_sec_ + read_timeout_usec_ / 1000,
                          1000LL * write_timeout_sec_ + write_timeout_usec_ / 1000);
  t_connection = conn.get();
  t_limits = &limits_;
  bool ok = false;
  for (std::size_t count = keep_alive_max_count_; count > 0 && svr_sock_ != INVALID_SOCKET; --count) {
    // Idle between requests: cpp-httplib's keep-alive wait, in slices so a
    // stopping server is noticed.
    bool ready = stream.buffered();
    for (long long waited = 0; !ready && waited < 1000LL * keep_alive_timeout_sec_ && svr_sock_ != INVALID_SOCKET;
         waited += 100) {
      ready = wait_ready(sock, POLLIN, 100);
    }
    if (!ready) break;
    bool connection_closed = false;
    ok = process_request(stream, count == 1, connection_closed, nullptr);
    if (!ok || connection_closed || conn->close_requested || conn->phase.load() == Connection::kClosed) break;
  }
  t_connection = nullptr;
  t_limits = nullptr;
  {
    std::lock_guard<std::mutex> lock(mutex_);  // from here the reaper no longer sees the socket
    open_.erase(std::remove(open_.begin(), open_.end(), conn), open_.end());
  }
  if (conn->close_requested) {
    linger_close(sock);
  } else {
    ::shutdown(sock, SHUT_RDWR);
    ::close(sock);
  }
  return ok;
}

void GuardedServer::reap() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (!stopping_) {
    wake_.wait_for(lock, std::chrono::milliseconds(100));
    const long long now = now_ms();
    for (const auto& conn : open_) {
      if (conn->phase.load() != Connection::kReading || conn->deadline_ms.load() > now) continue;
      int expected = Connection::kReading;
      if (!conn->phase.compare_exchange_strong(expected, Connection::kClosed)) continue;
      if (!conn->responded.load()) {
        send_raw_problem(conn->fd, 408, "request-timeout",
                         "the request was not received in time (--header-timeout " +
                             std::to_string(limits_.header_timeout_s) + " s)",
                         0);
      }
      ::shutdown(conn->fd, SHUT_RDWR);  // the connection thread's read fails; it closes
      if (on_reject_) on_reject_(408, conn->remote);
    }
    const auto due = std::partition(lingering_.begin(), lingering_.end(),
                                    [&](const Lingering& l) { return l.close_at_ms > now; });
    for (auto it = due; it != lingering_.end(); ++it) ::close(it->fd);
    lingering_.erase(due, lingering_.end());
  }
}

bool GuardedServer::headers_received() {
  if (t_connection == nullptr) return true;
  // (Called twice for `Expect: 100-continue`: then the phase may be kHandling already.)
  int expected = Connection::kReading;
  return t_connection->phase.compare_exchange_strong(expected, Connection::kHandling) ||
         expected != Connection::kClosed;
}

void GuardedServer::reading_body(std::size_t bytes) {
  if (t_connection == nullptr) return;
  t_connection->deadline_ms = now_ms() + 1000LL * t_limits->header_timeout_s + transfer_ms(bytes, t_limits->min_rate);
  int expected = Connection::kHandling;
  t_connection->phase.compare_exchange_strong(expected, Connection::kReading);
}

void GuardedServer::body_received() {
  if (t_connection == nullptr) return;
  int expected = Connection::kReading;
  t_connection->phase.compare_exchange_strong(expected, Connection::kHandling);
}

void GuardedServer::responding(std::size_t bytes, bool close) {
  if (t_connection == nullptr) return;
  t_connection->responded = true;
  if (close) t_connection->close_requested = true;
  t_connection->deadline_ms = now_ms() + 1000LL * (t_limits->keep_alive_timeout_s + t_limits->header_timeout_s) +
                              transfer_ms(bytes, t_limits->min_rate);
  int expected = Connection::kHandling;
  t_connection->phase.compare_exchange_strong(expected, Connection::kReading);
}

}  // namespace loopid::server
