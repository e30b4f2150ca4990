#include "server/jobs.hpp"

#include <algorithm>

#include "server/log.hpp"
#include "server/problem.hpp"
#include "server/sha256.hpp"
#include "server/util.hpp"

namespace loopid::server {

int arx_threads_for_pool(int busy_workers) { return busy_workers > 1 ? 1 : 0; }

namespace {

/// RFC 6901 escaping of one reference token.
std::string pointer_token(const std::string& key) {
  std::string out;
  for (char c : key) {
    if (c == '~') {
      out += "~0";
    } else if (c == '/') {
      out += "~1";
    } else {
      out += c;
    }
  }
  return out;
}

void extract_into(nlohmann::json& value, const std::string& pointer, std::size_t min_bytes,
                  std::vector<SpecPayload>* out) {
  if (value.is_string()) {
    auto& text = value.get_ref<std::string&>();
    if (text.size() > min_bytes) {
      out->push_back({pointer, std::move(text)});
      value = nullptr;
    }
  } else if (value.is_object()) {
    for (auto it = value.begin(); it != value.end(); ++it) {
      extract_into(it.value(), pointer + "/" + pointer_token(it.key()), min_bytes, out);
    }
  } else if (value.is_array()) {
    for (std::size_t i = 0; i < value.size(); ++i) {
      if (value[i].is_structured() || value[i].is_string()) {
        extract_into(value[i], pointer + "/" + std::to_string(i), min_bytes, out);
      }
    }
  }
}

std::size_t sample_bytes(const Dataset& data) {
  return static_cast<std::size_t>(data.u.size() + data.y.size() + data.r.size() + data.uf.size()) * sizeof(double);
}

std::size_t sample_bytes(const api::JobSpec& spec) {
  return sample_bytes(spec.data) + (spec.validation ? sample_bytes(*spec.validation) : 0);
}

}  // namespace

std::vector<SpecPayload> extract_payloads(nlohmann::json& spec, std::size_t min_bytes) {
  std::vector<SpecPayload> payloads;
  extract_into(spec, "", min_bytes, &payloads);
  return payloads;
}

void restore_payloads(nlohmann::json& spec, std::vector<SpecPayload>& payloads) {
  for (auto& payload : payloads) {
    nlohmann::json& slot = spec[nlohmann::json::json_pointer(payload.pointer)];
    if (!slot.is_null()) throw std::runtime_error("stored job spec has no place for its payload at " + payload.pointer);
    slot = std::move(payload.text);
  }
  payloads.clear();
}

std::string spec_digest(const std::string& json_text, const std::vector<SpecPayload>& payloads) {
  Sha256 hasher;
  hasher.update(json_text);
  for (const auto& payload : payloads) {
    // Pointer and length first, so no two splits hash alike.
    hasher.update("\n" + payload.pointer + "\n" + std::to_string(payload.text.size()) + "\n");
    hasher.update(payload.text);
  }
  const auto digest = hasher.finish();
  return to_hex(digest.data(), digest.size());
}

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
  // Jobs queued and ended by other processes sharing the store.
  store_.subscribe([this](StoreEvent event, const std::string& job_id) {
    if (event == StoreEvent::kJobEnded) {
      notify_job_ended(job_id);
      return;
    }
    if (event == StoreEvent::kCancelRequested) {
      std::lock_guard<std::mutex> lock(running_mutex_);
      if (auto it = running_.find(job_id); it != running_.end()) stop_running(*it->second, StopReason::kUserCancel);
      return;
    }
    {
      std::lock_guard<std::mutex> lock(work_mutex_);
      ++work_signals_;
    }
    work_cv_.notify_all();
  });
  rescue(store_.exclusive());
  for (int i = 0; i < options_.workers; ++i) threads_.emplace_back([this, i] { worker_loop(i); });
  keeper_ = std::thread([this] { keeper_loop(); });
}

AdmitResult JobService::submit(const NewJob& job, std::shared_ptr<api::JobSpec> parsed) {
  // Kept before the job is stored: a worker may claim it at once.
  bool kept = false;
  if (parsed) {
    const std::size_t bytes = sample_bytes(*parsed);
    std::lock_guard<std::mutex> lock(prepared_mutex_);
    if (prepared_total_ + bytes <= options_.prepared_bytes) {
      prepared_[job.id] = {std::move(parsed), bytes};
      prepared_total_ += bytes;
      kept = true;
    }
  }
  AdmitResult result = AdmitResult::kQueueFull;
  try {
    result = store_.create_job(job, options_.queue_size, options_.max_jobs_per_owner);
  } catch (...) {
    if (kept) take_prepared(job.id);
    throw;
  }
  if (result != AdmitResult::kCreated && kept) take_prepared(job.id);
  if (result == AdmitResult::kCreated) {
    {
      std::lock_guard<std::mutex> lock(work_mutex_);
      ++work_signals_;
    }
    work_cv_.notify_one();
  }
  return result;
}

