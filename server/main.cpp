// loopid-server: the HTTP service (docs/api.md "Programs").

#include <pthread.h>
#include <sys/stat.h>
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "api/platform.hpp"
#include "server/auth.hpp"
#include "server/config.hpp"
#include "server/http.hpp"
#include "server/jobs.hpp"
#include "server/log.hpp"
#include "server/metrics.hpp"
#include "server/sqlite_store.hpp"
#include "server/util.hpp"

// After the headers that bring in Eigen: <httplib.h> pulls in <resolv.h>,
// whose `_res` macro breaks Eigen's templates.
#include <httplib.h>

using namespace loopid::server;

namespace {

std::string node_name() {
  char host[256] = {0};
  if (::gethostname(host, sizeof host - 1) != 0) host[0] = '\0';
  return std::string(host[0] != '\0' ? host : "node") + ":" + std::to_string(::getpid()) + ":" + random_hex(2);
}

/// 127.0.0.0/8, ::1 and localhost: reachable from this machine only.
bool is_loopback(const std::string& host) {
  return host == "localhost" || host == "::1" || host.rfind("127.", 0) == 0;
}

std::string url_host(const std::string& host) {
  return host.find(':') != std::string::npos ? "[" + host + "]" : host;
}

/// `loopid-server --check URL`: exit 0 when GET URL answers 200 (the
/// container HEALTHCHECK; the runtime image has no curl).
int check_url(const std::string& url) {
  const auto scheme_end = url.find("://");
  const auto path_start = url.find('/', scheme_end == std::string::npos ? 0 : scheme_end + 3);
  const std::string origin = path_start == std::string::npos ? url : url.substr(0, path_start);
  const std::string path = path_start == std::string::npos ? "/" : url.substr(path_start);
  httplib::Client client(origin);
  client.set_connection_timeout(3, 0);
  client.set_read_timeout(5, 0);
  const auto response = client.Get(path.c_str());
  if (!response) {
    std::cerr << "loopid-server --check: " << url << ": " << httplib::to_string(response.error()) << "\n";
    return 1;
  }
  if (response->status != 200) {
    std::cerr << "loopid-server --check: " << url << ": HTTP " << response->status << "\n";
    return 1;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 3 && std::string(argv[1]) == "--check") return check_url(argv[2]);
  loopid::api::use_huge_pages(argv);  // before any thread starts
  // One arena per hardware thread, at most 8 (at most 512 MiB kept for reuse).
  loopid::api::tune_allocator_for_server(static_cast<int>(std::min(8u, std::thread::hardware_concurrency())));

  // Signals go to one thread that waits for them; every other thread
  // (created below) inherits this mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  ::signal(SIGPIPE, SIG_IGN);
  // A write past the file size limit fails with EFBIG (the store answers
  // 503) instead of killing the process.
  ::signal(SIGXFSZ, SIG_IGN);

  ServerConfig config;
  try {
    bool help = false;
    config = parse_config(std::vector<std::string>(argv + 1, argv + argc), &help);
    if (help) {
      std::cout << usage();
      return 0;
    }
  } catch (const std::exception& e) {
    std::cerr << "loopid-server: " << e.what() << "\n" << usage();
    return 2;
  }
  log::init(config.log_level);

  ApiKeys keys;
  if (!config.api_keys_file.empty()) {
    try {
      keys = ApiKeys::load(config.api_keys_file);
    } catch (const std::exception& e) {
      std::cerr << "loopid-server: " << e.what() << "\n";
      return 2;
    }
    struct stat info {};
    if (::stat(config.api_keys_file.c_str(), &info) == 0 && (info.st_mode & 0077) != 0) {
      log::warn("the API key file is readable by other users; chmod 600 it",
                {{"file", config.api_keys_file}});
    }
    log::info("API keys loaded", {{"keys", keys.size()}});
  }

  if (!keys.enabled() && !is_loopback(config.host) && !config.allow_anonymous) {
    std::cerr << "loopid-server: refusing to listen on " << config.host
              << " without --api-keys: anyone who reaches it could submit jobs and read every result. "
                 "Give --api-keys FILE, listen on 127.0.0.1, or set LOOPID_ALLOW_ANONYMOUS=1 to accept it.\n";
    return 2;
  }

  std::unique_ptr<JobStore> store;
  try {
    StoreOptions store_options;
    store_options.full_sync = config.store_sync == "full";
    store_options.sync_interval_ms = config.store_sync_interval_ms;
    store_options.pool_size = config.store_pool;
    store = open_store(config.store, store_options);
  } catch (const std::exception& e) {
    std::cerr << "loopid-server: cannot open store: " << e.what() << "\n";
    return 1;
  }

  Metrics metrics;
  JobServiceOptions job_options;
  job_options.workers = config.workers;
  job_options.queue_size = config.queue_size;
  job_options.max_jobs_per_owner = config.max_jobs_per_key;
  job_options.lease_s = config.lease_s;
  job_options.drain_timeout_s = config.drain_timeout_s;
  job_options.node_id = node_name();
  JobService jobs(*store, metrics, job_options);

  HttpApi http(config, jobs, *store, metrics, keys);
  std::string error;
  const int port = http.bind(&error);
  if (port < 0) {
    std::cerr << "loopid-server: " << error << "\n";
    return 1;
  }
  jobs.start();

  std::atomic<bool> serve_ok{true};
  // The signal thread stops the listener until it has stopped; `stopper`
  // orders its calls of `http.stop()` with main's end of serving.
  std::mutex stopper;
  bool serving_done = false;
  std::thread serving([&] { serve_ok = http.serve(); });

  std::thread signal_waiter([&] {
    int received = 0;
    if (sigwait(&signals, &received) != 0) return;
    {
      std::lock_guard<std::mutex> lock(stopper);
      if (serving_done) return;  // woken by main below: the listener ended by itself
    }
    log::info("shutdown requested: draining", {{"signal", received == SIGTERM ? "SIGTERM" : "SIGINT"}});
    // Refuse new work, let running jobs finish or re-queue them, while
    // status requests are still answered; then close the listener.
    jobs.drain();
    log::info("jobs drained; closing the listener");
    for (;;) {
      {
        std::lock_guard<std::mutex> lock(stopper);
        if (serving_done) break;
        http.stop();
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });

  log::info("loopid-server started", {{"listen", config.host + ":" + std::to_string(port)},
                                      {"store", redact_store_url(config.store)},
                                      {"workers", config.workers},
                                      {"queue_size", config.queue_size},
                                      {"auth", keys.enabled() ? "api-keys" : "none"},
                                      {"max_upload_mb", config.max_upload_mb}});
  std::printf("listening on http://%s:%d\n", url_host(config.host).c_str(), port);
  std::fflush(stdout);

  serving.join();
  {
    std::lock_guard<std::mutex> lock(stopper);
    serving_done = true;
  }
  // The signal thread ends before anything it uses is destroyed: woken with
  // a signal of its own when none came (the listener ended by itself).
  pthread_kill(signal_waiter.native_handle(), SIGTERM);
  signal_waiter.join();
  const bool clean = jobs.stop();
  log::info("loopid-server stopped", {{"clean", clean}});
  log::flush();
  if (!clean) std::_Exit(serve_ok ? 0 : 1);
  return serve_ok ? 0 : 1;
}
