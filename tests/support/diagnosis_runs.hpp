#pragma once
/// \file diagnosis_runs.hpp
/// One hidden-effect case run through identify() and diagnose() as a user
/// would run it (the nominal model and its controller as the prior), and the
/// criteria it is judged by (the tolerances of docs/diagnosis.md "Tested").

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "core/diagnosis/diagnose.hpp"
#include "support/hidden_effects.hpp"

namespace loopid {
namespace testing {

struct DiagnosisRun {
  HiddenCase hc;
  DiagnosisResult dx;
  ExtendedFit truth_fit;  ///< the truth model on the validation data
  /// The truth's gain on the validation data, computed as the diagnosis
  /// computes a finding's (per output the output fit gain, in closed loop
  /// the larger of it and the input fit gain; mean over outputs).
  double truth_gain = 0;
  /// The truth model against the baseline: the held-out test on the
  /// validation data and the significance on the identification data, each
  /// as the diagnosis computes them for a finding. The case is findable when
  /// either is significant (the validation data show the effect, or the
  /// identification data do at 1e-4).
  double truth_held_out_p = 1.0, truth_ident_p = 1.0;
  bool findable = true;
  double ms = 0;
};

/// Runs `hc` (identify on hc.ident, then diagnose the nominal prior).
/// `screen_samples` >= 0 replaces DiagnosisOptions::screen_samples (0: no
/// screen); negative keeps the default.
DiagnosisRun run_diagnosis_case(HiddenCase hc, Eigen::Index screen_samples = -1);

/// The judgement of one run.
struct DiagnosisVerdict {
  bool cause = false;      ///< the top finding names the (first) hidden cause
  bool parameter = false;  ///< its parameters within the cause's tolerance
  bool gain = false;       ///< a confirmed top finding gains on held-out data (unconfirmed: not required)
  bool fit = false;        ///< extended fit >= truth fit − 3 points on every output (confirmed findings)
  bool both = false;       ///< two hidden causes: both named among the findings
  std::string top;         ///< the top finding's cause
};
DiagnosisVerdict judge(const DiagnosisRun& r);

/// "CPGF" with '-' for each criterion missed.
std::string flags(const DiagnosisVerdict& v);

/// The case, the fits and every finding, for failure messages.
std::string summary(const DiagnosisRun& r);

/// A seed list "a,b,c-d,..." (c-d: every seed from c to d).
std::vector<std::uint64_t> parse_seeds(const std::string& text);

/// LOOPID_EXPLORE_CAUSE=name,name,... restricts the long modes and
/// exploration tables to those causes; true for every cause when unset.
bool cause_selected(Cause cause);

/// " key=v1 v2 ..." for each parameter.
std::string parameter_text(const std::map<std::string, std::vector<double>>& parameters);

/// Every cause of the vocabulary, `none` first.
const std::vector<Cause>& all_causes();

}  // namespace testing
}  // namespace loopid
