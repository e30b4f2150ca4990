#pragma once
/// \file jobs.hpp
/// The job service: admission into the store, a worker pool that claims jobs
/// from the store and runs them with api::run_job, leases kept alive by a
/// keeper thread (heartbeat, timeouts, cancellation seen by other nodes,
/// reaper), and waiting for a job to end without polling.
///
/// Identification never runs on an HTTP connection thread.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "api/job.hpp"
#include "core/model/status.hpp"
#include "server/metrics.hpp"
#include "server/store.hpp"

namespace loopid::server {

struct JobServiceOptions {
  int workers = 2;
  int queue_size = 64;          ///< queued jobs before 503
  int max_jobs_per_owner = 66;  ///< queued + running per owner before 429
  int lease_s = 30;
  int drain_timeout_s = 20;
  std::string node_id;          ///< lease owner name of this process
  /// Parsed specs handed from the submission to the worker in memory (the
  /// worker parses the stored spec again only beyond this, after a restart
  /// or a re-queue) [bytes of signal samples].
  std::size_t prepared_bytes = std::size_t{256} << 20;
};

/// Moves every string of `spec` longer than `min_bytes` (uploaded CSV
/// bodies) out of it, leaving null in its place; document order.
std::vector<SpecPayload> extract_payloads(nlohmann::json& spec, std::size_t min_bytes = 4096);
/// Moves the payloads back to where extract_payloads took them from.
void restore_payloads(nlohmann::json& spec, std::vector<SpecPayload>& payloads);
/// SHA-256 (hex) of a spec split into its JSON text and payloads: the
/// request hash of idempotent submissions.
std::string spec_digest(const std::string& json_text, const std::vector<SpecPayload>& payloads);

/// ArxOptions::threads for a job that starts while `busy_workers` workers
/// (this one included) run jobs: 1 (the worker's own thread) when others are
/// busy too, else 0 (automatic: all hardware threads).
int arx_threads_for_pool(int busy_workers);

/// Builds the dataset resolver for `{"dataset": {"id": ...}}` of one owner.
api::DatasetResolver make_dataset_resolver(JobStore& store, const std::string& owner, bool all_owners);

class JobService {
 public:
  JobService(JobStore& store, Metrics& metrics, JobServiceOptions options);
  ~JobService();
  JobService(const JobService&) = delete;
  JobService& operator=(const JobService&) = delete;

  /// Re-queues jobs abandoned by a dead process (all `running` jobs when the
  /// store is exclusive), then starts workers and the keeper.
  void start();
  /// Stops claiming (submissions are refused from now on), lets running
  /// jobs finish for up to drain_timeout_s, then cancels and re-queues the
  /// rest, and finally releases every long-poll waiter. HTTP keeps serving
  /// status requests meanwhile. Idempotent.
  void drain();
  /// drain(), then stops the keeper and joins the workers. Returns false
  /// when a job ignored cancellation (its worker is abandoned; the caller
  /// should exit without running destructors).
  bool stop();
  bool draining() const { return stopping_.load(); }

  /// Stores the job (admission limits apply). `parsed`, the spec the
  /// submission parsed, is handed to the worker that claims the job, which
  /// then need not read and parse the stored spec again.
  AdmitResult submit(const NewJob& job, std::shared_ptr<api::JobSpec> parsed = nullptr);
  /// Cancels: queued → cancelled now; running → its CancelToken fires.
  std::optional<JobState> cancel(const std::string& job_id, const std::string& request_id);
  /// Blocks until the job is in a terminal state, `timeout` passed or the
  /// service shuts down; returns the job as it is then.
  std::optional<JobRecord> wait(const std::string& job_id, std::chrono::milliseconds timeout);

  int workers() const { return options_.workers; }
  int busy_workers() const { return busy_.load(); }
  /// Progress of a job running on this node, as the job last reported it
  /// (the store has it within a keeper period); nullopt when not running here.
  std::optional<double> live_progress(const std::string& job_id);
  const JobServiceOptions& options() const { return options_; }

 private:
  enum class StopReason : int { kNone = 0, kUserCancel, kTimeout, kLeaseLost, kShutdown };
  struct Running {
    std::string job_id;
    std::string lease_token;
    std::string request_id;
    CancelToken token;
    std::atomic<int> reason{0};
    std::chrono::steady_clock::time_point deadline;
    double claim_ms = 0;  ///< claiming it from the store took this long
    std::atomic<double> progress{0.0};  ///< as reported by the job
    double stored_progress = 0.0;        ///< as last written by the keeper
  };

  void worker_loop(int index);
  void keeper_loop();
  void run_one(const JobRecord& job, const std::shared_ptr<Running>& running);
  void stop_running(Running& running, StopReason reason);
  /// Wakes the waiters of `job_id` (every waiter when empty: an end may
  /// have been missed, e.g. while the store's listener reconnected).
  void notify_job_ended(const std::string& job_id);
  /// `store_call()`, retried while the store is unavailable (StoreUnavailable) for up to lease_s / 2.
  bool retry_unavailable(const std::function<bool()>& store_call);
  void rescue(bool all_running);
  std::shared_ptr<api::JobSpec> take_prepared(const std::string& job_id);
  void store_progress(const std::vector<std::shared_ptr<Running>>& snapshot);

  JobStore& store_;
  Metrics& metrics_;
  JobServiceOptions options_;

  std::atomic<bool> stopping_{false};
  std::atomic<bool> hard_stop_{false};
  std::atomic<bool> waits_released_{false};
  std::atomic<int> busy_{0};

  std::mutex work_mutex_;
  std::condition_variable work_cv_;
  std::uint64_t work_signals_ = 0;

  std::mutex events_mutex_;
  std::condition_variable events_cv_;
  /// Per watched job: its waiters and how often it was signalled ended;
  /// `ended_all_` counts the signals for every job.
  struct Watch {
    int waiters = 0;
    std::uint64_t ended = 0;
  };
  std::map<std::string, Watch> watched_;
  std::uint64_t ended_all_ = 0;

  std::mutex running_mutex_;
  std::condition_variable running_cv_;
  std::map<std::string, std::shared_ptr<Running>> running_;

  std::mutex prepared_mutex_;
  std::map<std::string, std::pair<std::shared_ptr<api::JobSpec>, std::size_t>> prepared_;
  std::size_t prepared_total_ = 0;

  std::vector<std::thread> threads_;
  std::thread keeper_;
};

}  // namespace loopid::server
