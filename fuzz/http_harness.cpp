#include "fuzz/http_harness.hpp"

#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <thread>

#include "server/auth.hpp"
#include "server/config.hpp"
#include "server/http.hpp"
#include "server/jobs.hpp"
#include "server/log.hpp"
#include "server/metrics.hpp"
#include "server/sqlite_store.hpp"

namespace loopid::fuzz {
namespace {

using namespace loopid::server;

/// An answer that does not end within this is a hang (the server's own
/// read and keep-alive timeouts are 1 s each).
constexpr int kReplyTimeoutS = 5;
/// The server's upload limit (ServerConfig::max_upload_mb = 1).
constexpr unsigned long long kMaxBodyBytes = 1 << 20;

[[noreturn]] void finding(const std::string& what) {
  std::fprintf(stderr, "==fuzz== %s\n", what.c_str());
  std::abort();
}

struct InProcessServer {
  std::filesystem::path dir;
  ServerConfig config;
  ApiKeys keys;
  std::unique_ptr<JobStore> store;
  Metrics metrics;
  std::unique_ptr<JobService> jobs;
  std::unique_ptr<HttpApi> http;
  std::thread serving;
  int port = -1;
};

InProcessServer* g_server = nullptr;

/// At exit, before the statics the server threads use are destroyed.
void stop_server() {
  InProcessServer* s = g_server;
  g_server = nullptr;
  s->http->stop();
  s->serving.join();
  s->http.reset();
  s->jobs.reset();
  s->store.reset();
  std::error_code ignored;
  std::filesystem::remove_all(s->dir, ignored);
  delete s;
}

InProcessServer& server() {
  if (g_server != nullptr) return *g_server;
  ::signal(SIGPIPE, SIG_IGN);  // as loopid-server does
  log::init("error");
  auto s = std::make_unique<InProcessServer>();
  std::string dir = (std::filesystem::temp_directory_path() / "loopid-fuzz-XXXXXX").string();
  if (::mkdtemp(dir.data()) == nullptr) finding("mkdtemp: " + std::string(std::strerror(errno)));
  s->dir = dir;
  std::ofstream(s->dir / "keys") << "fuzz:" << kApiKey << "\n";
  s->keys = ApiKeys::load((s->dir / "keys").string());

  s->config.port = 0;
  s->config.store = "sqlite:" + (s->dir / "loopid.db").string();
  s->config.max_upload_mb = 1;
  s->config.http_threads = 4;
  s->config.read_timeout_s = 1;
  s->config.write_timeout_s = 1;
  // One request per connection: the server closes right after its answer
  // (cpp-httplib 0.11.4 loses pipelined requests anyway: each request is
  // read through a fresh buffered stream, and what was read ahead is gone).
  s->config.keep_alive_max = 1;
  s->config.keep_alive_timeout_s = 1;
  s->config.queue_size = 4;
  s->store = open_store(s->config.store);
  JobServiceOptions job_options;
  job_options.workers = 1;  // never started
  job_options.queue_size = s->config.queue_size;
  job_options.max_jobs_per_owner = s->config.queue_size;
  job_options.node_id = "fuzz";
  s->jobs = std::make_unique<JobService>(*s->store, s->metrics, job_options);
  s->http = std::make_unique<HttpApi>(s->config, *s->jobs, *s->store, s->metrics, s->keys);
  std::string error;
  s->port = s->http->bind(&error);
  if (s->port < 0) finding(error);
  HttpApi* http = s->http.get();
  s->serving = std::thread([http] {
    if (!http->serve()) finding("the accept loop failed");
  });
  g_server = s.release();
  std::atexit(stop_server);
  return *g_server;
}

int connect_to(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) finding("socket: " + std::string(std::strerror(errno)));
  timeval timeout{};
  timeout.tv_sec = kReplyTimeoutS;
  ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &timeout, sizeof timeout);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(static_cast<std::uint16_t>(port));
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  int error = 0;
  if (::connect(fd, reinterpret_cast<const sockaddr*>(&address), sizeof address) != 0) {
    error = errno;
    if (error == EINTR) {  // libFuzzer's timer signal: the connection goes on
      pollfd writable{fd, POLLOUT, 0};
      while (::poll(&writable, 1, kReplyTimeoutS * 1000) < 0 && errno == EINTR) {
      }
      socklen_t length = sizeof error;
      if (::getsockopt(fd, SOL_SOCKET, SO_ERROR, &error, &length) != 0) error = errno;
      if (error == 0 && (writable.revents & POLLOUT) == 0) error = ETIMEDOUT;
    }
  }
  if (error != 0) finding("the server no longer accepts connections: " + std::string(std::strerror(error)));
  return fd;
}

