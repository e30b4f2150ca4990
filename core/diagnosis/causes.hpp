#pragma once
/// \file causes.hpp
/// Internal to core/diagnosis: the contract between diagnose() and the causes.
///
/// Each cause is one file core/diagnosis/causes/<name>.cpp defining
/// `std::vector<Candidate> fit_<name>(const DiagnosisContext&)`, and one entry
/// of cause_table() (causes.cpp). diagnose() builds the context (the baseline
/// and its residual analysis), calls the fit functions in table order,
/// appending their candidates, then measures every candidate on the
/// validation data and ranks them. See docs/adding-a-cause.md.

#include <Eigen/Dense>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "core/diagnosis/evaluation.hpp"
#include "core/diagnosis/residuals.hpp"

namespace loopid::diagnosis {

/// A cause's final estimate for a finding the ranking kept
/// (Candidate::refine).
struct Estimate {
  ExtendedModel model;
  double ident_cost;  ///< its cost J on the identification data
  std::map<std::string, std::vector<double>> parameters;
  std::string evidence;
  /// The 95 % intervals of `parameters`, computed when called; null = none.
  std::function<std::map<std::string, ParameterInterval>()> intervals = {};
};

/// One fitted extension of the baseline, before it is measured on the
/// validation data.
struct Candidate {
  Cause cause;
  ExtendedModel model;
  double ident_cost;  ///< its cost J on the identification data (Fitted::cost)
  /// Reported parameters (docs/api.md), e.g. {"samples", {3}}.
  std::map<std::string, std::vector<double>> parameters;
  std::string velocity_from;  ///< Finding::velocity_from (friction), else empty
  std::string evidence;       ///< why: the fitted values and the residual facts
  /// What the validation record would need to show this cause, when it
  /// cannot (Finding::untestable_detail); may be empty.
  std::string untestable_detail = {};
  /// How many alternatives the fit chose among beyond its continuous
  /// parameters (frequencies scanned, grid points of an integer parameter,
  /// the choice of a motion signal): the significance test's p-value is
  /// multiplied by it (Bonferroni), since the best of many looks is tested.
  double search_multiplicity = 1.0;
  /// The 95 % intervals of `parameters` (Finding::parameter_intervals),
  /// computed on demand for a finding that may be kept; null = none.
  std::function<std::map<std::string, ParameterInterval>()> intervals = {};
  /// The final estimate, when the cause's fit holds parameters that its
  /// finding should have estimated (the missing mode's output direction,
  /// held at its seed's so that the extra freedom does not let the cause
  /// take other causes' effects): called once the ranking has kept the
  /// finding. Its model, parameters, evidence and intervals replace the
  /// candidate's and its fits on the validation data are measured again;
  /// the significance, the held-out verdict and the rank stay this
  /// candidate's. Null: the candidate is the final estimate. A cause with a
  /// refine returns one candidate.
  std::function<Estimate()> refine = {};
};

/// A small change of the baseline in one direction of a cause (a unit
/// offset on one channel, a one-sample delay, a clip of the largest 2 % of a
/// command), for the screen of long records (core/diagnosis/screen.hpp).
struct Probe {
  ExtendedModel model;
  /// Alternatives this one probe stands for beyond itself (frequencies
  /// scanned to place it): its p-value is multiplied by them.
  double looks = 1.0;
  /// The cause changes the simulation only the probe's way (a clip, a dead
  /// zone, friction, a delay: any size of it correlates positively with the
  /// probe's change): the test is one-sided. Else two-sided (an offset or a
  /// ratio of either sign).
  bool one_sided = false;
};

/// The `share` quantile of |s| (share in [0, 1]).
double magnitude_quantile(const Eigen::RowVectorXd& s, double share);

/// One probe per entry j of a vector part of `start` (an offset, a gain, a
/// limit): the part set to `rest` with entry j set to value(j).
std::vector<Probe> entry_probes(const ExtendedModel& start, Eigen::VectorXd ExtendedModel::*field,
                                const Eigen::VectorXd& rest, const std::function<double(Eigen::Index)>& value,
                                bool one_sided = false);

/// What the fit functions share. Built by diagnose() once per call; the
/// references point to diagnose()'s arguments.
struct DiagnosisContext {
  DiagnosisContext(const Dataset& identification, const Dataset& validation, Eigen::Index validation_offset,
                   const Controller* loop_controller, const StateSpace& baseline_model,
                   const StateSpace* identified_model, const DiagnosisOptions& diagnosis_options,
                   const CancelToken* cancel_token)
      : ident(identification), valid(validation), valid_offset(validation_offset), controller(loop_controller),
        closed(loop_controller != nullptr), baseline(baseline_model), identified(identified_model),
        options(diagnosis_options), cancel(cancel_token), m(baseline_model.num_inputs()),
        q(baseline_model.num_outputs()), N(identification.samples()),
        dt(identification.dt > 0 ? identification.dt : 1.0) {}

  // ---- the arguments of diagnose() ----
  const Dataset& ident;        ///< the data extensions are fitted on (sample offset 0)
  const Dataset& valid;        ///< the data gains are measured on
  Eigen::Index valid_offset;   ///< absolute index of valid's first sample
  /// The controller of the closed-loop simulation; null when the simulation
  /// is open loop (pass it as is to evaluate / simulate_extended).
  const Controller* controller;
  bool closed;                 ///< closed-loop simulation (controller != null)
  const StateSpace& baseline;  ///< the baseline model as given (its modes)
  const StateSpace* identified;  ///< the model identified from the same data, or null
  const DiagnosisOptions& options;
  const CancelToken* cancel;

