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
  kOutputSaturation,
  kDeadZone,
};
/// The docs/api.md cause name ("missing_mode", ...).
const char* to_string(Cause cause);

/// The baseline plant with the parts a cause adds. Empty vectors mean "absent".
/// Per sample k (absolute index k + sample_offset for the time-dependent parts):
///   u_d,j = u_cmd,j(k − d_j)                                (d_j ≥ 0; zero before the start)
///   u_s   = clip(u_d + input_offset, −saturation, saturation)
///   u_z   = sign(u_s) max(|u_s| − dead_zone, 0)             (no dead zone: u_z = u_s)
///   u_a   = input_gain ∘ (u_z − friction ∘ sign(v(k)))     (∘ elementwise)
///   (with `input_noise`, `velocity_noise`, `output_noise`: the clips, the
///   dead zone and the sign replaced by their expectations under that noise)
///           ∘ change_ratio                                  (only for k ≥ change_sample)
///   x+    = A x + B u_a,  y = clip(C x + D u_a + output_offset + a_c cos(ω k) + a_s sin(ω k),
///                              output_low, output_high)
/// v(k) is the motion: the difference (C x)_j(k) − (C x)_j(k−1) of output
/// `velocity_output` j (or (C x)_j itself when `velocity_is_output`), or the
/// measured y_j(k) − y_j(k−h) when `velocity_measured` (h = `velocity_span`,
/// at least 1: a longer span averages the measurement noise; causal, so the
/// extension cannot predict the noise from later samples). The clipped y is
/// what a closed loop's controller sees.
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
  int velocity_span = 0;  ///< h of the measured difference y(k) − y(k−h); 0 acts as 1
  /// Dead-zone half-width per input (size m; empty = none).
  Eigen::VectorXd dead_zone;
  /// Output clipping range per output (size q each; −inf / +inf where a side
  /// does not clip; empty = none).
  Eigen::VectorXd output_low, output_high;
  Eigen::Index change_sample = -1;
  double disturbance_omega = 0.0;  ///< rad/sample; 0 = no disturbance
  Eigen::MatrixXd disturbance_amplitude;  ///< q×2 (cos, sin) on the identification data
  /// Use `disturbance_amplitude` as known (data continuing the identification
  /// record: a disturbance independent of the input keeps its phase) instead
  /// of estimating the coefficients with x0.
  bool disturbance_known = false;
  /// The noise at a nonlinearity's input that the simulation does not carry
  /// (core/diagnosis/noise_expectation.hpp): the simulation applies each
  /// nonlinearity's expectation under Gaussian noise of this standard
  /// deviation, the mean of what the data's nonlinearity gives. `input_noise`
  /// per input at the saturation and dead zone (the command's, in closed-loop
  /// simulation), `velocity_noise` at the friction's sign of the motion,
  /// `output_noise` per output before the sensor's clip. Empty or 0: none.
  Eigen::VectorXd input_noise, output_noise;
  double velocity_noise = 0.0;

  bool is_linear() const {
    return saturation.size() == 0 && friction.size() == 0 && dead_zone.size() == 0 && output_low.size() == 0;
  }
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

/// The baseline plant as the diagnosis simulates it, and every cause extends
/// it: `baseline` without K and F.
ExtendedModel baseline_extension(const StateSpace& baseline);

/// Fits z0 (see simulate_extended) by least squares and returns the fits.
/// `x0_at_rest` fixes the plant and controller state at zero (the
/// disturbance coefficients are still fitted). `cancel` (may be null) is
/// polled inside the simulations and the initial-state columns.
ExtendedFit evaluate_extended(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                              Eigen::Index sample_offset, bool x0_at_rest = false,
                              const CancelToken* cancel = nullptr);

