#include "core/model/status.hpp"

#include <algorithm>
#include <chrono>
#include <map>
#include <mutex>
#include <sstream>
#include <utility>
#include <vector>

namespace loopid {

const char* to_string(Status status) {
  switch (status) {
    case Status::kNotRun: return "not_run";
    case Status::kSuccess: return "success";
    case Status::kRankDeficient: return "rank_deficient";
    case Status::kNotEnoughData: return "not_enough_data";
    case Status::kNoExcitation: return "no_excitation";
    case Status::kUnstable: return "unstable";
    case Status::kCancelled: return "cancelled";
    case Status::kInvalidInput: return "invalid_input";
  }
  return "unknown";
}

struct CancelProbe::State {
  using Clock = std::chrono::steady_clock;
  std::mutex mutex;
  long cancel_at = 0, checkpoints = 0, after_cancel = 0;
  double max_units = 0.0, max_ms = 0.0;
  std::string units_sites, ms_sites;
  Clock::time_point last = Clock::now();
  std::string last_site = "start";
  std::map<std::string, double> by_pair;  ///< the longest interval (ms) of each pair of sites

  void close(double work, const char* site) {
    const Clock::time_point now = Clock::now();
    const double ms = std::chrono::duration<double, std::milli>(now - last).count();
    if (work > max_units) {
      max_units = work;
      units_sites = last_site + " -> " + site;
    }
    const std::string pair = last_site + " -> " + site;
    if (ms > max_ms) {
      max_ms = ms;
      ms_sites = pair;
    }
    double& longest = by_pair[pair];
    longest = std::max(longest, ms);
    last = now;
    last_site = site;
  }
};

CancelProbe::CancelProbe(CancelToken* token, long cancel_at) : token_(token), state_(new State) {
  state_->cancel_at = cancel_at;
  internal::work_since_checkpoint() = 0.0;
  token_->probe_ = this;
}

CancelProbe::~CancelProbe() {
  token_->probe_ = nullptr;
  delete state_;
}

void CancelProbe::record(double work, const char* site) {
  std::lock_guard<std::mutex> lock(state_->mutex);
  if (state_->cancel_at > 0 && state_->checkpoints >= state_->cancel_at) ++state_->after_cancel;
  ++state_->checkpoints;
  state_->close(work, site);
  if (state_->checkpoints == state_->cancel_at) token_->cancel();
}

void CancelProbe::finish() {
  std::lock_guard<std::mutex> lock(state_->mutex);
  double& since = internal::work_since_checkpoint();
  state_->close(since, "end");
  since = 0.0;
}

std::string CancelProbe::longest_intervals(int count) const {
  std::lock_guard<std::mutex> lock(state_->mutex);
  std::vector<std::pair<double, std::string>> all;
  for (const auto& [pair, ms] : state_->by_pair) all.emplace_back(ms, pair);
  std::sort(all.begin(), all.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
  std::ostringstream out;
  for (int i = 0; i < count && i < static_cast<int>(all.size()); ++i)
    out << (i ? "; " : "") << all[static_cast<std::size_t>(i)].second << ": " << all[static_cast<std::size_t>(i)].first
        << " ms";
  return out.str();
}

#define LOOPID_PROBE_GETTER(type, name, field)         \
  type CancelProbe::name() const {                     \
    std::lock_guard<std::mutex> lock(state_->mutex);   \
    return state_->field;                              \
  }
LOOPID_PROBE_GETTER(long, checkpoints, checkpoints)
LOOPID_PROBE_GETTER(long, after_cancel, after_cancel)
LOOPID_PROBE_GETTER(double, max_gap_units, max_units)
LOOPID_PROBE_GETTER(std::string, max_gap_units_sites, units_sites)
LOOPID_PROBE_GETTER(double, max_gap_ms, max_ms)
LOOPID_PROBE_GETTER(std::string, max_gap_ms_sites, ms_sites)
#undef LOOPID_PROBE_GETTER

namespace internal {

void throw_contract_violation(const char* condition, const char* file, int line, const char* function,
                              const std::string& message) {
  // __FILE__ is the path the build gave the compiler; keep the part from the
  // source tree's top folder on.
  std::string where = file;
  for (const char* top : {"/core/", "/api/", "/server/", "/tools/", "/tests/", "/bench/"}) {
    const std::size_t at = where.rfind(top);
    if (at != std::string::npos) {
      where = where.substr(at + 1);
      break;
    }
  }
  throw std::invalid_argument(std::string(function) + ": " + message + " (condition '" + condition + "' failed at " +
                              where + ":" + std::to_string(line) + ")");
}

}  // namespace internal

}  // namespace loopid
