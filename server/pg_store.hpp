#pragma once
/// \file pg_store.hpp
/// The JobStore on PostgreSQL (libpq), for several loopid-server replicas
/// sharing one database: no shared disk, no leader (docs/replicas.md).
///
/// - Schema: versioned migrations applied at start-up inside one
///   transaction that first takes a transaction-level advisory lock, so two
///   replicas starting at once on an empty database migrate once (the
///   second finds the versions applied). `loopid_schema` records each
///   version with the process that applied it.
/// - Connections: a fixed pool (StoreOptions::pool_size) shared by the
///   workers, the lease keeper and the HTTP threads, two of them held back
///   for the workers and the keeper (prioritise_current_thread); one more
///   connection LISTENs. TCP keepalives and a user timeout notice a dead
///   peer within 30 s. A connection found broken (or closed by the server:
///   its pending input is read first) is reset on its next use; a call
///   that fails because the database cannot serve (connection lost,
///   shutting down, too many connections, read-only) throws
///   StoreUnavailable, and ping() is false until a statement succeeds again.
/// - Time: every time the store writes (created, started and finished at,
///   lease expiries) is the database's clock (`loopid_now_ms()`), never a
///   replica's; the expiry a caller passes is used as a duration from its
///   own `now`.
/// - Claim: one UPDATE of the oldest queued job chosen by
///   `SELECT ... FOR UPDATE SKIP LOCKED` that sets state, owner, random
///   token and expiry. Heartbeat, progress, finish, fail and release name
///   the token; a result is written once per job.
/// - Admission (queue size, per-key limit) is serialised across replicas by
///   a transaction-level advisory lock; idempotency keys by a unique index
///   (INSERT ... ON CONFLICT DO NOTHING), not a read-then-write. It is one
///   call of `loopid_admit` (spec and payloads included), and a job's end one
///   statement: a job costs the database a handful of round trips.
/// - Events: a trigger NOTIFYs `loopid_jobs` with "state:id" whenever a
///   job is queued or ends; the listener calls the subscriber, so idle
///   workers and the long-poll waiters of that job on every replica wake at
///   once.
/// - Spec payloads, results and datasets live in the database (bytea,
///   datasets content-addressed by SHA-256 per owner).

#include <atomic>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "server/store.hpp"

typedef struct pg_conn PGconn;

namespace loopid::server {

class PgStore final : public JobStore {
 public:
  /// Connects the pool (`url`: a libpq connection URI or string), migrates
  /// and starts the listener. Throws std::runtime_error naming the cause.
  PgStore(const std::string& url, const StoreOptions& options);
  ~PgStore() override;
  PgStore(const PgStore&) = delete;
  PgStore& operator=(const PgStore&) = delete;

  bool exclusive() const override { return false; }
  bool ping() override;
  void subscribe(std::function<void(StoreEvent, const std::string&)> on_event) override;
  void prioritise_current_thread() override;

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

  class Connection;  ///< one pooled connection in use (pg_store.cpp)

 private:
  friend class Connection;
  /// A connection of the pool and the statements prepared on it (SQL text →
  /// name; lost when the connection is reset).
  struct Pooled {
    PGconn* conn = nullptr;
    std::unordered_map<std::string, std::string> prepared;
    std::uint64_t checked = 0;  ///< the outage count when it last worked
  };
  Pooled* acquire();
  void give_back(Pooled* conn);
  void migrate();
  void listener_loop();

  std::string url_;
  StoreOptions options_;
  std::mutex pool_mutex_;
  std::condition_variable pool_cv_;
  std::vector<Pooled*> idle_;
  std::vector<std::unique_ptr<Pooled>> all_;
  std::atomic<bool> failed_{false};  ///< a call failed for want of the database; cleared by ping
  /// Calls that failed for want of the database: a connection idle since
  /// the last one is checked with an empty query before its next use (the
  /// server may have closed it in a restart without its socket saying so yet).
  std::atomic<std::uint64_t> outages_{0};

  std::mutex subscriber_mutex_;
  std::function<void(StoreEvent, const std::string&)> subscriber_;
  std::atomic<bool> stop_{false};
  std::thread listener_;
};

}  // namespace loopid::server
