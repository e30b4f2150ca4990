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

/// Contract check in the style of DRAKE_THROW_UNLESS.
#define LOOPID_THROW_UNLESS(cond, msg)                                                  \
  do {                                                                                  \
    if (!(cond)) throw std::invalid_argument(std::string(__func__) + ": " + (msg));     \
  } while (0)

}  // namespace loopid
