#pragma once
/// \file csv.hpp
/// Datasets on the wire (docs/api.md "Datasets"): the CSV form, the JSON form
/// {"dt": .., "signals": {"u1": [..], ..}}, and frequency-response (FRF) CSV.
///
/// CSV rules: one header row; `#` comment lines and blank lines are skipped
/// (before the header and between rows); LF or CRLF line ends; cells and
/// header names may be wrapped in double quotes; comma separator, `.` decimal
/// point. Column roles come from the name prefix unless a `ColumnMap` is
/// given: `t` / `time` time [s], `uf*` feedback signal (checked before `u*`),
/// `u*` plant input, `y*` output, `r*` reference (case-insensitive).
///
/// Every problem throws InputError with 1-based line and column (field index)
/// and the column name in `field`; the JSON form names the JSON path instead.

#include <Eigen/Dense>
#include <complex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "api/errors.hpp"
#include "api/json_text.hpp"
#include "core/methods/frequency.hpp"
#include "core/model/dataset.hpp"

namespace loopid::api {

/// Explicit column roles (the job's "columns"). A role that is not set is
/// assigned by prefix among the columns not listed anywhere; with a map,
/// columns that get no role are ignored instead of rejected.
struct ColumnMap {
  std::optional<std::string> time;  ///< "" = no time column
  std::optional<std::vector<std::string>> inputs, outputs, references, feedback;
  bool empty() const { return !time && !inputs && !outputs && !references && !feedback; }
};

/// Parses the job's "columns" object; `field` is its JSON path for errors.
ColumnMap parse_column_map(const nlohmann::json& j, const std::string& field = "columns");
nlohmann::json to_json(const ColumnMap& map);

struct DatasetOptions {
  std::optional<ColumnMap> columns;
  std::optional<double> dt;    ///< given sample time (must agree with the t column)
  std::string source;          ///< copied into ErrorDetail::source
  bool require_outputs = true;     ///< "no output column" is an error
  bool require_inputs = true;      ///< "no input column" is an error
  bool require_excitation = true;  ///< a constant input is an error
  long min_samples = 10;
  /// Relative tolerance of time-step uniformity (docs/api.md: 1e-6).
  double time_tolerance = 1e-6;
  /// Threads for a large CSV body (from 1 MiB): 0 = automatic (two halves on
  /// two threads when the machine has two or more), 1 = the calling thread.
  /// The table and the errors do not depend on it.
  int threads = 0;
};

/// Parses a CSV dataset. Throws InputError.
Dataset parse_csv_dataset(std::string_view text, const DatasetOptions& options = {});

/// Parses the JSON dataset form {"dt": .., "t0"?: .., "signals": {name: [..]}};
/// `field` is the JSON path of the object for error messages. A `t` signal is
/// treated like the CSV time column. Throws InputError.
Dataset parse_json_dataset(const nlohmann::json& j, const DatasetOptions& options = {},
                           const std::string& field = "dataset");

/// Dispatches on the content type ("text/csv", "application/json"; anything
/// else is sniffed: text starting with '{' is JSON).
Dataset parse_dataset_text(std::string_view text, const std::string& content_type,
                           const DatasetOptions& options = {});

/// FRF CSV: `f`, optional `w`, and for every output i and input j (1-based)
/// `G{i}{j}_re` + `G{i}{j}_im`, or `G{i}{j}_mag_db` + `G{i}{j}_phase_deg`
/// (converted here: G = 10^(mag_db/20) exp(j phase_deg π/180)). `dt` (> 0)
/// bounds f below the Nyquist frequency and is the data's dt. Throws InputError.
FrequencyData parse_frf_csv(std::string_view text, double dt, const std::string& source = "");

/// The dataset summary echoed in results: samples, dt, t0, channel names.
nlohmann::json dataset_summary(const Dataset& data);

}  // namespace loopid::api
