#pragma once
/// \file report.hpp
/// The engineer's report of a job: one self-contained HTML page (no script,
/// no external asset; it opens from disk and prints) drawn from the job's
/// status and result JSON, for `GET /v1/jobs/{id}/report` and `loopid ...
/// --report`. Sections, in order (docs/report.md):
///
///  1. what the simulation gets wrong: per output the validation data with
///     the prior's, the identified and the extended model's simulations
///     (fits in the legend) and the prior's error beneath; in closed loop the
///     control signal too;
///  2. diagnosis: the findings table and per finding its evidence (residual
///     before and after its extension, and the cause's signature plot);
///  3. order: Hankel singular values (log scale), the chosen order marked;
///  4. residual tests: auto- and cross-correlation with the 95 % band, of the
///     identified model and before/after the best extension;
///  5. poles and modes: identified and prior poles and zeros with the unit
///     circle, the modes table;
///  6. frequency response: Bode magnitude and phase of the identified and
///     prior models (and the FRF data of the frequency method); the recursive
///     method's parameter trajectory with the detected change;
///  7. model: A, B, C, D, K, F, the operating point, the model JSON, links.
///
/// A failed job's page says what was checked and why it stopped. Every
/// number the page prints from the result carries `class="num"` and
/// `data-path` (its JSON pointer in the result) so a test can compare it with
/// the JSON. Every string from the user (names, file names, messages) is
/// escaped.

#include <nlohmann/json.hpp>
#include <string>

namespace loopid::api {

struct ReportJob {
  std::string id;          ///< job id (empty for a CLI run)
  std::string title;       ///< what the page is of (the job id, or the data file)
  std::string status;      ///< succeeded, failed, queued, running, cancelled
  int attempt = 1;
  std::string created_at;  ///< RFC 3339, may be empty
  std::string result_href; ///< link to the result JSON (empty: none)
  std::string model_href;  ///< link to the model JSON (empty: the page's own copy)
  std::string status_href; ///< link to the job status (empty: none)
};

/// The Content-Security-Policy the page is served with: nothing but inline
/// style, no framing. The page carries the same (but frame-ancestors, which
/// a <meta> element cannot set) for a copy opened from disk.
extern const char* const kReportContentSecurityPolicy;

/// The page. `result` may be null (job not succeeded); `error` the job's
/// problem object or null; `progress` (0..1) and `stage` for a running job.
std::string render_report(const ReportJob& job, const nlohmann::json& result, const nlohmann::json& error,
                          double progress = 0.0, const std::string& stage = "");

}  // namespace loopid::api
