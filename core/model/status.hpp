#pragma once
/// \file status.hpp
/// Outcome of a numerical algorithm. Numerical outcomes are statuses, never
/// exceptions; a broken caller contract (mismatched dimensions) throws
/// std::invalid_argument with the offending values in the message.

#include <atomic>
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

/// Cooperative cancellation: the core polls `cancelled()` at checkpoints.
/// The service sets it on DELETE or timeout; the CLI never does.
class CancelToken {
 public:
  void cancel() { flag_.store(true, std::memory_order_relaxed); }
  bool cancelled() const { return flag_.load(std::memory_order_relaxed); }

 private:
  std::atomic<bool> flag_{false};
};

/// Thrown by `check_cancel` so deep loops can unwind; caught by the pipeline
/// entry points and turned into Status::kCancelled.
struct Cancelled : std::runtime_error {
  Cancelled() : std::runtime_error("cancelled") {}
};

inline void check_cancel(const CancelToken* token) {
  if (token != nullptr && token->cancelled()) throw Cancelled();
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
