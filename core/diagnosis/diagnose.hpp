#pragma once
/// \file diagnose.hpp
/// Diagnosis (docs/api.md "Diagnosis"): what the baseline model's simulation gets
/// wrong, which effect explains it, the baseline extended by that effect, and
/// the fit gained on validation data.
///
/// One mechanism serves every cause: an `ExtendedModel` is the baseline plant
/// with optional parts (an added mode, an input delay, input/output offsets, an
/// input gain, a static saturation, Coulomb friction, a gain change at a
/// sample, a sinusoidal output disturbance), and `simulate_extended` runs it
/// exactly as validation runs the baseline — open loop on the measured u, or
/// closed loop with the controller on r. Each candidate cause is a
/// parameterisation θ ↦ ExtendedModel, fitted on the identification data by
/// minimising the simulation error (initial state by least squares inside,
/// Levenberg–Marquardt over θ, grids for the integer parameters), then
/// evaluated on the validation data. Residual analysis (mean, lagged
/// cross-correlation with u, periodogram lines, windowed gains, amplitude and
/// velocity dependence) provides the starting values and the evidence.
///
/// Signals are channel-major (core/model/dataset.hpp). Frequencies of modes and
/// disturbances are reported in Hz with the data's dt.
///
/// The package (internal headers are for its own files): extended_model.cpp
/// (ExtendedModel::linear_model, simulate_extended), evaluation.hpp/.cpp
/// (initial state by least squares, the cost, evaluate_extended),
/// family.hpp/.cpp (the Levenberg–Marquardt fit of a family θ ↦ model),
/// residuals.hpp/.cpp (residual analysis, the significance test),
/// causes.hpp (the context and contract of a cause), causes.cpp (the table of
/// causes), causes/<name>.cpp (one fit per cause), diagnose.cpp (the baseline,
/// the loop over the table, the ranking). docs/adding-a-cause.md explains how
/// a cause is added.

#include <Eigen/Dense>
#include <map>
#include <string>
#include <vector>

#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"
#include "core/okid/validate.hpp"

namespace loopid {

enum class Cause {
  kNone,
  kMissingMode,
  kInputDelay,
  kOutputOffset,
  kInputOffset,
  kGainError,
  kInputSaturation,
  kFriction,
  kTimeVariation,
  kPeriodicDisturbance,
};
/// The docs/api.md cause name ("missing_mode", ...).
const char* to_string(Cause cause);

/// The baseline plant with the parts a cause adds. Empty vectors mean "absent".
/// Per sample k (absolute index k + sample_offset for the time-dependent parts):
///   u_d,j = u_cmd,j(k − d_j)                                (d_j ≥ 0; zero before the start)
///   u_s   = clip(u_d + input_offset, −saturation, saturation)
///   u_a   = input_gain ∘ (u_s − friction ∘ sign(v(k)))     (∘ elementwise)
///           ∘ change_ratio                                  (only for k ≥ change_sample)
///   x+    = A x + B u_a,  y = C x + D u_a + output_offset + a_c cos(ω k) + a_s sin(ω k)
/// v(k) is the motion: the difference (C x)_j(k) − (C x)_j(k−1) of output
/// `velocity_output` j (or (C x)_j itself when `velocity_is_output`), or the
/// measured y_j(k) − y_j(k−1) when `velocity_measured`.
/// The disturbance coefficients a_c, a_s are the state of an undamped
/// oscillator at ω: like x0 they are estimated by least squares on each
/// dataset; `disturbance_amplitude` reports the ones of the identification data.
struct ExtendedModel {
  StateSpace plant;
  /// Input delay d_j [samples] of every input, unless `input_delays` is set.
  int delay = 0;
  /// One delay per input (size m), replacing `delay` when set: actuators with
  /// different dead times. `delay` is then kept at their minimum.
  Eigen::VectorXi input_delays;
  Eigen::VectorXd input_offset, output_offset, saturation, friction, input_gain, change_ratio;
  int velocity_output = -1;
  bool velocity_is_output = false;
  /// The motion from the measured output (its sample difference) instead of
  /// the simulated one: with process noise the simulated motion's sign is
  /// often wrong at low speed, the measured one is what the rig had.
  bool velocity_measured = false;
  Eigen::Index change_sample = -1;
  double disturbance_omega = 0.0;  ///< rad/sample; 0 = no disturbance
  Eigen::MatrixXd disturbance_amplitude;  ///< q×2 (cos, sin) on the identification data
  /// Use `disturbance_amplitude` as known (data continuing the identification
  /// record: a disturbance independent of the input keeps its phase) instead
  /// of estimating the coefficients with x0.
  bool disturbance_known = false;