std::shared_ptr<api::JobSpec> JobService::take_prepared(const std::string& job_id) {
  std::lock_guard<std::mutex> lock(prepared_mutex_);
  const auto it = prepared_.find(job_id);
  if (it == prepared_.end()) return nullptr;
  auto spec = std::move(it->second.first);
  prepared_total_ -= it->second.second;
  prepared_.erase(it);
  return spec;
}

std::optional<double> JobService::live_progress(const std::string& job_id) {
  std::lock_guard<std::mutex> lock(running_mutex_);
  const auto it = running_.find(job_id);
  if (it == running_.end()) return std::nullopt;
  return it->second->progress.load();
}

void JobService::notify_job_ended(const std::string& job_id) {
  {
    std::lock_guard<std::mutex> lock(events_mutex_);
    if (job_id.empty()) {
      ++ended_all_;
    } else if (auto it = watched_.find(job_id); it != watched_.end()) {
      ++it->second.ended;
    } else {
      return;  // nobody waits for it
    }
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
    take_prepared(job_id);
    notify_job_ended(job_id);
  }
  return state;
}

std::optional<JobRecord> JobService::wait(const std::string& job_id, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  // Registered before the first read, so an end signalled after it is seen.
  {
    std::lock_guard<std::mutex> lock(events_mutex_);
    ++watched_[job_id].waiters;
  }
  struct Unwatch {
    JobService* self;
    const std::string& id;
    ~Unwatch() {
      std::lock_guard<std::mutex> lock(self->events_mutex_);
      auto it = self->watched_.find(id);
      if (it != self->watched_.end() && --it->second.waiters == 0) self->watched_.erase(it);
    }
  } unwatch{this, job_id};
  for (;;) {
    std::uint64_t seen, seen_all;
    {
      std::lock_guard<std::mutex> lock(events_mutex_);
      seen = watched_[job_id].ended;
      seen_all = ended_all_;
    }
    auto job = store_.get_job(job_id);
    const auto now = std::chrono::steady_clock::now();
    if (!job || is_terminal(job->state) || now >= deadline || waits_released_) return job;
    // Re-read at least every 5 s: another node sharing the store may end the
    // job without a signal reaching this one.
    const auto until = std::min(deadline, now + std::chrono::seconds(5));
    std::unique_lock<std::mutex> lock(events_mutex_);
    events_cv_.wait_until(lock, until, [&] {
      return watched_[job_id].ended != seen || ended_all_ != seen_all || waits_released_.load();
    });
  }
}

