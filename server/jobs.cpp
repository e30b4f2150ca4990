#include "server/jobs.hpp"

#include <algorithm>

#include "server/log.hpp"
#include "server/problem.hpp"
#include "server/util.hpp"

namespace loopid::server {

int arx_threads_for_pool(int busy_workers) { return busy_workers > 1 ? 1 : 0; }

api::DatasetResolver make_dataset_resolver(JobStore& store, const std::string& owner, bool all_owners) {
  return [&store, owner, all_owners](const std::string& id) -> std::pair<std::string, std::string> {
    auto dataset = store.get_dataset(id);
    if (!dataset || (!all_owners && dataset->owner != owner)) {
      throw api::InputError("Unknown dataset",
                            {{"dataset.id", -1, -1, "no dataset with id '" + id + "' (upload it with POST /v1/datasets)"}},
                            422);
    }
    return {dataset->body, dataset->content_type};
  };
}

JobService::JobService(JobStore& store, Metrics& metrics, JobServiceOptions options)
    : store_(store), metrics_(metrics), options_(std::move(options)) {
  if (options_.workers < 1) options_.workers = 1;
}

JobService::~JobService() {
  if (!threads_.empty() || keeper_.joinable()) static_cast<void>(stop());
}

void JobService::rescue(bool all_running) {
  const auto ids = store_.requeue_abandoned(now_ms(), all_running);
  if (ids.empty()) return;
  metrics_.add_rescued(ids.size());
  for (const auto& id : ids) {
    const auto job = store_.get_job(id);
    log::warn("job re-queued: its worker is gone",
              {{"job_id", id},
               {"request_id", job ? job->request_id : ""},
               {"attempt", job ? job->attempt : 0},
               {"reason", all_running ? "restart" : "lease_expired"}});
  }
  {
    std::lock_guard<std::mutex> lock(work_mutex_);
    ++work_signals_;
  }
  work_cv_.notify_all();
}

void JobService::start() {
  rescue(store_.exclusive());
  for (int i = 0; i < options_.workers; ++i) threads_.emplace_back([this, i] { worker_loop(i); });
  keeper_ = std::thread([this] { keeper_loop(); });
}

AdmitResult JobService::submit(const NewJob& job) {
  const AdmitResult result = store_.create_job(job, options_.queue_size, options_.max_jobs_per_owner);
  if (result == AdmitResult::kCreated) {
    {
      std::lock_guard<std::mutex> lock(work_mutex_);
      ++work_signals_;
    }
    work_cv_.notify_one();
  }
  return result;
}

void JobService::notify_job_ended() {
  {
    std::lock_guard<std::mutex> lock(events_mutex_);
    ++ended_jobs_;
  }
  events_cv_.notify_all();
}

void JobService::stop_running(Running& running, StopReason reason) {
  int expected = 0;
  running.reason.compare_exchange_strong(expected, static_cast<int>(reason));
  running.token.cancel();
}

std::optional<JobState> JobService::cancel(const std::string& job_id, const std::string& request_id) {
  const auto problem = make_problem(409, "cancelled", "Job cancelled",
                                    "cancelled by a DELETE request" + (request_id.empty() ? "" : " (request " + request_id + ")"));
  const auto state = store_.request_cancel(job_id, problem.dump(), now_ms());
  if (state == JobState::kRunning) {
    std::lock_guard<std::mutex> lock(running_mutex_);
    if (auto it = running_.find(job_id); it != running_.end()) stop_running(*it->second, StopReason::kUserCancel);
  } else if (state == JobState::kCancelled) {
    notify_job_ended();
  }
  return state;
}

std::optional<JobRecord> JobService::wait(const std::string& job_id, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    std::uint64_t seen;
    {
      std::lock_guard<std::mutex> lock(events_mutex_);
      seen = ended_jobs_;
    }
    auto job = store_.get_job(job_id);
    const auto now = std::chrono::steady_clock::now();
    if (!job || is_terminal(job->state) || now >= deadline || waits_released_) return job;
    // Re-read at least every 5 s: another node sharing the store may end the job.
    const auto until = std::min(deadline, now + std::chrono::seconds(5));
    std::unique_lock<std::mutex> lock(events_mutex_);
    events_cv_.wait_until(lock, until, [&] { return ended_jobs_ != seen || waits_released_.load(); });
  }
}

