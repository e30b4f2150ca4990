#pragma once
/// \file metrics.hpp
/// Process metrics in the Prometheus text exposition format (version 0.0.4).

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <string>
#include <tuple>
#include <vector>

namespace loopid::server {

/// A cumulative histogram with fixed upper bounds (seconds).
class Histogram {
 public:
  explicit Histogram(std::vector<double> bounds);
  void observe(double value);
  /// Appends the _bucket/_sum/_count lines; `labels` is `key="v",` or "".
  void render(std::string& out, const std::string& name, const std::string& labels) const;

 private:
  std::vector<double> bounds_;
  std::vector<std::uint64_t> counts_;  // per bucket, not cumulative
  double sum_ = 0;
  std::uint64_t count_ = 0;
};

class Metrics {
 public:
  Metrics();
  void observe_request(const std::string& route, const std::string& method, int status, double seconds);
  void observe_job_duration(double seconds, const std::string& outcome);
  void observe_queue_wait(double seconds);
  void add_rescued(std::uint64_t n) { rescued_ += n; }
  std::uint64_t rescued() const { return rescued_; }

  /// The whole exposition; `job_counts` gives loopid_jobs{state}.
  std::string render(const std::map<std::string, std::int64_t>& job_counts, int queue_capacity, int workers,
                     int busy_workers) const;

 private:
  mutable std::mutex mutex_;
  std::map<std::tuple<std::string, std::string, std::string>, std::uint64_t> requests_;  // (route, method, code)
  std::map<std::pair<std::string, std::string>, Histogram> request_durations_;  // by (route, method)
  std::map<std::string, Histogram> job_durations_;                         // by outcome
  Histogram queue_wait_;
  std::atomic<std::uint64_t> rescued_{0};
};

/// Escapes a label value (backslash, quote, newline).
std::string escape_label(const std::string& value);

}  // namespace loopid::server
