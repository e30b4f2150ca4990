#include "server/config.hpp"

#include <algorithm>

#include <cstdlib>
#include <map>
#include <stdexcept>
#include <thread>

#include "server/util.hpp"

namespace loopid::server {
namespace {

int to_int(const std::string& flag, const std::string& value, long min, long max) {
  const auto parsed = parse_int(value);
  if (!parsed || *parsed < min || *parsed > max) {
    throw std::invalid_argument(flag + ": expected an integer in [" + std::to_string(min) + ", " +
                                std::to_string(max) + "], got '" + value + "'");
  }
  return static_cast<int>(*parsed);
}

void parse_listen(const std::string& value, ServerConfig* config) {
  std::string host, port;
  if (!value.empty() && value[0] == '[') {
    const auto close = value.find(']');
    if (close == std::string::npos || close + 1 >= value.size() || value[close + 1] != ':') {
      throw std::invalid_argument("--listen: expected HOST:PORT or [IPV6]:PORT, got '" + value + "'");
    }
    host = value.substr(1, close - 1);
    port = value.substr(close + 2);
  } else {
    const auto colon = value.rfind(':');
    if (colon == std::string::npos) throw std::invalid_argument("--listen: expected HOST:PORT, got '" + value + "'");
    host = value.substr(0, colon);
    port = value.substr(colon + 1);
  }
  if (host.empty()) host = "0.0.0.0";
  config->host = host;
  config->port = to_int("--listen", port, 0, 65535);
}

struct Option {
  const char* flag;
  const char* env;
  void (*apply)(const std::string& flag, const std::string& value, ServerConfig* config);
};

const Option kOptions[] = {
    {"--listen", "LOOPID_LISTEN", [](const std::string&, const std::string& v, ServerConfig* c) { parse_listen(v, c); }},
    {"--store", "LOOPID_STORE", [](const std::string& f, const std::string& v, ServerConfig* c) {
       if (v.empty()) throw std::invalid_argument(f + ": empty store URL");
       c->store = v;
     }},
    {"--store-sync", "LOOPID_STORE_SYNC", [](const std::string& f, const std::string& v, ServerConfig* c) {
       if (v != "normal" && v != "full") throw std::invalid_argument(f + ": expected normal or full, got '" + v + "'");
       c->store_sync = v;
     }},
    {"--store-sync-interval", "LOOPID_STORE_SYNC_INTERVAL", [](const std::string& f, const std::string& v, ServerConfig* c) { c->store_sync_interval_ms = to_int(f, v, 10, 60000); }},
    {"--store-pool", "LOOPID_STORE_POOL", [](const std::string& f, const std::string& v, ServerConfig* c) { c->store_pool = to_int(f, v, 1, 1000); }},
    {"--workers", "LOOPID_WORKERS", [](const std::string& f, const std::string& v, ServerConfig* c) { c->workers = to_int(f, v, 1, 1024); }},
    {"--max-upload-mb", "LOOPID_MAX_UPLOAD_MB", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_upload_mb = to_int(f, v, 1, 1 << 20); }},
    {"--api-keys", "LOOPID_API_KEYS", [](const std::string&, const std::string& v, ServerConfig* c) { c->api_keys_file = v; }},
    {"--queue-size", "LOOPID_QUEUE_SIZE", [](const std::string& f, const std::string& v, ServerConfig* c) { c->queue_size = to_int(f, v, 1, 1000000); }},
    {"--max-jobs-per-key", "LOOPID_MAX_JOBS_PER_KEY", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_jobs_per_key = to_int(f, v, 1, 1000000); }},
    {"--http-threads", "LOOPID_HTTP_THREADS", [](const std::string& f, const std::string& v, ServerConfig* c) { c->http_threads = to_int(f, v, 2, 4096); }},
    {"--read-timeout", "LOOPID_READ_TIMEOUT", [](const std::string& f, const std::string& v, ServerConfig* c) { c->read_timeout_s = to_int(f, v, 1, 3600); }},
    {"--write-timeout", "LOOPID_WRITE_TIMEOUT", [](const std::string& f, const std::string& v, ServerConfig* c) { c->write_timeout_s = to_int(f, v, 1, 3600); }},
    {"--keep-alive-max", "LOOPID_KEEP_ALIVE_MAX", [](const std::string& f, const std::string& v, ServerConfig* c) { c->keep_alive_max = to_int(f, v, 1, 100000); }},
    {"--keep-alive-timeout", "LOOPID_KEEP_ALIVE_TIMEOUT", [](const std::string& f, const std::string& v, ServerConfig* c) { c->keep_alive_timeout_s = to_int(f, v, 1, 3600); }},
    {"--drain-timeout", "LOOPID_DRAIN_TIMEOUT", [](const std::string& f, const std::string& v, ServerConfig* c) { c->drain_timeout_s = to_int(f, v, 0, 86400); }},
    {"--lease", "LOOPID_LEASE", [](const std::string& f, const std::string& v, ServerConfig* c) { c->lease_s = to_int(f, v, 3, 86400); }},
    {"--max-samples", "LOOPID_MAX_SAMPLES", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_samples = to_int(f, v, 10, 2000000000); }},
    {"--max-channels", "LOOPID_MAX_CHANNELS", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_channels = to_int(f, v, 2, 100000); }},
    {"--max-job-timeout", "LOOPID_MAX_JOB_TIMEOUT", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_job_timeout_s = to_int(f, v, 1, 31536000); }},
    {"--max-regressors", "LOOPID_MAX_REGRESSORS", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_regressors = to_int(f, v, 2, 10000000); }},
    {"--header-timeout", "LOOPID_HEADER_TIMEOUT", [](const std::string& f, const std::string& v, ServerConfig* c) { c->header_timeout_s = to_int(f, v, 1, 3600); }},
    {"--max-client-connections", "LOOPID_MAX_CLIENT_CONNECTIONS", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_client_connections = to_int(f, v, 0, 100000); }},
    {"--max-model-states", "LOOPID_MAX_MODEL_STATES", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_model_states = to_int(f, v, 1, 100000); }},
    {"--max-order", "LOOPID_MAX_ORDER", [](const std::string& f, const std::string& v, ServerConfig* c) { c->max_order = to_int(f, v, 1, 100000); }},
    {"--metrics-auth", "LOOPID_METRICS_AUTH", [](const std::string& f, const std::string& v, ServerConfig* c) {
       if (v != "auto" && v != "on" && v != "off") throw std::invalid_argument(f + ": expected auto, on or off, got '" + v + "'");
       c->metrics_auth = v;
     }},
    {"--log-level", "LOOPID_LOG_LEVEL", [](const std::string& f, const std::string& v, ServerConfig* c) {
       if (v != "debug" && v != "info" && v != "warn" && v != "error") {
         throw std::invalid_argument(f + ": expected debug, info, warn or error, got '" + v + "'");
       }
       c->log_level = v;
     }},
};

}  // namespace