void JobService::worker_loop(int index) {
  store_.prioritise_current_thread();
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
    LapTimer claim_timer;
    try {
      // Not under running_mutex_: the claim may wait for the store, and the
      // keeper's heartbeats must not wait behind it.
      job = store_.claim_next(lease, now_ms());
    } catch (const std::exception& e) {
      log::error("claiming a job failed", {{"error", e.what()}, {"worker", worker}});
    }
    {
      // Registered under the lock drain() waits on; a job claimed as a drain
      // began goes back to the queue at once.
      std::lock_guard<std::mutex> lock(running_mutex_);
      if (stopping_) {
        if (job) {
          try {
            store_.release_job(job->id, lease.token);
          } catch (const std::exception& e) {
            log::warn("re-queuing a job claimed while draining failed: its lease will expire",
                      {{"job_id", job->id}, {"error", e.what()}});
          }
        }
        break;
      }
      if (job) {
        running = std::make_shared<Running>();
        running->job_id = job->id;
        running->lease_token = lease.token;
        running->request_id = job->request_id;
        running->claim_ms = claim_timer.lap();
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

bool JobService::retry_unavailable(const std::function<bool()>& store_call) {
  // The end of a job the worker computed is worth keeping through a short
  // outage (a database restart): retried for up to half the lease, after
  // which the lease may have moved on and the rescuer re-runs the job.
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(std::max(1, options_.lease_s / 2));
  int wait_ms = 100;
  for (;;) {
    try {
      return store_call();
    } catch (const StoreUnavailable& e) {
      if (std::chrono::steady_clock::now() + std::chrono::milliseconds(wait_ms) > give_up || hard_stop_) throw;
      log::warn("store unavailable: retrying", {{"error", e.what()}, {"retry_in_ms", wait_ms}});
      std::this_thread::sleep_for(std::chrono::milliseconds(wait_ms));
      wait_ms = std::min(wait_ms * 2, 2000);
    }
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
  LapTimer timer;
  nlohmann::json phases = {{"claim", running->claim_ms}};
  // The end's store calls run inside the handlers below, where a throw
  // would escape the worker: a failure is logged, and the job's lease then
  // expires and the rescuer re-queues it.
  auto fail = [&](JobState state, const nlohmann::json& problem) {
    try {
      if (!retry_unavailable([&] { return store_.fail_job(job.id, lease_token, state, problem.dump(), now_ms()); }))
        log::warn("job lease lost before its end was stored", ids);
    } catch (const std::exception& e) {
      auto fields = ids;
      fields["error"] = e.what();
      log::error("storing the job's end failed: its lease will expire", fields);
    }
  };
  auto release = [&] {
    try {
      retry_unavailable([&] { return store_.release_job(job.id, lease_token); });
    } catch (const std::exception& e) {
      auto fields = ids;
      fields["error"] = e.what();
      log::warn("re-queuing the job failed: its lease will expire", fields);
    }
  };
  try {
    std::shared_ptr<api::JobSpec> prepared = take_prepared(job.id);
    if (!prepared) {
      // Not handed over (re-queued, restarted, or over the memory bound): the stored spec.
      const auto spec_text = store_.get_spec(job.id);
      if (!spec_text) throw std::runtime_error("job spec missing from the store");
      auto spec_json = nlohmann::json::parse(*spec_text);
      auto payloads = store_.get_spec_payloads(job.id);
      restore_payloads(spec_json, payloads);
      prepared = std::make_shared<api::JobSpec>(
          api::parse_job_spec(spec_json, make_dataset_resolver(store_, job.owner, job.owner.empty())));
      phases["reparsed"] = true;
    }
    api::JobSpec& spec = *prepared;
    phases["load"] = timer.lap();
    // With other workers running jobs too, the cores are already in use: the
    // job's ARX Gram accumulation, validation passes and refinement cost
    // passes stay on this worker's thread (the results do not depend on the
    // thread count).
    spec.options.arx.threads = arx_threads_for_pool(busy_.load());
    spec.options.validation.threads = spec.options.arx.threads;
    spec.options.pem.threads = spec.options.arx.threads;
    // Progress stays in memory; the keeper stores it (off the job's thread).
    const api::Progress progress = [&](double value) {
      value = std::clamp(value, 0.0, 1.0);
      if (value > running->progress.load()) running->progress.store(value);
    };
    // The worker owns the prepared spec: its datasets move into the job (the
    // identification part of a holdout split keeps the upload's storage).
    const nlohmann::json result = api::run_job(std::move(spec), &running->token, progress);
    phases["run"] = timer.lap();
    const std::string result_text = result.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
    phases["serialize"] = timer.lap();
    const bool finished =
        retry_unavailable([&] { return store_.finish_job(job.id, lease_token, result_text, now_ms()); });
    phases["store"] = timer.lap();
    if (finished) {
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
      release();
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
  } catch (const StoreUnavailable& e) {
    // The store could not serve the job's spec, dataset or end (an outage
    // longer than the retries): not the job's fault. It goes back to the
    // queue, or, when the store cannot take even that, the rescuer re-queues
    // it once its lease expires.
    outcome = "requeued";
    auto fields = ids;
    fields["error"] = e.what();
    log::warn("store unavailable during the job: re-queued", fields);
    release();
  } catch (const std::exception& e) {
    outcome = "error";
    auto fields = ids;
    fields["error"] = e.what();
    log::error("job failed with an internal error", fields);
    fail(JobState::kFailed, make_problem(500, "internal", "Internal error",
                                         "the job failed with an internal error; quote request id " + job.request_id));
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  metrics_.observe_job_duration(seconds, outcome);
  {
    auto fields = ids;
    fields["outcome"] = outcome;
    fields["duration_ms"] = seconds * 1000.0;
    fields["phases_ms"] = phases;
    log::info("job ended", fields);
  }
  {
    std::lock_guard<std::mutex> lock(running_mutex_);
    running_.erase(job.id);
    --busy_;
  }
  running_cv_.notify_all();
  notify_job_ended(job.id);
}

void JobService::keeper_loop() {
  store_.prioritise_current_thread();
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
    store_progress(snapshot);
    try {
      if (now >= next_heartbeat) {
        next_heartbeat = now + heartbeat_every;
        for (const auto& running : snapshot) {
          bool cancel_requested = false;
          bool ours = true;
          try {
            ours = store_.heartbeat(running->job_id, running->lease_token, now_ms() + options_.lease_s * 1000L,
                                    &cancel_requested);
          } catch (const std::exception& e) {
            // One failed renewal (a stale connection after a database
            // restart, an outage) must not skip the other jobs' renewals.
            log::warn("lease renewal failed", {{"job_id", running->job_id}, {"error", e.what()}});
            continue;
          }
          if (!ours) {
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

void JobService::store_progress(const std::vector<std::shared_ptr<Running>>& snapshot) {
  for (const auto& running : snapshot) {
    const double value = running->progress.load();
    if (value < running->stored_progress + 0.01 && !(value >= 1.0 && running->stored_progress < 1.0)) continue;
    try {
      store_.set_progress(running->job_id, running->lease_token, value);
      running->stored_progress = value;
    } catch (const std::exception& e) {
      log::warn("storing job progress failed",
                {{"job_id", running->job_id}, {"request_id", running->request_id}, {"error", e.what()}});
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
  store_.subscribe(nullptr);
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