/// Whether `request` starts with a whole HTTP request by its framing: the
/// end of the headers and, after it, at least as many bytes as a numeric
/// Content-Length asks for (without one, or with one the server refuses at
/// once, the headers are all it waits for).
bool starts_with_whole_request(std::string_view request) {
  const auto end = request.find("\r\n\r\n");
  if (end == std::string_view::npos) return false;
  const std::size_t body = request.size() - end - 4;
  constexpr std::string_view kLength = "content-length:";
  for (auto line = request.find("\r\n"); line < end; line = request.find("\r\n", line + 2)) {
    std::string_view field = request.substr(line + 2, kLength.size());
    if (field.size() < kLength.size() ||
        !std::equal(field.begin(), field.end(), kLength.begin(),
                    [](char a, char b) { return std::tolower(static_cast<unsigned char>(a)) == b; })) {
      continue;
    }
    const char* p = request.data() + line + 2 + kLength.size();
    const char* const stop = request.data() + end;
    while (p < stop && (*p == ' ' || *p == '\t')) ++p;
    unsigned long long length = 0;
    const auto [next, status] = std::from_chars(p, stop, length);
    if (status != std::errc() || (next < stop && *next != '\r')) return true;  // answered 400 or 413 at once
    return body >= length || length > kMaxBodyBytes;
  }
  return true;
}

/// One connection: the request, then the answer until the server closes
/// (it does right after its answer: keep_alive_max = 1). cpp-httplib 0.11.4
/// writes no answer to a client that has shut down its writing side (it
/// peeks at the socket before writing and takes the end of input for a
/// closed peer), so that side is shut down only after a partial request,
/// which the server would otherwise wait on until its read timeout.
std::string exchange(int port, std::string_view request) {
  using Clock = std::chrono::steady_clock;
  const int fd = connect_to(port);
  std::size_t sent = 0;
  while (sent < request.size()) {
    const ssize_t n = ::send(fd, request.data() + sent, request.size() - sent, MSG_NOSIGNAL);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;  // closed early (after a 413, say): its answer is still read
    sent += static_cast<std::size_t>(n);
  }
  if (!starts_with_whole_request(request)) ::shutdown(fd, SHUT_WR);
  const auto deadline = Clock::now() + std::chrono::seconds(kReplyTimeoutS);
  std::string reply;
  char buffer[16384];
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
    pollfd readable{fd, POLLIN, 0};
    const int events = left > 0 ? ::poll(&readable, 1, static_cast<int>(left)) : 0;
    if (events < 0 && errno == EINTR) continue;
    if (events == 0) {
      finding("the server did not end its answer within " + std::to_string(kReplyTimeoutS) + " s; so far:\n" +
              reply.substr(0, 2000));
    }
    const ssize_t n = ::recv(fd, buffer, sizeof buffer, 0);
    if (n > 0) {
      reply.append(buffer, static_cast<std::size_t>(n));
    } else if (n < 0 && errno == EINTR) {
      continue;
    } else {
      break;  // closed, or reset with unread input
    }
  }
  ::close(fd);
  return reply;
}

}  // namespace

void exchange_and_check(std::string_view request) {
  const int port = server().port;
  const std::string reply = exchange(port, request);
  static const bool echo = std::getenv("LOOPID_FUZZ_ECHO") != nullptr;
  if (echo) std::fprintf(stderr, "%s\n", reply.c_str());
  const std::string internal = "HTTP/1.1 500 ";
  for (auto pos = reply.find(internal); pos != std::string::npos; pos = reply.find(internal, pos + 1)) {
    if (pos == 0 || reply[pos - 1] == '\n') finding("the server answered 500:\n" + reply.substr(pos, 2000));
  }
  const std::string alive = exchange(port, "GET /livez HTTP/1.1\r\nHost: fuzz\r\nConnection: close\r\n\r\n");
  if (alive.rfind("HTTP/1.1 200 ", 0) != 0) finding("GET /livez after the input answered:\n" + alive.substr(0, 2000));
}

}  // namespace loopid::fuzz
