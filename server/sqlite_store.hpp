#pragma once
/// \file sqlite_store.hpp
/// The embedded JobStore: one SQLite file in WAL mode, one connection guarded
/// by a mutex, schema migrations by PRAGMA user_version, and an exclusive
/// lock file so two processes never share the file.
///
/// Durability: every commit survives a crash of the process (WAL). Against a
/// power cut or kernel crash, with StoreOptions::full_sync the transactions
/// a client is told about (a job accepted, a job's end with its result or
/// problem, a cancellation, a dataset) commit with synchronous=FULL, i.e.
/// are on disk before they are answered; the bookkeeping between them
/// (claiming a job, lease renewals, progress, re-queuing on shutdown) always
/// commits with synchronous=NORMAL. Without full_sync (the default) every
/// commit is NORMAL and a background thread checkpoints the WAL, syncing it,
/// every sync_interval_ms: a power cut loses at most the commits of that
/// last interval. Either way a power cut only rolls the file back to an
/// earlier committed state (transactions are atomic; a running job found
/// at start-up is re-queued), never half-stores anything. The checkpoints
/// run on their own connection, so no request waits for one.

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "server/store.hpp"

struct sqlite3;

namespace loopid::server {

class SqliteStore final : public JobStore {
 public:
  /// Opens (creating the parent directory and the file when missing) and
  /// migrates. Throws std::runtime_error with a clear message on failure.
  explicit SqliteStore(const std::string& path, const StoreOptions& options = {});
  ~SqliteStore() override;
  SqliteStore(const SqliteStore&) = delete;
  SqliteStore& operator=(const SqliteStore&) = delete;

  bool exclusive() const override { return true; }
  bool ping() override;

  AdmitResult create_job(const NewJob& job, int max_queued, int max_owner_active) override;
  std::optional<JobRecord> get_job(const std::string& id) override;
  std::optional<std::string> get_spec(const std::string& id) override;
  std::vector<SpecPayload> get_spec_payloads(const std::string& id) override;
  std::optional<JobRecord> find_by_idempotency_key(const std::string& owner, const std::string& key) override;
  ListPage list_jobs(const ListQuery& query) override;
  std::map<JobState, std::int64_t> count_by_state() override;

  std::optional<JobRecord> claim_next(const Lease& lease, std::int64_t now) override;
  bool heartbeat(const std::string& job_id, const std::string& lease_token, std::int64_t new_expiry,
                 bool* cancel_requested) override;
  void set_progress(const std::string& job_id, const std::string& lease_token, double progress) override;
  bool finish_job(const std::string& job_id, const std::string& lease_token, const std::string& result,
                  std::int64_t now) override;
  bool fail_job(const std::string& job_id, const std::string& lease_token, JobState final_state,
                const std::string& problem, std::int64_t now) override;
  bool release_job(const std::string& job_id, const std::string& lease_token) override;
  std::optional<JobState> request_cancel(const std::string& job_id, const std::string& problem,
                                         std::int64_t now) override;
  std::optional<std::string> get_result(const std::string& job_id) override;
  std::vector<std::string> requeue_abandoned(std::int64_t now, bool all_running) override;

  DatasetRecord put_dataset(const DatasetRecord& dataset, bool* created) override;
  std::optional<DatasetRecord> get_dataset(const std::string& id) override;

 private:
  void exec(const char* sql);
  void migrate();
  /// synchronous=FULL (true, only with full_sync) or NORMAL for the next
  /// commits; caller holds mutex_.
  void set_durable(bool durable);
  void syncer_loop();

  std::mutex mutex_;
  sqlite3* db_ = nullptr;
  int lock_fd_ = -1;
  bool durable_sync_ = true;
  std::string path_;
  StoreOptions options_;

  // Background WAL checkpoints (and with them the WAL's fsync).
  sqlite3* checkpoint_db_ = nullptr;
  std::thread syncer_;
  std::mutex syncer_mutex_;
  std::condition_variable syncer_cv_;
  bool syncer_stop_ = false;
  std::atomic<std::uint64_t> commits_{0};
};

/// Creates the store named by a URL: "sqlite:PATH" (or "sqlite://PATH").
/// Throws std::runtime_error naming the problem for an unsupported URL.
std::unique_ptr<JobStore> open_store(const std::string& url, const StoreOptions& options = {});

}  // namespace loopid::server
