#pragma once
/// \file sqlite_store.hpp
/// The embedded JobStore: one SQLite file in WAL mode with synchronous=FULL
/// (a committed job or result survives a power cut), one connection guarded
/// by a mutex, schema migrations by PRAGMA user_version, and an exclusive
/// lock file so two processes never share the file.

#include <memory>
#include <mutex>
#include <string>

#include "server/store.hpp"

struct sqlite3;

namespace loopid::server {

class SqliteStore final : public JobStore {
 public:
  /// Opens (creating the parent directory and the file when missing) and
  /// migrates. Throws std::runtime_error with a clear message on failure.
  explicit SqliteStore(const std::string& path);
  ~SqliteStore() override;
  SqliteStore(const SqliteStore&) = delete;
  SqliteStore& operator=(const SqliteStore&) = delete;

  bool exclusive() const override { return true; }
  bool ping() override;

  AdmitResult create_job(const NewJob& job, int max_queued, int max_owner_active) override;
  std::optional<JobRecord> get_job(const std::string& id) override;
  std::optional<std::string> get_spec(const std::string& id) override;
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

  std::mutex mutex_;
  sqlite3* db_ = nullptr;
  int lock_fd_ = -1;
  std::string path_;
};

/// Creates the store named by a URL: "sqlite:PATH" (or "sqlite://PATH").
/// Throws std::runtime_error naming the problem for an unsupported URL.
std::unique_ptr<JobStore> open_store(const std::string& url);

}  // namespace loopid::server