  // ---- sizes ----
  int m, q;        ///< inputs, outputs
  Eigen::Index N;  ///< identification samples
  double dt;       ///< sample time (1 when the data has none)

  // ---- the baseline (filled by diagnose() before the first fit) ----
  ExtendedModel base;     ///< the baseline plant (K and F removed): what every cause extends
  StateBasis base_basis;  ///< its state basis on the identification data (share it in fit_family)
  Evaluation before;      ///< the baseline on the identification data (cost, signals, residual)
  BaselineResidual residual;  ///< residual analysis of `before`
  Eigen::VectorXd ustd, ystd;  ///< std of each measured input / output (at least 1e-12): typical scales
  Eigen::VectorXd umax;        ///< max |u_j| of each measured input (at least 1e-12)
  /// max |u_j| of the command the baseline's simulation applies (at least
  /// 1e-12): the measured u in open loop; in closed loop the loop's simulated
  /// command, which an input nonlinearity of the extension acts on (the
  /// measured u also carries the controller's response to the noise, and
  /// can reach far beyond it).
  Eigen::VectorXd command_max;

  /// The command the baseline's simulation applies (see command_max).
  const Eigen::MatrixXd& command() const {
    return closed && before.fit.signals.u.rows() == m && before.fit.signals.u.cols() == N ? before.fit.signals.u
                                                                                          : ident.u;
  }

  /// Throws Cancelled when the cancel token is set.
  void check() const { check_cancel(cancel); }
  const std::string& out_name(Eigen::Index i) const { return ident.output_names.at(static_cast<size_t>(i)); }
  const std::string& in_name(Eigen::Index j) const { return ident.input_names.at(static_cast<size_t>(j)); }
};

/// A cause's fit: its candidates (none, one, or several) on the context's
/// identification data. Must not change anything but its result; may throw
/// Cancelled (call check() between expensive steps).
using CauseFit = std::vector<Candidate> (*)(const DiagnosisContext&);

/// A cause's probes on the context's data (the screening window).
using CauseProbes = std::vector<Probe> (*)(const DiagnosisContext&);

struct CauseEntry {
  Cause cause;
  const char* name;  ///< the docs/api.md name, to_string(cause)
  CauseFit fit;
  /// The parameters the extension adds for m inputs and q outputs (integer
  /// and grid-searched ones count as one): the degrees of freedom of the
  /// significance test and the parsimony tie-break of the ranking.
  int (*parameters)(int m, int q);
  /// The screen's probes; null: the cause is screened by `screen`, or else
  /// by its own fit on the screening window (a fit that is cheap there, or
  /// quits early).
  CauseProbes probes = nullptr;
  /// A direct screen: the p-value of the cause's trace in the context's
  /// baseline residual (core/diagnosis/screen.hpp); used when `probes` is null.
  double (*screen)(const DiagnosisContext&) = nullptr;
  /// The cause need not show in the first window (a change later in the
  /// record): it is screened on the last window of the identification data
  /// too, the smaller p-value kept (times 2).
  bool screen_last_window = false;
};

/// Every cause, in evaluation order (which is also the order of equally
/// ranked findings).
const std::vector<CauseEntry>& cause_table();

/// The entry of `cause`, or null (Cause::kNone).
const CauseEntry* find_cause(Cause cause);

std::vector<Candidate> fit_output_offset(const DiagnosisContext& c);
std::vector<Candidate> fit_input_offset(const DiagnosisContext& c);
std::vector<Candidate> fit_gain_error(const DiagnosisContext& c);
std::vector<Candidate> fit_input_delay(const DiagnosisContext& c);
std::vector<Candidate> fit_input_saturation(const DiagnosisContext& c);
std::vector<Candidate> fit_friction(const DiagnosisContext& c);
std::vector<Candidate> fit_time_variation(const DiagnosisContext& c);
std::vector<Candidate> fit_periodic_disturbance(const DiagnosisContext& c);
std::vector<Candidate> fit_missing_mode(const DiagnosisContext& c);
std::vector<Candidate> fit_output_saturation(const DiagnosisContext& c);
std::vector<Candidate> fit_dead_zone(const DiagnosisContext& c);

std::vector<Probe> probe_output_offset(const DiagnosisContext& c);
std::vector<Probe> probe_input_offset(const DiagnosisContext& c);
std::vector<Probe> probe_gain_error(const DiagnosisContext& c);
std::vector<Probe> probe_input_delay(const DiagnosisContext& c);
std::vector<Probe> probe_input_saturation(const DiagnosisContext& c);
std::vector<Probe> probe_dead_zone(const DiagnosisContext& c);
std::vector<Probe> probe_friction(const DiagnosisContext& c);
std::vector<Probe> probe_time_variation(const DiagnosisContext& c);
double screen_periodic_disturbance(const DiagnosisContext& c);
std::vector<Probe> probe_missing_mode(const DiagnosisContext& c);

}  // namespace loopid::diagnosis
