#pragma once
/// \file simulate.hpp
/// Simulation of identified or given models (channel-major signals, see
/// dataset.hpp):
///  - free run  x+ = A x + B u, y = C x + D u from x0;
///  - one-step Kalman predictor x̂+ = A x̂ + B u + K (y − C x̂ − D u), ŷ = C x̂ + D u;
///  - closed loop with a `Controller` driven by the reference r
///    (plant and controller updated together; an algebraic loop through D and
///    the controller's y-feedthrough is solved exactly);
///  - step responses.
/// Every function takes an optional cancellation token (may be null) and
/// polls it inside its loops (CancelPoller: at most kBudget work units apart);
/// a set token throws Cancelled.
/// Initial states are estimated by linear least squares: every response is
/// affine in x0, so the regressor is built from n free responses. When those
/// decay (stable free-run, predictor or closed-loop dynamics) only the samples
/// before they fall below 1e-13 of their peak enter the fit (the rest change
/// it by less than rounding), so the cost and memory of the fit do not grow
/// with the record length; unstable or marginal dynamics use every sample.

#include <Eigen/Dense>

#include "core/model/controller.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"

namespace loopid {

/// Free-run output q×N for input u (m×N) from x0 (empty = zero).
Eigen::MatrixXd simulate(const StateSpace& model, const Eigen::MatrixXd& u,
                         const Eigen::VectorXd& x0 = Eigen::VectorXd(), const CancelToken* cancel = nullptr);

/// One-step-ahead predicted output q×N (needs model.K; K empty = free run).
Eigen::MatrixXd predict(const StateSpace& model, const Eigen::MatrixXd& u, const Eigen::MatrixXd& y,
                        const Eigen::VectorXd& x0 = Eigen::VectorXd(), const CancelToken* cancel = nullptr);

struct ClosedLoopSignals {
  Eigen::MatrixXd y;  ///< q×N simulated plant output
  Eigen::MatrixXd u;  ///< m×N simulated plant input (controller output)
  bool diverged = false;  ///< non-finite or > 1e12 values appeared
};

/// Closed loop of `plant` and `controller` driven by r (m×N), plant state
/// from x0 (empty = zero), controller state from zero. `input_disturbance`
/// (m×N or empty) is added to u before it reaches the plant (not seen by the
/// controller's u history, which is the commanded u).
/// `xc0` (empty = zero) is the initial state of a kStateSpace controller.
ClosedLoopSignals simulate_closed_loop(const StateSpace& plant, const Controller& controller,
                                       const Eigen::MatrixXd& r, const Eigen::VectorXd& x0 = Eigen::VectorXd(),
                                       const Eigen::VectorXd& xc0 = Eigen::VectorXd(),
                                       const CancelToken* cancel = nullptr);

/// The work units (CancelPoller) of one sample of a closed-loop simulation
/// of an n-state plant with m inputs and q outputs and `controller` (empty:
/// the plant alone).
double closed_loop_step_units(Eigen::Index n, Eigen::Index m, Eigen::Index q, const Controller& controller);

/// Free responses C A^k e_j, k = 0..samples−1, one q×samples matrix per state j.
/// O(samples·n³): the product A·A^k is split into column blocks with a
/// checkpoint between them when one product alone exceeds the poll budget
/// (the same numbers: each column of a product is computed the same way).
std::vector<Eigen::MatrixXd> free_responses(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, Eigen::Index samples,
                                            const CancelToken* cancel = nullptr);

/// Number of leading samples (≤ samples) the x0 least squares uses for free
/// responses C A^k: the first K after which every column of C A^k has stayed
/// below 1e-13 of its peak for max(n, 1) samples when ρ(A) < 1, else `samples`.
Eigen::Index initial_state_samples(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, Eigen::Index samples,
                                   const CancelToken* cancel = nullptr);

/// Least-squares x0 for the free run (minimises ‖y − simulate(u, x0)‖).
Eigen::VectorXd estimate_initial_state(const StateSpace& model, const Eigen::MatrixXd& u,
                                       const Eigen::MatrixXd& y, const CancelToken* cancel = nullptr);
/// Least-squares x0 for the one-step predictor.
Eigen::VectorXd estimate_initial_state_predictor(const StateSpace& model, const Eigen::MatrixXd& u,
                                                 const Eigen::MatrixXd& y, const CancelToken* cancel = nullptr);
/// Least-squares initial state for the closed loop, fitting outputs y (and,
/// with weight `input_weight` after scaling each channel by its standard
/// deviation, the measured u). Returns [x0; xc0] for a kStateSpace controller
/// (plant and controller states), x0 alone for a kArx controller (whose
/// history starts at zero).
Eigen::VectorXd estimate_initial_state_closed_loop(const StateSpace& plant, const Controller& controller,
                                                   const Eigen::MatrixXd& r, const Eigen::MatrixXd& y,
                                                   const Eigen::MatrixXd& u, double input_weight = 0.0,
                                                   const CancelToken* cancel = nullptr);

/// Unit step response on each input in turn: result[j] is q×steps (input j).
std::vector<Eigen::MatrixXd> step_response(const StateSpace& model, int steps, const CancelToken* cancel = nullptr);
/// Closed-loop unit step on each reference: result[j] is q×steps.
std::vector<Eigen::MatrixXd> closed_loop_step_response(const StateSpace& plant, const Controller& controller,
                                                       int steps, const CancelToken* cancel = nullptr);

}  // namespace loopid
