// libFuzzer target: the dataset parsers of api/csv.hpp (CSV and JSON forms,
// the content-type dispatch) and the FRF CSV parser.
//
// Input: one selector byte, then the text. selector % 4 picks the parser
// (0 text/csv, 1 application/json, 2 sniffed, 3 FRF CSV); selector / 4
// switches DatasetOptions (see options_from). api::InputError is the
// expected rejection; any other exception, a crash, a leak or undefined
// behaviour is a finding.

#include <cstddef>
#include <cstdint>
#include <string_view>

#include "api/csv.hpp"

namespace {

using loopid::api::DatasetOptions;

DatasetOptions options_from(unsigned bits) {
  DatasetOptions options;
  options.source = "fuzz input";
  options.threads = 1;
  options.require_outputs = (bits & 1U) == 0;
  options.require_inputs = (bits & 2U) == 0;
  options.require_excitation = (bits & 4U) == 0;
  options.min_samples = (bits & 8U) != 0 ? 1 : 10;
  if ((bits & 16U) != 0) options.dt = 0.01;  // the examples' sample time
  if ((bits & 32U) != 0) {
    loopid::api::ColumnMap columns;  // the examples' column names, as a job's "columns"
    columns.time = (bits & 16U) != 0 ? "" : "t";
    columns.inputs = {{"u1"}};
    columns.outputs = {{"y1"}};
    columns.references = {{"r1"}};
    options.columns = columns;
  }
  return options;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const unsigned selector = data[0];
  const std::string_view text(reinterpret_cast<const char*>(data) + 1, size - 1);
  const DatasetOptions options = options_from(selector / 4);
  try {
    if (selector % 4 == 3) {
      const double dt = (selector & 4U) != 0 ? 0.01 : 1.0;
      loopid::api::parse_frf_csv(text, dt, "fuzz input").check_consistent();
      return 0;
    }
    static const char* const kTypes[] = {"text/csv", "application/json", ""};
    const loopid::Dataset parsed = loopid::api::parse_dataset_text(text, kTypes[selector % 4], options);
    parsed.check_consistent();  // std::invalid_argument from these checks is a parser bug too
    static_cast<void>(loopid::api::dataset_summary(parsed));
  } catch (const loopid::api::InputError&) {
    // the expected rejection
  }
  return 0;
}
