/// \file diagnosis_json.cpp
/// The `diagnosis` object of the result (API.md "Diagnosis").

#include <nlohmann/json.hpp>

#include "api/job.hpp"

namespace loopid::api {

using json = nlohmann::json;

json run_diagnosis(const JobSpec&, const Dataset&, const Dataset&, const IdentifyResult&, const CancelToken*) {
  return nullptr;
}

}  // namespace loopid::api
