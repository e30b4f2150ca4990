#include "core/model/status.hpp"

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

}  // namespace loopid
