#pragma once
/// \file identify.hpp
/// The identification pipeline (docs/architecture.md): detrend → ARX (OKID or OCID) →
/// Markov recovery → ERA on the stacked [system, Kalman] sequence → (OKID) B,
/// D refitted to the simulation error → prediction-error refinement → F from
/// the controller Markov parameters → validation (and the prior model
/// simulated the same way). The stages run in the skeleton of
/// core/okid/pipeline.hpp.
///
/// Controller gain route (docs/math.md "OCID"): F = −[W_1 … W_L][B, AB, …, A^{L−1}B]^+
/// by least squares with the realised A, B ("controller Markov least squares");
/// the joint realisation of [[Y Z],[W X]] (notes §8.3) is exact only when the
/// rig's estimator is the Kalman filter, so it is not the default.

#include <map>
#include <functional>
#include <string>

#include "core/okid/arx.hpp"
#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/okid/era.hpp"
#include "core/okid/markov.hpp"
#include "core/okid/pem.hpp"
#include "core/model/state_space.hpp"
#include "core/okid/uncertainty.hpp"
#include "core/okid/validate.hpp"

namespace loopid {

/// kRecursive and kFrequency are run by `identify_recursive` (core/methods/recursive.hpp)
/// and `identify_frequency_data` (core/methods/frequency.hpp); `identify` runs the ARX
/// chain (auto, okid, ocid).
enum class Method { kAuto, kOkid, kOcid, kRecursive, kFrequency };
const char* to_string(Method method);
/// "auto", "okid", "ocid", "recursive", "frequency" → the method; false when unknown.
bool parse_method(const std::string& name, Method* method);

/// Whether identify() refines the ERA model by prediction-error minimisation.
enum class Refinement { kAuto, kOn, kOff };
const char* to_string(Refinement r);
/// "auto", "on", "off"; false for anything else.
bool parse_refinement(const std::string& name, Refinement* r);

struct IdentifyOptions {
  /// auto: OCID when r or u_f is present, else OKID. identify() runs auto,
  /// okid and ocid (recursive and frequency have their own entry points).
  Method method = Method::kAuto;
  /// Observer order p and least-squares settings (`feedback_regression` is
  /// set by the method).
  ArxOptions arx;
  EraOptions era;                 ///< model order and Hankel sizes
  bool detrend = true;            ///< remove channel means of the identification data
  /// Estimate the feedthrough D. The one switch for every stage: the ARX u(k)
  /// term, the B/D refit and the refinement. false: D = 0 exactly throughout.
  bool estimate_feedthrough = true;
  /// OKID (open-loop data): refit B and D (D only with estimate_feedthrough)
  /// by least squares on the free-run simulation error with A and C from ERA
  /// (consistent without feedback); again after the refinement when it is applied.
  bool refit_input_matrices = true;
  /// Horizon L of controller Markov parameters used for F (0 = min(p, 2n+10));
  /// at least ceil(n/m), at most the Markov parameters estimated. >= 0.
  int controller_horizon = 0;
  /// Refine (A, B, C, D, K) by minimising the one-step prediction error
  /// (core/okid/pem.hpp), starting from the ERA model; kept only when it lowers the
  /// cost. F is derived afterwards from the refined (A, B). Auto: for OCID
  /// (closed-loop data, where the prediction error is the consistent
  /// criterion) as on; for OKID (open-loop data, where B and D are first
  /// refitted to the simulation error) the refined model is kept only when it
  /// also lowers the simulation error on the identification data.
  Refinement refine = Refinement::kAuto;
  PemOptions pem;                 ///< settings of the refinement
  ValidationOptions validation;   ///< validation of the identified and the prior model
  UncertaintyOptions uncertainty; ///< the model's covariance and its propagation (core/okid/uncertainty.hpp)
  /// Told the name of each stage as it starts (the timers' names: detrend,
  /// arx, markov, era, refine, validation; recursive, welch, ssfd, ... for the
  /// other methods); empty: nobody listens. For progress reports: it runs on
  /// the identification's thread and must be quick.
  std::function<void(const std::string& stage)> on_stage;
  /// True when every field is in its range, the nested options included;
  /// otherwise `why` (may be null) gets one message per violation, nested
  /// ones under their field's name ("arx.markov_order = -3, must be >= 0"),
  /// joined by "; ".
  bool is_valid(std::string* why) const;
};

struct IdentifyResult {
  Status status = Status::kNotRun;
  std::string message;
  Method method = Method::kAuto;   ///< method actually used
  std::string method_reason;
  StateSpace model;                ///< A, B, C, D, K (+ F for OCID)
  DetrendInfo detrend;             ///< means removed from the identification data
  /// Equilibrium of the identification data (u0, y0, r0, uf0 in the `*_mean`
  /// fields): the channel means corrected by the constant term of the affine
  /// ARX, y0 = ȳ + (I − Σβ_i)^{−1} c_y (and, for OCID, r0 = r̄ − (Σc_i (y0 − ȳ) + c_f)).
  /// Every model is validated as a deviation model about this point:
  /// y − y0 = G (u − u0).
  DetrendInfo operating_point;
  ArxResult arx;
  MarkovParameters markov;
  EraResult era;          ///< realisation of [Y_k Z_k] (A, B, K, C) at the chosen order
  /// ERA of the system Markov parameters Y_k alone: its Hankel singular values
  /// (`hankel_singular_values` of the result) choose the order.
  EraResult era_system;
  /// B (and D) of the ERA model refitted to the simulation error (OKID; the
  /// refit after the refinement is noted in `refinement.message`).
  bool input_matrices_refit = false;
  PemResult refinement;            ///< prediction-error refinement (status kNotRun when off)
  std::string controller_route;    ///< how F was obtained
  double controller_fit_residual = 0.0;  ///< relative LS residual of W_k = −F A^{k−1} B
  Controller identified_controller;  ///< OCID feedback regression as a controller
  std::vector<Mode> modes;
  bool has_validation = false;
  ValidationResult validation;     ///< identified model on the validation data
  bool has_prior = false;
  ValidationResult prior_validation;  ///< prior model on the same data, same way
  /// Unit step responses (identified, prior) used when no validation data exist.
  std::vector<Eigen::MatrixXd> step_identified, step_prior;
  bool step_closed_loop = false;
  /// How far to trust the model: covariance, bands, the order's confidence.
  ModelUncertainty uncertainty;
  std::map<std::string, double> timings_ms;
  /// What the user must know about a successful result (core/model/status.hpp
  /// `ResultWarning`): the method's assumptions the data do not meet
  /// (`check_assumptions` of core/okid/pipeline.hpp), a frequency grid too
  /// coarse for a mode. Empty when nothing was found.
  std::vector<ResultWarning> warnings;
};

/// Identifies a model from `identification` by the OKID/OCID chain: channel
/// means → ARX (with the feedback regression for OCID) → operating point →
/// Markov parameters → ERA (with an automatic p, run again with p raised to
/// the floor the predictor A − KC sets, at most twice) → OKID: B, D refitted
/// to the simulation error → prediction-error refinement → OCID: F from the
/// controller Markov parameters → validation.
///
/// \param identification  u, y (and r or u_f for OCID), physical signals.
/// \param validation      validated on when given (may be null): the
///                        operating point of the identification data is
///                        removed from it first (the models are linear about
///                        that point). Without it, the step responses.
/// \param options         the method and the settings of every stage.
/// \param prior           the analytical model, validated the same way (may be null).
/// \param prior_controller the controller that ran (may be null): it closes
///                        the loop in closed-loop validation, else the
///                        identified one.
/// \param cancel          polled between and inside the stages (may be null).
/// \return the model and the record of every stage (`arx`, `markov`, `era`,
///         `refinement`, `validation`, `timings_ms`). status:
///  - kSuccess;
///  - kInvalidInput: `options` invalid (the message of `is_valid`), method
///    recursive or frequency, ocid without r or u_f, or the ARX's or ERA's
///    kInvalidInput;
///  - kNoExcitation, kNotEnoughData, kRankDeficient: from the ARX (`fit_arx`);
///  - kNotEnoughData, kUnstable, kRankDeficient: from the ERA (`era`);
///  - kCancelled: `cancel` was set.
/// The refinement's own outcome is in `refinement.status` (never the
/// result's); validation failures are in `validation.status`.
/// \throws std::invalid_argument when a dataset is inconsistent, or the
///         prior or the validation data do not match the identification data
///         in channels (or the prior in dt).
IdentifyResult identify(const Dataset& identification, const Dataset* validation, const IdentifyOptions& options,
                        const StateSpace* prior = nullptr, const Controller* prior_controller = nullptr,
                        const CancelToken* cancel = nullptr);

}  // namespace loopid
