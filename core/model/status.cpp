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