std::string usage() {
  return "usage: loopid-server [options]\n"
         "  --listen HOST:PORT      address to listen on (LOOPID_LISTEN, default 127.0.0.1:8080; port 0 = any free)\n"
         "  --store URL             job store (LOOPID_STORE, default sqlite:./loopid-data/loopid.db)\n"
         "  --store-sync MODE       normal: commits reach the disk within the sync interval, in the background;\n"
         "                          full: a job's acceptance and end are on disk before they are answered\n"
         "                          (LOOPID_STORE_SYNC, default normal)\n"
         "  --store-sync-interval MS  background sync period of the store (default 200)\n"
         "  --store-pool N          PostgreSQL store: pooled connections (LOOPID_STORE_POOL, default workers + 4)\n"
         "  --workers N             identification worker threads (LOOPID_WORKERS, default: hardware threads)\n"
         "  --max-upload-mb N       largest request body (LOOPID_MAX_UPLOAD_MB, default 256)\n"
         "  --api-keys FILE         require Bearer keys from FILE, one 'name:key' per line (LOOPID_API_KEYS)\n"
         "  --queue-size N          queued jobs before new ones get 503 (LOOPID_QUEUE_SIZE, default 64)\n"
         "  --max-jobs-per-key N    queued+running jobs per key before 429 (default queue size + workers)\n"
         "  --http-threads N        connection threads (default 32)\n"
         "  --read-timeout S        socket read timeout (default 30)\n"
         "  --write-timeout S       socket write timeout (default 30)\n"
         "  --keep-alive-max N      requests per keep-alive connection (default 100)\n"
         "  --keep-alive-timeout S  idle keep-alive timeout (default 5)\n"
         "  --drain-timeout S       on SIGTERM, wait this long for running jobs before re-queuing them (default 20)\n"
         "  --lease S               job lease duration (default 30)\n"
         "  --log-level LEVEL       debug, info, warn, error (LOOPID_LOG_LEVEL, default info)\n"
         "  --max-samples N         samples per dataset (default 20000000)\n"
         "  --max-channels N        signals per dataset: inputs + outputs + references + feedback (default 64)\n"
         "  --max-regressors N      markov_order x (inputs + outputs) of one job (default 4096)\n"
         "  --max-job-timeout S     largest timeout_s a job may ask for (default 3600)\n"
         "  --max-model-states N    states of a prior model or controller (default 200)\n"
         "  --max-order N           model order a job may ask for (default 200)\n"
         "  --header-timeout S      request line and headers must arrive within S (default 10)\n"
         "  --max-client-connections N  open connections per client address (default 3/4 of --http-threads;\n"
         "                          0 = no cap, when a proxy in front limits clients)\n"
         "  --metrics-auth MODE     auto, on, off: GET /metrics needs an API key (default auto: when --api-keys)\n"
         "  --check URL             exit 0 when GET URL answers 200 (health check), then nothing else\n"
         "  --help                  this text\n"
         "Each flag may also be written --flag=value. Environment variables are LOOPID_ + the flag name.\n"
         "Listening on an address other than loopback needs --api-keys, or LOOPID_ALLOW_ANONYMOUS=1.\n";
}

