#pragma once
/// \file store.hpp
/// Durable job and dataset storage behind an interface, so the embedded
/// SQLite store and a PostgreSQL store for several replicas are
/// interchangeable.
///
/// Job life cycle: queued → running → succeeded | failed | cancelled, and
/// running → queued again when a lease expires (worker died) or a draining
/// node gives the job back. A worker owns a running job through a lease
/// (owner, random token, expiry); every state change of a running job names
/// the token, so a job whose lease moved on can never be finished twice.
/// Times are milliseconds since the Unix epoch (UTC).

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace loopid::server {

enum class JobState { kQueued, kRunning, kSucceeded, kFailed, kCancelled };
const char* to_string(JobState state);
std::optional<JobState> job_state_from_string(const std::string& text);
inline bool is_terminal(JobState s) { return s == JobState::kSucceeded || s == JobState::kFailed || s == JobState::kCancelled; }

struct JobRecord {
  std::int64_t seq = 0;         ///< insertion order (newest first listing, page tokens)
  std::string id;               ///< "job_" + 32 hex
  std::string owner;            ///< API key name ("" without auth)
  JobState state = JobState::kQueued;
  std::string request_id;       ///< X-Request-Id of the submission
  std::string idempotency_key;  ///< "" when none
  std::string body_sha256;      ///< hash of the submitted request (idempotency)
  std::int64_t created_at = 0;
  std::optional<std::int64_t> started_at, finished_at;
  double progress = 0.0;
  int attempt = 1;              ///< the current (or last) run attempt, starting at 1
  double timeout_s = 600;
  bool cancel_requested = false;
  std::string error;            ///< problem document JSON of a failed/cancelled job, "" otherwise
  std::string lease_owner, lease_token;
  std::optional<std::int64_t> lease_expires_at;
};

/// A long string of a job spec (an uploaded CSV body), kept apart from the
/// spec's JSON text as raw bytes, so it is never JSON-escaped on submission
/// nor parsed as JSON when the job runs. `pointer` (RFC 6901) says where it
/// goes in the spec; the JSON text holds null there.
struct SpecPayload {
  std::string pointer;
  std::string text;
};

struct NewJob {
  std::string id, owner, spec, request_id, idempotency_key, body_sha256;
  std::vector<SpecPayload> payloads;  ///< the spec's long strings (see SpecPayload)
  double timeout_s = 600;
  std::int64_t created_at = 0;
};

struct Lease {
  std::string owner;
  std::string token;
  std::int64_t expires_at = 0;
};

struct ListQuery {
  std::string owner;
  bool all_owners = false;               ///< no auth: every job is visible
  std::optional<JobState> state;
  int page_size = 50;
  std::optional<std::int64_t> before_seq;  ///< from the page token
};

struct ListPage {
  std::vector<JobRecord> jobs;
  std::optional<std::int64_t> next_before_seq;
};

struct DatasetRecord {
  std::string id, owner, sha256, content_type, body;
  std::string meta;  ///< JSON: samples, dt, columns, ...
  std::int64_t created_at = 0;
};

/// How a store commits (see SqliteStore for what each choice guarantees).
struct StoreOptions {
  /// Acceptance and end of a job are on disk before they are answered
  /// (an fsync per commit); false: durable within sync_interval_ms.
  bool full_sync = false;
  int sync_interval_ms = 200;  ///< background sync period [ms] (SQLite)
  int pool_size = 6;           ///< connections of a PostgreSQL store (the listener's not counted)
};

/// What other processes sharing a store did (JobStore::subscribe).
enum class StoreEvent { kJobQueued, kJobEnded, kCancelRequested };

/// Outcome of submitting under admission limits.
enum class AdmitResult { kCreated, kQueueFull, kOwnerLimit, kDuplicateKey };

/// The store cannot serve right now (disk full, I/O error, database busy
/// or read-only): the request is answered 503 `store-unavailable` with
/// Retry-After, nothing of it is kept, and /readyz answers 503 until a write
/// succeeds again. Other store exceptions are internal errors (500).
struct StoreUnavailable : std::runtime_error {
  using std::runtime_error::runtime_error;
};

class JobStore {
 public:
  virtual ~JobStore() = default;

  /// True when the store is used by this process alone (embedded SQLite):
  /// then every job left `running` at startup belongs to a dead process.
  virtual bool exclusive() const = 0;
  /// Check for /readyz: the store answers, and after a failed write
  /// (StoreUnavailable) it can write again (a probe write).
  virtual bool ping() = 0;
  /// `on_event` (empty: none) is called from a store thread whenever any
  /// process sharing the store queued a job, ended one (with its id; an
  /// empty id: some job may have ended unseen) or asked a running one to be
  /// cancelled, so idle workers, waiters and the job's worker act without
  /// polling. A store used by one process alone has nothing to
  /// report (the default); the JobService signals its own.
  /// Calls from the current thread (a worker or the lease keeper) may use
  /// the connections a pooled store holds back from the other threads, so
  /// that a flood of uploads cannot delay claims and lease renewals until
  /// leases expire. No-op by default.
  virtual void prioritise_current_thread() {}
  virtual void subscribe(std::function<void(StoreEvent, const std::string& job_id)> on_event) {
    static_cast<void>(on_event);
  }

  /// Inserts a queued job unless the number of queued jobs is already
  /// `max_queued` or the owner already has `max_owner_active` queued+running
  /// jobs, or the owner already used the idempotency key; atomically.
  virtual AdmitResult create_job(const NewJob& job, int max_queued, int max_owner_active) = 0;
  virtual std::optional<JobRecord> get_job(const std::string& id) = 0;
  /// The submitted spec JSON (kept apart from the job row: it holds the data),
  /// and the long strings taken out of it (empty for specs without any).
  virtual std::optional<std::string> get_spec(const std::string& id) = 0;
  virtual std::vector<SpecPayload> get_spec_payloads(const std::string& id) = 0;
  virtual std::optional<JobRecord> find_by_idempotency_key(const std::string& owner, const std::string& key) = 0;
  virtual ListPage list_jobs(const ListQuery& query) = 0;
  virtual std::map<JobState, std::int64_t> count_by_state() = 0;

  /// Takes the oldest queued job (FIFO) and marks it running under `lease`;
  /// nullopt when none is queued.
  virtual std::optional<JobRecord> claim_next(const Lease& lease, std::int64_t now) = 0;
  /// Extends the lease; false when the lease is no longer ours (then stop).
  /// `cancel_requested` reports a DELETE seen by another node.
  virtual bool heartbeat(const std::string& job_id, const std::string& lease_token, std::int64_t new_expiry,
                         bool* cancel_requested) = 0;
  virtual void set_progress(const std::string& job_id, const std::string& lease_token, double progress) = 0;
  /// Stores the result (once per job id) and ends the job `succeeded`.
  /// False (nothing changed) when the lease is not ours any more.
  virtual bool finish_job(const std::string& job_id, const std::string& lease_token, const std::string& result,
                          std::int64_t now) = 0;
  /// Ends a running job `failed` or `cancelled` with a problem document.
  virtual bool fail_job(const std::string& job_id, const std::string& lease_token, JobState final_state,
                        const std::string& problem, std::int64_t now) = 0;
  /// Gives a running job back to the queue (attempt + 1), e.g. when draining.
  virtual bool release_job(const std::string& job_id, const std::string& lease_token) = 0;
  /// Cancel: a queued job ends `cancelled` at once (returns kCancelled);
  /// a running job gets `cancel_requested` (returns kRunning); a finished job
  /// is left as it is (returns its state). nullopt when unknown.
  virtual std::optional<JobState> request_cancel(const std::string& job_id, const std::string& problem,
                                                 std::int64_t now) = 0;
  virtual std::optional<std::string> get_result(const std::string& job_id) = 0;

  /// Re-queues running jobs whose lease expired before `now` (all running
  /// jobs when `all_running`), with attempt + 1. Returns the re-queued ids.
  virtual std::vector<std::string> requeue_abandoned(std::int64_t now, bool all_running) = 0;

  /// Content-addressed datasets: one row per (owner, sha256).
  /// Returns the stored record (the existing one when already present).
  virtual DatasetRecord put_dataset(const DatasetRecord& dataset, bool* created) = 0;
  virtual std::optional<DatasetRecord> get_dataset(const std::string& id) = 0;
};

}  // namespace loopid::server
