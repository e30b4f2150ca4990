#pragma once
/// \file status.hpp
/// Outcome of a numerical algorithm. Numerical outcomes are statuses, never
/// exceptions; a broken caller contract (mismatched dimensions) throws
/// std::invalid_argument with the offending values in the message.

#include <algorithm>
#include <atomic>
#include <cstddef>
#include <stdexcept>
#include <string>

namespace loopid {

enum class Status {
  kNotRun,         ///< the algorithm has not been run
  kSuccess,        ///< finished, result valid
  kRankDeficient,  ///< the regression or Hankel matrix lost rank
  kNotEnoughData,  ///< too few samples for the requested model
  kNoExcitation,   ///< an input (or reference) carries no excitation
  kUnstable,       ///< a simulation diverged or a required stability is missing
  kCancelled,      ///< stopped at a cancellation checkpoint
  kInvalidInput,   ///< inputs or options violate a documented precondition
};

const char* to_string(Status status);

/// A fact about a successful result that the user must see: an assumption of
/// the method that the data do not meet (residuals not white, not independent
/// of the reference), or data that cannot support part of the result (a
/// frequency grid too coarse for a mode). `code` is a stable identifier
/// (snake_case), `detail` says what was found, with figures.
struct ResultWarning {
  std::string code;
  std::string detail;
};

class CancelProbe;

/// Cooperative cancellation: the core polls the token at checkpoints
/// (`check_cancel`, `CancelPoller`). The service sets it on DELETE, timeout
/// or a lost lease; the CLI never does.
///
/// A checkpoint costs one relaxed atomic load (and a test of the probe
/// pointer, null outside tests). Checkpoints sit inside every loop of the
/// core whose work grows with the data length, the model order, the number
/// of candidates or iterations or the grid size, at most `CancelPoller::kBudget`
/// work units apart on each thread. What they cannot split is a single dense
/// factorization inside Eigen (the eigenvalues, an SVD; the big QRs are
/// CancellableQR): it grows as n³ for n states (about 70 ms at n = 300, some
/// 20 s at n = 2000 on one core), bounded only by the sizes the caller
/// admits (docs/architecture.md, "Cancellation").
class CancelToken {
 public:
  CancelToken() = default;
  CancelToken(const CancelToken&) = delete;
  CancelToken& operator=(const CancelToken&) = delete;

  void cancel() { flag_.store(true, std::memory_order_relaxed); }
  /// The flag alone (not a checkpoint: no probe sees it).
  bool cancelled() const { return flag_.load(std::memory_order_relaxed); }
  /// A checkpoint: reports it to the probe (tests), then reads the flag.
  /// `work` is the work done on the calling thread since its previous
  /// checkpoint, `site` names the checkpoint (for the probe).
  bool checkpoint(double work, const char* site) const;

 private:
  friend class CancelProbe;
  std::atomic<bool> flag_{false};
  CancelProbe* probe_ = nullptr;  ///< set by CancelProbe before a run, read-only during it
};

/// Thrown by `check_cancel` so deep loops can unwind; caught by the pipeline
/// entry points and turned into Status::kCancelled.
struct Cancelled : std::runtime_error {
  Cancelled() : std::runtime_error("cancelled") {}
};

namespace internal {
/// Work units done on this thread since its last checkpoint (CancelPoller).
inline double& work_since_checkpoint() {
  static thread_local double units = 0.0;
  return units;
}
}  // namespace internal

/// A checkpoint: throws Cancelled when `token` (may be null) is set. Ends the
/// calling thread's work interval (CancelPoller) either way.
inline void check_cancel(const CancelToken* token, const char* site = "checkpoint") {
  double& since = internal::work_since_checkpoint();
  const double work = since;
  since = 0.0;
  if (token != nullptr && token->checkpoint(work, site)) throw Cancelled();
}

/// Checkpoints at bounded work intervals: a loop declares the work of each
/// step before doing it (`work`), and a checkpoint comes first whenever the
/// work since the calling thread's last checkpoint would exceed kBudget.
/// A work unit is about one multiply-add (an n×n matrix times a vector is
/// n² units); kBudget = 2e7 units is a few milliseconds of arithmetic on one
/// core, and stays well under 100 ms for memory-bound steps. The interval is
/// per thread and shared by every poller on it (nested loops, one stage after
/// another), so the bound holds across function boundaries. A single step
/// larger than the budget is one interval; loops whose steps can grow that
/// large split them (simulate.cpp: `free_responses`).
class CancelPoller {
 public:
  static constexpr double kBudget = 2e7;

  /// `token` may be null (no cancellation: the work is still counted);
  /// `site` names the loop for the probe (a string literal).
  explicit CancelPoller(const CancelToken* token, const char* site = "loop")
      : token_(token), site_(site), since_(&internal::work_since_checkpoint()) {}