void JobService::worker_loop(int index) {
  const std::string worker = options_.node_id + "/w" + std::to_string(index);
  while (!stopping_) {
    std::uint64_t seen;
    {
      std::lock_guard<std::mutex> lock(work_mutex_);
      seen = work_signals_;
    }
    std::optional<JobRecord> job;
    std::shared_ptr<Running> running;
    Lease lease{worker, random_hex(16), now_ms() + options_.lease_s * 1000L};
    {
      // Claim and register under the lock drain() waits on, so a drain never
      // misses a job claimed at the moment it began.
      std::lock_guard<std::mutex> lock(running_mutex_);
      if (stopping_) break;
      try {
        job = store_.claim_next(lease, now_ms());
      } catch (const std::exception& e) {
        log::error("claiming a job failed", {{"error", e.what()}, {"worker", worker}});
      }
      if (job) {
        running = std::make_shared<Running>();
        running->job_id = job->id;
        running->lease_token = lease.token;
        running->request_id = job->request_id;
        running->deadline =
            std::chrono::steady_clock::now() +
            std::chrono::milliseconds(static_cast<std::int64_t>(std::max(0.0, job->timeout_s) * 1000.0));
        running_[job->id] = running;
        ++busy_;
      }
    }
    if (!job) {
      // Sleep until a submission signals; wake now and then for jobs another
      // node re-queued or the reaper freed.
      std::unique_lock<std::mutex> lock(work_mutex_);
      work_cv_.wait_for(lock, std::chrono::seconds(2), [&] { return work_signals_ != seen || stopping_.load(); });
      continue;
    }
    run_one(*job, running);
  }
}

void JobService::run_one(const JobRecord& job, const std::shared_ptr<Running>& running) {
  const std::string& lease_token = running->lease_token;
  const nlohmann::json ids = {{"job_id", job.id}, {"request_id", job.request_id}};
  const auto started = std::chrono::steady_clock::now();
  if (job.started_at) metrics_.observe_queue_wait(std::max<std::int64_t>(0, *job.started_at - job.created_at) / 1000.0);
  {
    auto fields = ids;
    fields["attempt"] = job.attempt;
    fields["owner"] = job.owner;
    log::info("job started", fields);
  }

  std::string outcome;
  auto fail = [&](JobState state, const nlohmann::json& problem) {
    if (!store_.fail_job(job.id, lease_token, state, problem.dump(), now_ms())) {
      log::warn("job lease lost before its end was stored", ids);
    }
  };
  try {
    const auto spec_text = store_.get_spec(job.id);
    if (!spec_text) throw std::runtime_error("job spec missing from the store");
    const auto spec_json = nlohmann::json::parse(*spec_text);
    api::JobSpec spec = api::parse_job_spec(spec_json, make_dataset_resolver(store_, job.owner, job.owner.empty()));
    // With other workers running jobs too, the cores are already in use: the
    // job's ARX Gram accumulation stays on this worker's thread (the result
    // does not depend on the thread count).
    spec.options.arx.threads = arx_threads_for_pool(busy_.load());
    double last_progress = 0;
    auto last_write = std::chrono::steady_clock::now();
    const api::Progress progress = [&](double value) {
      value = std::clamp(value, 0.0, 1.0);
      const auto now = std::chrono::steady_clock::now();
      if (value - last_progress < 0.01 && now - last_write < std::chrono::milliseconds(500)) return;
      if (value <= last_progress) return;
      last_progress = value;
      last_write = now;
      try {
        store_.set_progress(job.id, lease_token, value);
      } catch (const std::exception& e) {
        auto fields = ids;
        fields["error"] = e.what();
        log::warn("storing job progress failed", fields);
      }
    };
    const nlohmann::json result = api::run_job(spec, &running->token, progress);
    if (store_.finish_job(job.id, lease_token, result.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace),
                          now_ms())) {
      outcome = "succeeded";
    } else {
      outcome = "lease_lost";
      log::warn("job lease lost: result discarded (another attempt owns the job)", ids);
    }
  } catch (const loopid::Cancelled&) {
    const auto reason = static_cast<StopReason>(running->reason.load());
    if (reason == StopReason::kTimeout) {
      outcome = "timeout";
      fail(JobState::kFailed, make_problem(504, "timeout", "Job timed out",
                                           "the job ran longer than its timeout_s of " + std::to_string(job.timeout_s) + " s"));
    } else if (reason == StopReason::kShutdown) {
      outcome = "requeued";
      store_.release_job(job.id, lease_token);
    } else if (reason == StopReason::kLeaseLost) {
      outcome = "lease_lost";
    } else {
      outcome = "cancelled";
      fail(JobState::kCancelled, make_problem(409, "cancelled", "Job cancelled", "cancelled by a DELETE request"));
    }
  } catch (const api::InputError& e) {
    outcome = "failed";
    fail(JobState::kFailed, problem_from_input_error(e));
  } catch (const api::IdentificationFailed& e) {
    outcome = "failed";
    auto problem = make_problem(422, "identification-failed", "Identification failed", e.what());
    problem["core_status"] = e.status();
    fail(JobState::kFailed, problem);
  } catch (const std::invalid_argument& e) {
    outcome = "failed";
    fail(JobState::kFailed, make_problem(400, "invalid-input", "Invalid input", e.what()));
  } catch (const std::exception& e) {
    outcome = "error";
    auto fields = ids;
    fields["error"] = e.what();
    log::error("job failed with an internal error", fields);
    try {
      fail(JobState::kFailed, make_problem(500, "internal", "Internal error",
                                           "the job failed with an internal error; quote request id " + job.request_id));
    } catch (const std::exception& store_error) {
      log::error("storing the job failure failed", {{"job_id", job.id}, {"error", store_error.what()}});
    }
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  metrics_.observe_job_duration(seconds, outcome);
  {
    auto fields = ids;
    fields["outcome"] = outcome;
    fields["duration_ms"] = seconds * 1000.0;
    log::info("job ended", fields);
  }
  {
    std::lock_guard<std::mutex> lock(running_mutex_);
    running_.erase(job.id);
    --busy_;
  }
  running_cv_.notify_all();
  notify_job_ended();
}

