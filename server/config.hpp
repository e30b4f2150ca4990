#pragma once
/// \file config.hpp
/// Everything `loopid-server` can be told, from flags and environment
/// variables (a flag wins over its variable; docs/api.md "Programs").

#include <string>
#include <vector>

namespace loopid::server {

struct ServerConfig {
  std::string host = "127.0.0.1";     ///< --listen HOST:PORT / LOOPID_LISTEN
  int port = 8080;                    ///< 0 = any free port (the real one is printed)
  std::string store = "sqlite:./loopid-data/loopid.db";  ///< --store / LOOPID_STORE
  /// --store-sync / LOOPID_STORE_SYNC: "normal" (SQLite commits reach the disk
  /// within store_sync_interval_ms, in the background) or "full" (a job's
  /// acceptance and end are on disk before they are answered).
  std::string store_sync = "normal";
  int store_sync_interval_ms = 200;   ///< --store-sync-interval: background WAL sync period [ms]
  /// --store-pool / LOOPID_STORE_POOL: connections of a PostgreSQL store,
  /// shared by the workers, the lease keeper and the HTTP threads (0 =
  /// workers + 4; one more LISTENs).
  int store_pool = 0;
  int workers = 0;                    ///< --workers / LOOPID_WORKERS (0 = hardware threads)
  long max_upload_mb = 256;           ///< --max-upload-mb / LOOPID_MAX_UPLOAD_MB
  std::string api_keys_file;          ///< --api-keys / LOOPID_API_KEYS ("" = no auth)
  int queue_size = 64;                ///< --queue-size / LOOPID_QUEUE_SIZE: queued jobs before 503
  int max_jobs_per_key = 0;           ///< --max-jobs-per-key: queued+running per key before 429 (0 = queue_size + workers)
  int http_threads = 32;              ///< --http-threads: connection threads
  int read_timeout_s = 30;            ///< --read-timeout: socket read timeout [s]
  int write_timeout_s = 30;           ///< --write-timeout: socket write timeout [s]
  int keep_alive_max = 100;           ///< --keep-alive-max: requests per connection
  int keep_alive_timeout_s = 5;       ///< --keep-alive-timeout: idle keep-alive [s]
  int drain_timeout_s = 20;           ///< --drain-timeout: on SIGTERM, wait this long for running jobs [s]
  int lease_s = 30;                   ///< --lease: job lease; heartbeat every third of it [s]
  int retry_after_s = 5;              ///< Retry-After for 503/429 [s] (those replies close the connection)
  int header_timeout_s = 10;          ///< --header-timeout: request line + headers must arrive within [s]
  /// --max-client-connections: open connections per remote address
  /// (-1 = three quarters of --http-threads; 0 = no cap, e.g. behind a proxy
  /// that limits per client itself).
  int max_client_connections = -1;
  /// --metrics-auth auto|on|off: GET /metrics needs an API key (auto = when
  /// --api-keys is given).
  std::string metrics_auth = "auto";
  /// LOOPID_ALLOW_ANONYMOUS=1: listen on a non-loopback address without
  /// --api-keys (refused otherwise).
  bool allow_anonymous = false;
  std::string log_level = "info";     ///< --log-level / LOOPID_LOG_LEVEL
  // Resource limits of one job, checked after the spec parsed (422):
  long max_samples = 20000000;        ///< --max-samples: samples per dataset
  int max_channels = 64;              ///< --max-channels: inputs + outputs + references + feedback signals
  int max_job_timeout_s = 3600;       ///< --max-job-timeout: largest timeout_s a job may ask for [s]
  int max_regressors = 4096;          ///< --max-regressors: markov_order × (inputs + outputs), the ARX regression width
  int max_model_states = 200;         ///< --max-model-states: states of a prior model or controller
  int max_order = 200;                ///< --max-order: model order a job may ask for

  long max_upload_bytes() const { return max_upload_mb * 1024L * 1024L; }
};

/// Parses flags and environment. Throws std::invalid_argument with a message
/// for the user. Sets `*help` when --help was given (then nothing else matters).
ServerConfig parse_config(const std::vector<std::string>& args, bool* help);
std::string usage();

}  // namespace loopid::server
