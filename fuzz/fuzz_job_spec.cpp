// libFuzzer target: the JSON job spec (api/job.hpp): api::parse_json_text,
// then api::parse_job_spec with a dataset resolver that knows no id.
//
// Input: the JSON text. api::InputError is the expected rejection; any other
// exception, a crash, a leak or undefined behaviour is a finding.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "api/job.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const loopid::api::DatasetResolver no_datasets = [](const std::string& id) -> loopid::api::ResolvedText {
    loopid::api::ErrorDetail detail;
    detail.field = "dataset.id";
    detail.message = "no dataset with id '" + id + "'";
    throw loopid::api::InputError("unknown dataset", {detail}, 422);
  };
  try {
    const nlohmann::json spec = loopid::api::parse_json_text(text, "fuzz input");
    const loopid::api::JobSpec job = loopid::api::parse_job_spec(spec, no_datasets);
    // The normalized spec is echoed in results: it must print (the server
    // replaces invalid UTF-8).
    static_cast<void>(job.normalized.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
  } catch (const loopid::api::InputError&) {
    // the expected rejection
  }
  return 0;
}