void JobService::keeper_loop() {
  using clock = std::chrono::steady_clock;
  const auto heartbeat_every = std::chrono::milliseconds(options_.lease_s * 1000L / 3);
  auto next_heartbeat = clock::now() + heartbeat_every;
  auto next_reap = clock::now() + std::chrono::seconds(5);
  for (;;) {
    std::vector<std::shared_ptr<Running>> snapshot;
    {
      std::unique_lock<std::mutex> lock(running_mutex_);
      running_cv_.wait_for(lock, std::chrono::milliseconds(200), [&] { return hard_stop_.load(); });
      if (hard_stop_) return;
      for (const auto& [id, running] : running_) snapshot.push_back(running);
    }
    const auto now = clock::now();
    for (const auto& running : snapshot) {
      if (now > running->deadline && running->reason.load() == 0) {
        log::warn("job timed out: cancelling", {{"job_id", running->job_id}, {"request_id", running->request_id}});
        stop_running(*running, StopReason::kTimeout);
      }
    }
    try {
      if (now >= next_heartbeat) {
        next_heartbeat = now + heartbeat_every;
        for (const auto& running : snapshot) {
          bool cancel_requested = false;
          if (!store_.heartbeat(running->job_id, running->lease_token, now_ms() + options_.lease_s * 1000L,
                                &cancel_requested)) {
            if (running->reason.load() == 0) {
              log::warn("job lease lost: stopping", {{"job_id", running->job_id}, {"request_id", running->request_id}});
            }
            stop_running(*running, StopReason::kLeaseLost);
          } else if (cancel_requested) {
            stop_running(*running, StopReason::kUserCancel);
          }
        }
      }
      if (now >= next_reap) {
        next_reap = now + std::chrono::seconds(5);
        rescue(false);
      }
    } catch (const std::exception& e) {
      log::error("lease keeper: store error", {{"error", e.what()}});
    }
  }
}

void JobService::drain() {
  if (stopping_.exchange(true)) {
    // Already draining (a second signal): wait for the first drain to end.
    std::unique_lock<std::mutex> lock(events_mutex_);
    events_cv_.wait(lock, [&] { return waits_released_.load(); });
    return;
  }
  work_cv_.notify_all();
  {
    std::unique_lock<std::mutex> lock(running_mutex_);
    if (!running_.empty()) {
      log::info("draining: waiting for running jobs", {{"running", running_.size()}, {"timeout_s", options_.drain_timeout_s}});
    }
    running_cv_.wait_for(lock, std::chrono::seconds(options_.drain_timeout_s), [&] { return running_.empty(); });
    for (auto& [id, running] : running_) {
      log::warn("drain timeout: re-queuing running job", {{"job_id", id}, {"request_id", running->request_id}});
      stop_running(*running, StopReason::kShutdown);
    }
    running_cv_.wait_for(lock, std::chrono::seconds(10), [&] { return running_.empty(); });
    // Jobs whose code ignores cancellation are given back to the queue from
    // here; their lease token no longer matches, so a late result is dropped.
    for (auto& [id, running] : running_) {
      log::error("job does not stop: re-queued, worker abandoned", {{"job_id", id}, {"request_id", running->request_id}});
      try {
        store_.release_job(id, running->lease_token);
      } catch (const std::exception&) {
      }
    }
  }
  {
    std::lock_guard<std::mutex> lock(events_mutex_);
    waits_released_ = true;
  }
  events_cv_.notify_all();
}

bool JobService::stop() {
  drain();
  hard_stop_ = true;
  running_cv_.notify_all();
  if (keeper_.joinable()) keeper_.join();
  const bool clean = busy_.load() == 0;
  for (auto& t : threads_) {
    if (clean) {
      t.join();
    } else {
      t.detach();
    }
  }
  threads_.clear();
  return clean;
}

}  // namespace loopid::server