  /// Accounts `units` of work about to be done; a checkpoint first (which
  /// may throw Cancelled) when they would take the interval over kBudget.
  void work(double units) {
    if (*since_ + units > kBudget) poll();
    *since_ += units;
  }
  /// A checkpoint now (throws Cancelled when the token is set).
  void poll() const { check_cancel(token_, site_); }
  /// A checkpoint that does not throw, for a worker thread that must return
  /// instead: true when the token is set.
  bool poll_flag() const {
    const double work = *since_;
    *since_ = 0.0;
    return token_ != nullptr && token_->checkpoint(work, site_);
  }
  /// `work` for a worker thread: true when its checkpoint found the token set.
  bool work_or_stop(double units) {
    const bool set = *since_ + units > kBudget && poll_flag();
    *since_ += units;
    return set;
  }
  const CancelToken* token() const { return token_; }

  /// The steps of `units_per_step` units each that fit in one interval (at least 1).
  static std::ptrdiff_t steps_per_interval(double units_per_step) {
    if (!(units_per_step > 1.0)) return static_cast<std::ptrdiff_t>(kBudget);
    return std::max<std::ptrdiff_t>(1, static_cast<std::ptrdiff_t>(kBudget / units_per_step));
  }

 private:
  const CancelToken* token_;
  const char* site_;
  double* since_;
};

/// The checkpoints of a hot loop of equal steps: `at(i)` at the top of step i
/// accounts a whole block of steps (as many as fit in the budget) at once, so
/// a step costs one comparison.
class CancelStride {
 public:
  CancelStride(CancelPoller& poller, double units_per_step)
      : poller_(poller), units_(units_per_step), block_(CancelPoller::steps_per_interval(units_per_step)) {}
  void at(std::ptrdiff_t i) {
    if (i < next_) return;
    poller_.work(units_ * static_cast<double>(block_));
    next_ = i + block_;
  }

 private:
  CancelPoller& poller_;
  double units_;
  std::ptrdiff_t block_;
  std::ptrdiff_t next_ = 0;
};

/// Test instrument (never attached in production): attached to a token for
/// one run, it counts the checkpoints, records the largest interval between
/// two of them (in work units, per thread, and in wall time), and can set the
/// token at the k-th checkpoint. Thread-safe.
class CancelProbe {
 public:
  /// Attaches to `token`; with `cancel_at` > 0 the probe sets the token at
  /// that checkpoint (which then reads it set). Starts the first interval.
  explicit CancelProbe(CancelToken* token, long cancel_at = 0);
  ~CancelProbe();
  CancelProbe(const CancelProbe&) = delete;
  CancelProbe& operator=(const CancelProbe&) = delete;

  /// Closes the last interval (the work after the last checkpoint); call on
  /// the thread of the run when it has returned.
  void finish();
  long checkpoints() const;
  /// Checkpoints after the one that set the token.
  long after_cancel() const;
  /// The largest interval in work units, and between which sites.
  double max_gap_units() const;
  std::string max_gap_units_sites() const;
  /// The largest interval in milliseconds (any thread), and between which sites.
  double max_gap_ms() const;
  std::string max_gap_ms_sites() const;
  /// The `count` longest intervals in wall time, one per pair of sites
  /// ("a -> b: 12.3 ms; ..."), longest first.
  std::string longest_intervals(int count) const;

  /// Called by CancelToken::checkpoint.
  void record(double work, const char* site);

 private:
  struct State;
  CancelToken* token_;
  State* state_;
};

inline bool CancelToken::checkpoint(double work, const char* site) const {
  if (probe_ != nullptr) probe_->record(work, site);
  return flag_.load(std::memory_order_relaxed);
}

namespace internal {
/// Throws std::invalid_argument("FUNC: MESSAGE (condition 'CONDITION' failed
/// at FILE:LINE)"), FILE relative to the source tree. Used by
/// LOOPID_THROW_UNLESS; not called directly.
[[noreturn]] void throw_contract_violation(const char* condition, const char* file, int line, const char* function,
                                           const std::string& message);
}  // namespace internal

/// Contract check in the style of Drake's DRAKE_THROW_UNLESS: when `cond` is
/// false, throws std::invalid_argument whose message names the function, then
/// `msg` (which should print the values involved, e.g. "prior model has 2
/// inputs, the data 1"), then the condition's text and its file:line.
#define LOOPID_THROW_UNLESS(cond, msg)                                                          \
  do {                                                                                          \
    if (!(cond)) ::loopid::internal::throw_contract_violation(#cond, __FILE__, __LINE__, __func__, (msg)); \
  } while (0)

}  // namespace loopid
