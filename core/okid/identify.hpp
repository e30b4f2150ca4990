#pragma once
/// \file identify.hpp
/// The identification pipeline (DESIGN.md): detrend → ARX (OKID or OCID) →
/// Markov recovery → ERA on the stacked [system, Kalman] sequence → F from the
/// controller Markov parameters → validation (and the prior model simulated
/// the same way).
///
/// Controller gain route (MATH.md "OCID"): F = −[W_1 … W_L][B, AB, …, A^{L−1}B]^+
/// by least squares with the realised A, B ("controller Markov least squares");
/// the joint realisation of [[Y Z],[W X]] (notes §8.3) is exact only when the
/// rig's estimator is the Kalman filter, so it is not the default.

#include <map>
#include <string>

#include "core/okid/arx.hpp"
#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/okid/era.hpp"
#include "core/okid/markov.hpp"
#include "core/okid/pem.hpp"
#include "core/model/state_space.hpp"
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
  Method method = Method::kAuto;  ///< auto: OCID when r or u_f is present, else OKID
  ArxOptions arx;                 ///< observer order p and least-squares settings
  EraOptions era;                 ///< model order and Hankel sizes
  bool detrend = true;            ///< remove channel means of the identification data
  bool estimate_feedthrough = true;  ///< estimate D (false: D = 0)
  /// OKID (open-loop data): refit B and D by least squares on the free-run
  /// simulation error with A and C from ERA (consistent without feedback).
  bool refit_input_matrices = true;
  /// Horizon L of controller Markov parameters used for F (0 = min(p, 2n+10)).
  int controller_horizon = 0;
  /// Refine (A, B, C, D, K) by minimising the one-step prediction error
  /// (core/okid/pem.hpp), starting from the ERA model; kept only when it lowers the
  /// cost. F is derived afterwards from the refined (A, B). Auto: for OCID
  /// (closed-loop data, where the prediction error is the consistent
  /// criterion) as on; for OKID (open-loop data, where B and D are first
  /// refitted to the simulation error) the refined model is kept only when it
  /// also lowers the simulation error on the identification data.
  Refinement refine = Refinement::kAuto;
  PemOptions pem;
  ValidationOptions validation;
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
  bool input_matrices_refit = false;  ///< B, D refitted to the simulation error (OKID)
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
  std::map<std::string, double> timings_ms;
};

/// Identifies a model from `identification`; validates it on `validation`
/// when given (the operating point of the identification data is removed from
/// it first: the models are linear about that point). `prior` and
/// `prior_controller` (either may be null) describe the analytical model and
/// the controller that ran; the given controller closes the loop in
/// closed-loop validation, else the identified one.
IdentifyResult identify(const Dataset& identification, const Dataset* validation, const IdentifyOptions& options,
                        const StateSpace* prior = nullptr, const Controller* prior_controller = nullptr,
                        const CancelToken* cancel = nullptr);

}  // namespace loopid