ServerConfig parse_config(const std::vector<std::string>& args, bool* help) {
  ServerConfig config;
  if (help != nullptr) *help = false;
  // Environment first, flags override.
  for (const auto& option : kOptions) {
    if (const char* value = std::getenv(option.env); value != nullptr && *value != '\0') {
      try {
        option.apply(option.flag, value, &config);
      } catch (const std::invalid_argument& e) {
        throw std::invalid_argument(std::string(option.env) + " (" + e.what() + ")");
      }
    }
  }
  for (std::size_t i = 0; i < args.size(); ++i) {
    std::string flag = args[i];
    if (flag == "--help" || flag == "-h") {
      if (help != nullptr) *help = true;
      return config;
    }
    std::string value;
    bool has_value = false;
    if (const auto eq = flag.find('='); flag.rfind("--", 0) == 0 && eq != std::string::npos) {
      value = flag.substr(eq + 1);
      flag = flag.substr(0, eq);
      has_value = true;
    }
    const Option* found = nullptr;
    for (const auto& option : kOptions) {
      if (flag == option.flag) found = &option;
    }
    if (found == nullptr) throw std::invalid_argument("unknown option '" + args[i] + "' (see --help)");
    if (!has_value) {
      if (i + 1 >= args.size()) throw std::invalid_argument(flag + " needs a value");
      value = args[++i];
    }
    found->apply(flag, value, &config);
  }
  if (config.workers <= 0) {
    config.workers = static_cast<int>(std::thread::hardware_concurrency());
    if (config.workers <= 0) config.workers = 2;
  }
  if (config.store_pool <= 0) config.store_pool = config.workers + 4;
  if (config.max_jobs_per_key <= 0) config.max_jobs_per_key = config.queue_size + config.workers;
  if (config.max_client_connections < 0) config.max_client_connections = std::max(2, config.http_threads * 3 / 4);
  if (const char* anonymous = std::getenv("LOOPID_ALLOW_ANONYMOUS"); anonymous != nullptr) {
    config.allow_anonymous = std::string(anonymous) == "1";
  }
  return config;
}

}  // namespace loopid::server
