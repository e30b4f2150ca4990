#pragma once
/// \file validate.hpp
/// Model validation on measured data:
///  - NRMSE fit 100·(1 − ‖y − ŷ‖/‖y − mean(y)‖) per output (`model_fit`);
///  - free-run (open loop) or closed-loop simulation with x0 by least squares;
///  - one-step prediction fit;
///  - residual auto-correlation and residual/input cross-correlation with the
///    95 % band 1.96/√N, Ljung–Box whiteness test and a cross-correlation
///    independence test (χ² p-values);
///  - modes.

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"

namespace loopid {

/// NRMSE fit per row of y (q×N). A constant measured channel gives −inf/NaN-free 0.
Eigen::VectorXd model_fit(const Eigen::MatrixXd& y, const Eigen::MatrixXd& yhat);

struct ResidualAnalysis {
  int max_lag = 0;
  double confidence_95 = 0.0;              ///< 1.96/√N
  Eigen::MatrixXd autocorrelation;         ///< q × (max_lag+1), lag 0..max_lag, normalised
  /// cross_correlation[i][j]: residual i vs input j, lags −max_lag..max_lag (2L+1)
  std::vector<std::vector<Eigen::VectorXd>> cross_correlation;
  Eigen::VectorXd whiteness_p_value;       ///< per output, Ljung–Box over lags 1..L
  Eigen::VectorXd independence_p_value;    ///< per output, over all inputs, lags 0..L
};

/// Correlation analysis of residuals e (q×N) against inputs u (m×N);
/// `cancel` (may be null) is polled between blocks of samples.
ResidualAnalysis analyze_residuals(const Eigen::MatrixXd& e, const Eigen::MatrixXd& u, int max_lag,
                                   const CancelToken* cancel = nullptr);

/// Upper-tail probability of the χ² distribution with `dof` degrees of freedom.
double chi_square_survival(double x, double dof);

enum class SimulationMode { kAuto, kOpenLoop, kClosedLoop };
const char* to_string(SimulationMode mode);

/// The words of a caller's simulation reasons (validation's by default): the
/// reasons read "the <noun> is stable: …", "the <noun> is unstable" +
/// `closing` + origin + " controller, driven by the measured reference r",
/// "the <noun> is unstable" + `no_loop`.
struct SimulationWording {
  std::string noun = "model";  ///< what is simulated
  std::string closing = " (or integrating) in open loop: the loop is closed with the ";
  std::string no_loop = " in open loop but no controller and reference are available: free run (expect divergence)";
  /// The message when closed loop is requested without a controller or r.
  std::string missing = "closed-loop simulation needs a controller (given or identified by OCID) and the reference r";
};

/// The simulation mode chosen, and why.
struct SimulationChoice {
  SimulationMode mode = SimulationMode::kOpenLoop;
  std::string reason;
  Status status = Status::kSuccess;  ///< kInvalidInput: closed loop requested without controller or r
  std::string message;               ///< wording.missing when status is kInvalidInput
};

/// The open/closed-loop choice of validation and diagnosis: kAuto gives open
/// loop for a `stable` model, closed loop when it is unstable and a
/// `controller` (non-null, non-empty) and the reference (`have_reference`)
/// are available, open loop otherwise; kClosedLoop needs both (else status
/// kInvalidInput); kOpenLoop is taken as requested.
SimulationChoice choose_simulation(SimulationMode requested, bool stable, const Controller* controller,
                                   bool have_reference, const SimulationWording& wording = SimulationWording());

struct ValidationOptions {
  SimulationMode simulation = SimulationMode::kAuto;
  int max_lag = 25;  ///< correlation lags (>= 1; at most N/4 are used)
  /// Weight of the control signal in the closed-loop x0 fit (0 = outputs
  /// only; finite, >= 0).
  double closed_loop_input_weight = 1.0;
  /// 0: on a long record (65 536 samples or more) the one-step prediction
  /// runs beside the simulation and the correlation sums on two threads;
  /// 1: this thread only (a busy service). The results are the same. >= 0.
  int threads = 0;

  /// Checks every field's range; `why` (may be null) gets the violations,
  /// e.g. "max_lag = 0, must be >= 1; ".
  bool is_valid(std::string* why) const;
};

struct ValidationResult {
  Status status = Status::kNotRun;
  std::string message;
  SimulationMode simulation = SimulationMode::kOpenLoop;
  std::string simulation_reason;    ///< why open or closed loop
  std::string controller_origin;    ///< controller used in closed loop
  Eigen::VectorXd fit_percent;              ///< per output
  Eigen::VectorXd prediction_fit_percent;   ///< per output (empty without K)
  Eigen::VectorXd input_fit_percent;        ///< per input (closed loop only)
  Eigen::VectorXd x0;
  Eigen::MatrixXd simulated_y;   ///< q×N
  Eigen::MatrixXd simulated_u;   ///< m×N (closed loop only)
  Eigen::MatrixXd predicted_y;   ///< q×N (with K)
  ResidualAnalysis residuals;    ///< of the one-step prediction errors (or simulation errors without K)
};

/// The simulation validate() runs, alone: in `mode` (open or closed loop,
/// as chosen by choose_simulation), x0 (and the controller state) fitted by
/// least squares as validate() fits them (`input_weight`: the closed-loop
/// weight of u). Closed loop needs a non-empty `controller` and r (or u, u_f)
/// in `data`.
struct SimulatedResponse {
  Eigen::VectorXd x0;
  Eigen::VectorXd xc0;  ///< the controller's initial state (closed loop, kStateSpace controller)
  Eigen::MatrixXd y;  ///< q×N
  Eigen::MatrixXd u;  ///< m×N (closed loop only)
  bool diverged = false;
};
SimulatedResponse simulate_as_validation(const StateSpace& model, const Dataset& data, const Controller* controller,
                                         SimulationMode mode, double input_weight, const CancelToken* cancel = nullptr);

/// Validates `model` on `data`. `controller` (may be null/empty) closes the
/// loop when the simulation is closed loop; it needs r (or u and u_f) in data.
/// `cancel` (may be null) is polled inside the simulations, the initial-state
/// fits and the correlation sums.
/// Status kInvalidInput (with the message) when `options` are invalid or a
/// closed loop is requested without controller or reference; throws
/// std::invalid_argument when the data's and the model's dimensions differ,
/// Cancelled when `cancel` is set.
ValidationResult validate(const StateSpace& model, const Dataset& data, const Controller* controller,
                          const ValidationOptions& options, const CancelToken* cancel = nullptr);

}  // namespace loopid