  bool is_linear() const { return saturation.size() == 0 && friction.size() == 0; }
  /// d_j: the delay of input j.
  int input_delay(Eigen::Index j) const {
    return j < input_delays.size() ? input_delays(j) : delay;
  }
  /// The delays differ between the inputs.
  bool per_input_delay() const { return input_delays.size() > 1 && input_delays.maxCoeff() != input_delays.minCoeff(); }
  /// The linear time-invariant part as one state-space model: the plant with
  /// the delay as shift-register states and the input gain folded into B and D
  /// (offsets, saturation, friction, the change and the disturbance are
  /// reported beside it).
  StateSpace linear_model() const;
};

/// Simulated measured outputs and plant inputs (commanded u in closed loop,
/// the measured u in open loop).
struct ExtendedSignals {
  Eigen::MatrixXd y, u;
  bool diverged = false;
};

/// Runs `model` on `data`: open loop on data.u when `controller` is null, else
/// closed loop with `controller` driven by data's reference. `z0` = [x0; xc0]
/// (plant then kStateSpace-controller state) followed, when the model has a
/// disturbance, by its 2q oscillator coefficients; empty = zero.
/// `sample_offset` is the absolute index of data's first sample. `cancel`
/// (may be null) is polled inside the sample loop (throws Cancelled).
ExtendedSignals simulate_extended(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                                  const Eigen::VectorXd& z0, Eigen::Index sample_offset,
                                  const CancelToken* cancel = nullptr);

/// A model's simulation on a dataset, initial state by least squares.
struct ExtendedFit {
  Eigen::VectorXd z0;
  ExtendedSignals signals;
  Eigen::VectorXd fit_percent;        ///< per output
  Eigen::VectorXd input_fit_percent;  ///< per input (closed loop)
  double cost = 0.0;  ///< Σ of squared scaled errors (outputs, and inputs in closed loop)
};

/// Fits z0 (see simulate_extended) by least squares and returns the fits.
/// `x0_at_rest` fixes the plant and controller state at zero (the
/// disturbance coefficients are still fitted). `cancel` (may be null) is
/// polled inside the simulations and the initial-state columns.
ExtendedFit evaluate_extended(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                              Eigen::Index sample_offset, bool x0_at_rest = false,
                              const CancelToken* cancel = nullptr);

struct DiagnosisOptions {
  /// Simulation of the baseline (as validation): auto = open loop for a stable
  /// baseline, closed loop (needs a controller and r) otherwise.
  SimulationMode simulation = SimulationMode::kAuto;
  int max_delay = 25;            ///< largest input delay tried [samples], >= 0 (at most N/4 − 1 are)
  /// Change-time candidates on the identification record, >= 1 (fewer than 4 act as 4).
  int change_grid = 24;
  double min_gain_percent = 1.0; ///< a finding below this gain does not count (docs/api.md); finite, >= 0
  /// A finding counts only when its cost reduction on the identification data
  /// is significant: p-value of χ² = ΔJ·N/(τ·J) with the extension's
  /// parameter count as degrees of freedom (τ: the residual's correlation
  /// time). Guards against gains fitted to coloured noise, e.g. in
  /// closed-loop simulations where the noise dominates the residual. In (0, 1].
  double max_p_value = 1e-3;
  int max_lag = 25;              ///< residual correlation lags in the evidence, >= 1
  int max_iterations = 30;       ///< Levenberg–Marquardt iterations per candidate, >= 1
  /// The validation data continue the identification record (a holdout):
  /// a periodic disturbance keeps its fitted amplitude and phase there. False
  /// for a separate validation file (its coefficients are then estimated like x0).
  bool validation_continues = true;

