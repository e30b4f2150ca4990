#include "server/metrics.hpp"

#include <cstdio>
#include <sstream>

namespace loopid::server {
namespace {

const std::vector<double> kRequestBounds = {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60};
const std::vector<double> kJobBounds = {0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800};

std::string number(double value) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.9g", value);
  return buffer;
}

}  // namespace

std::string escape_label(const std::string& value) {
  std::string out;
  for (char c : value) {
    if (c == '\\') out += "\\\\";
    else if (c == '"') out += "\\\"";
    else if (c == '\n') out += "\\n";
    else out += c;
  }
  return out;
}

Histogram::Histogram(std::vector<double> bounds) : bounds_(std::move(bounds)), counts_(bounds_.size() + 1, 0) {}

void Histogram::observe(double value) {
  std::size_t i = 0;
  while (i < bounds_.size() && value > bounds_[i]) ++i;
  ++counts_[i];
  sum_ += value;
  ++count_;
}

void Histogram::render(std::string& out, const std::string& name, const std::string& labels) const {
  std::uint64_t cumulative = 0;
  for (std::size_t i = 0; i < bounds_.size(); ++i) {
    cumulative += counts_[i];
    out += name + "_bucket{" + labels + "le=\"" + number(bounds_[i]) + "\"} " + std::to_string(cumulative) + "\n";
  }
  cumulative += counts_.back();
  out += name + "_bucket{" + labels + "le=\"+Inf\"} " + std::to_string(cumulative) + "\n";
  std::string plain = labels;
  if (!plain.empty() && plain.back() == ',') plain.pop_back();
  const std::string braces = plain.empty() ? "" : "{" + plain + "}";
  out += name + "_sum" + braces + " " + number(sum_) + "\n";
  out += name + "_count" + braces + " " + std::to_string(count_) + "\n";
}

Metrics::Metrics() : queue_wait_(kJobBounds) {}

void Metrics::observe_request(const std::string& route, const std::string& method, int status, double seconds) {
  const auto key = std::make_pair(route, method);
  std::lock_guard<std::mutex> lock(mutex_);
  ++requests_[std::make_tuple(route, method, std::to_string(status))];
  auto it = request_durations_.find(key);
  if (it == request_durations_.end()) it = request_durations_.emplace(key, Histogram(kRequestBounds)).first;
  it->second.observe(seconds);
}

void Metrics::observe_job_duration(double seconds, const std::string& outcome) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = job_durations_.find(outcome);
  if (it == job_durations_.end()) it = job_durations_.emplace(outcome, Histogram(kJobBounds)).first;
  it->second.observe(seconds);
}

void Metrics::observe_queue_wait(double seconds) {
  std::lock_guard<std::mutex> lock(mutex_);
  queue_wait_.observe(seconds);
}

std::string Metrics::render(const std::map<std::string, std::int64_t>& job_counts, int queue_capacity, int workers,
                            int busy_workers) const {
  std::string out;
  std::lock_guard<std::mutex> lock(mutex_);
  out += "# HELP loopid_http_requests_total HTTP requests by route and status code.\n";
  out += "# TYPE loopid_http_requests_total counter\n";
  for (const auto& [key, count] : requests_) {
    out += "loopid_http_requests_total{route=\"" + escape_label(std::get<0>(key)) + "\",method=\"" +
           escape_label(std::get<1>(key)) + "\",code=\"" + std::get<2>(key) + "\"} " + std::to_string(count) + "\n";
  }
  out += "# HELP loopid_http_request_duration_seconds Time from request headers read to response ready.\n";
  out += "# TYPE loopid_http_request_duration_seconds histogram\n";
  for (const auto& [key, histogram] : request_durations_) {
    histogram.render(out, "loopid_http_request_duration_seconds",
                     "route=\"" + escape_label(key.first) + "\",method=\"" + escape_label(key.second) + "\",");
  }
  out += "# HELP loopid_jobs Jobs in the store by state.\n";
  out += "# TYPE loopid_jobs gauge\n";
  for (const auto& [state, count] : job_counts) {
    out += "loopid_jobs{state=\"" + escape_label(state) + "\"} " + std::to_string(count) + "\n";
  }
  out += "# HELP loopid_job_duration_seconds Run time of job attempts on this node, by outcome.\n";
  out += "# TYPE loopid_job_duration_seconds histogram\n";
  for (const auto& [outcome, histogram] : job_durations_) {
    histogram.render(out, "loopid_job_duration_seconds", "outcome=\"" + escape_label(outcome) + "\",");
  }
  out += "# HELP loopid_queue_wait_seconds Time jobs waited in the queue before a worker took them.\n";
  out += "# TYPE loopid_queue_wait_seconds histogram\n";
  queue_wait_.render(out, "loopid_queue_wait_seconds", "");
  out += "# HELP loopid_jobs_rescued_total Jobs re-queued after their worker died or their lease expired.\n";
  out += "# TYPE loopid_jobs_rescued_total counter\n";
  out += "loopid_jobs_rescued_total " + std::to_string(rescued_.load()) + "\n";
  out += "# HELP loopid_queue_capacity Maximum number of queued jobs.\n";
  out += "# TYPE loopid_queue_capacity gauge\n";
  out += "loopid_queue_capacity " + std::to_string(queue_capacity) + "\n";
  out += "# HELP loopid_workers Job worker threads, and how many are busy.\n";
  out += "# TYPE loopid_workers gauge\n";
  out += "loopid_workers{state=\"total\"} " + std::to_string(workers) + "\n";
  out += "loopid_workers{state=\"busy\"} " + std::to_string(busy_workers) + "\n";
  return out;
}

}  // namespace loopid::server