struct DiagnosisOptions {
  /// Simulation of the baseline: auto = open loop for a stable baseline
  /// (unless, on closed-loop data with a controller and r, its closed-loop
  /// simulation fits the identification outputs 10 points better: the
  /// measured u then carries the loop's response to the disturbances),
  /// closed loop (needs a controller and r) otherwise.
  SimulationMode simulation = SimulationMode::kAuto;
  int max_delay = 25;            ///< largest input delay tried [samples], >= 0 (at most N/4 − 1 are)
  /// Change-time candidates on the identification record, >= 1 (fewer than 4 act as 4).
  int change_grid = 24;
  /// A confirmed finding must also gain more than this many fit-percent
  /// points on the validation data (the held-out test decides; this is an
  /// extra floor, 0 = any positive gain); finite, >= 0.
  double min_gain_percent = 0.0;
  /// A finding counts only when it is significant on the identification
  /// data: the matched-filter statistic S of the whitened baseline residual
  /// along the change the extension makes, S² as χ² with the extension's
  /// parameter count as degrees of freedom, the p-value multiplied by the
  /// alternatives the fit searched (docs/diagnosis.md). In (0, 1].
  double max_p_value = 1e-3;
  /// Level of the held-out test on the validation data (one-sided): a
  /// finding significant on the identification data is confirmed when the
  /// validation data show the change it predicts at p <= this level, kept as
  /// unconfirmed when they cannot show it (see Finding::status), and dropped
  /// when they could and do not. In (0, 0.5].
  double held_out_level = 1e-3;
  /// An unconfirmed finding rests on the identification data alone: it must
  /// also remove at least this share of the baseline's identification cost
  /// (a material effect, not a significant sliver of coloured noise). In [0, 1).
  double min_unconfirmed_reduction = 0.02;
  int max_lag = 25;              ///< residual correlation lags in the evidence, >= 1
  int max_iterations = 30;       ///< Levenberg–Marquardt iterations per candidate, >= 1
  /// The validation data continue the identification record (a holdout):
  /// a periodic disturbance keeps its fitted amplitude and phase there. False
  /// for a separate validation file (its coefficients are then estimated like x0).
  bool validation_continues = true;
  /// Screening of long records: when the identification data have more than
  /// this many samples, every cause is first tested on their first
  /// `screen_samples` samples by a cheap test (small probes of the cause, a
  /// periodogram test of the line, or its own fit there:
  /// core/diagnosis/screen.hpp), and only the causes that pass at
  /// `screen_level` are fitted and tested on the whole data. 0 = no
  /// screening (every cause fitted on the whole data); else >= 500.
  Eigen::Index screen_samples = 5000;
  /// Level of the screen: a cause whose screen p-value exceeds it is not
  /// fitted. In (0, 1].
  double screen_level = 0.01;

  /// Checks every field's range; `why` (may be null) gets the violations,
  /// e.g. "max_delay = -1, must be >= 0; ".
  bool is_valid(std::string* why) const;
};

/// A 95 % interval of a parameter, per entry (input, output, ...).
struct ParameterInterval {
  std::vector<double> low, high;
  /// For an integer parameter (a delay, a change sample): per entry the
  /// values in the 95 % set; low/high are their extremes. Empty otherwise.
  std::vector<std::vector<double>> sets;
  /// How it was obtained ("Fisher information of the whitened simulation
  /// error", "profile of the simulation-error cost").
  std::string method;
};

enum class FindingStatus {
  kConfirmed,    ///< significant on the identification data and on the held-out data
  kUnconfirmed,  ///< significant on the identification data; the validation data cannot test it
};
/// "confirmed" or "unconfirmed".
const char* to_string(FindingStatus status);

struct Finding {
  Cause cause = Cause::kNone;
  /// The alternatives its fit searched (Candidate::search_multiplicity).
  double search_multiplicity = 1.0;
  FindingStatus status = FindingStatus::kConfirmed;
  /// Why a finding is unconfirmed (empty when confirmed).
  std::string status_reason;
  /// The held-out test on the validation data (p-value, and its text).
  double held_out_p_value = 1.0;
  std::string held_out;
  /// The validation data can show the change the extension predicts (the
  /// held-out test has at least even odds of seeing it).
  bool held_out_testable = false;
  /// What the validation record lacks to test this cause (from the cause's
  /// fit, e.g. "the commanded |u1| stays below the limit"); may be empty.
  std::string untestable_detail;
  /// A 95 % interval per numeric parameter (the keys of `parameters`).
  std::map<std::string, ParameterInterval> parameter_intervals;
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
  /// 1 − identification_cost / the baseline's: the share of the
  /// identification residual the extension removes.
  double identification_reduction = 0.0;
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
  /// The screen of a long record (DiagnosisOptions::screen_samples): per
  /// cause its p-value on the screening window and whether it was fitted.
  struct Screened {
    Cause cause = Cause::kNone;
    double p_value = 1.0;
    bool passed = true;
    std::string test;  ///< how it was screened ("probes", "residual" or "fit")
    bool last_window = false;  ///< screened on the last window too (CauseEntry::screen_last_window)
  };
  std::vector<Screened> screening;  ///< empty: no screen (every cause fitted)
  Eigen::Index screen_samples = 0;  ///< the screening window's length (0: none)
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