  /// Checks every field's range; `why` (may be null) gets the violations,
  /// e.g. "max_delay = -1, must be >= 0; ".
  bool is_valid(std::string* why) const;
};

struct Finding {
  Cause cause = Cause::kNone;
  double score = 0.0;   ///< fraction of the baseline's validation error the extension removes, in [0, 1]
  std::string evidence;
  std::map<std::string, std::vector<double>> parameters;
  /// For `friction`: which motion ("y1 difference"); empty otherwise.
  std::string velocity_from;
  Eigen::VectorXd fit_percent_after, input_fit_percent_after;
  /// Per output: the output fit gain, or in closed loop the larger of it and
  /// the input fit gain (docs/api.md).
  Eigen::VectorXd gain_percent;
  double rank_gain = 0.0;        ///< mean of gain_percent: the ranking key
  double identification_cost = 0.0;  ///< scaled SSE on the identification data
  /// Significance of the cost reduction on the identification data (see
  /// DiagnosisOptions::max_p_value) and its description for the evidence.
  double p_value = 1.0;
  std::string significance;
  ExtendedModel model;
};

struct DiagnosisResult {
  Status status = Status::kNotRun;
  std::string message;
  std::string baseline;             ///< "prior" or "identified"
  SimulationMode simulation = SimulationMode::kOpenLoop;
  std::string simulation_reason;
  Eigen::VectorXd fit_percent_before, input_fit_percent_before;
  std::vector<Finding> findings;    ///< best first; `none` alone when nothing gains
  ExtendedModel extended_model;     ///< the best finding's model (the baseline for `none`)
  Eigen::VectorXd fit_percent_after, input_fit_percent_after;
  std::string residual_summary;     ///< whiteness, independence, mean of the baseline residual
};

/// Diagnoses `baseline`: which cause of the vocabulary (Cause) explains what
/// its simulation gets wrong.
///
/// The baseline is simulated as validation simulates a model (open or closed
/// loop, see DiagnosisOptions::simulation) with its initial state fitted by
/// least squares; the cost is J = Σ of squared errors of the outputs (and, in
/// closed loop, the inputs), each channel scaled by 1/std of its measurement.
/// For every cause an extension of the baseline is fitted on
/// `identification` by minimising J, then simulated on `validation`. A
/// finding counts when its gain on the validation data is at least
/// `options.min_gain_percent` fit-percent points and its cost reduction on
/// the identification data has p <= `options.max_p_value`; findings are
/// ranked by gain, the one with fewer parameters first among near ties.
///
/// \param baseline      the model to diagnose (order n, m inputs, q outputs): the
///                      prior model, or the identified model as a deviation model
///                      (then pass the data with the operating point removed).
///                      Its Kalman gain K and F are ignored.
/// \param baseline_name reported as DiagnosisResult::baseline ("prior" or "identified").
/// \param identification the data extensions are fitted on (m inputs, q outputs;
///                      channel names filled, e.g. by Dataset::fill_default_names).
/// \param validation    the data gains are measured on (same channels).
/// \param validation_offset the absolute index of validation's first sample (the
///                      identification length for a holdout): time-dependent parts
///                      (a change time, a disturbance's phase) run on.
/// \param controller    (may be null) closes the loop in closed-loop simulation,
///                      driven by the reference of both datasets.
/// \param identified    (may be null) the model identified from the same data: its
///                      modes that the baseline lacks seed `missing_mode`.
/// \param options       see DiagnosisOptions.
/// \param cancel        (may be null) polled between and inside the candidate
///                      fits (their simulations, initial-state columns and
///                      Jacobians) and the residual analyses.
/// \return status kSuccess with the findings (best first; `none` alone when
///         nothing counts), the fits before and after on the validation data,
///         the extended model of the best finding, the simulation mode and its
///         reason, and the baseline residual's summary. Failure statuses:
///         kInvalidInput when `options` are invalid (`message` names the field
///         and its value) or when closed loop is requested without a
///         controller or without the reference r in both datasets.
/// \throws Cancelled when `cancel` is set (at the next checkpoint).
/// \throws std::invalid_argument when `baseline` or a dataset is inconsistent
///         (StateSpace::check_consistent, Dataset::check_consistent) or their
///         input/output counts differ.
DiagnosisResult diagnose(const StateSpace& baseline, const std::string& baseline_name, const Dataset& identification,
                         const Dataset& validation, Eigen::Index validation_offset, const Controller* controller,
                         const StateSpace* identified, const DiagnosisOptions& options,
                         const CancelToken* cancel = nullptr);

}  // namespace loopid
