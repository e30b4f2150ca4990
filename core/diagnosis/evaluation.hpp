#pragma once
/// \file evaluation.hpp
/// Internal to core/diagnosis: the simulation error of an ExtendedModel on a
/// dataset with its initial state fitted by least squares (the cost every
/// candidate is fitted and ranked by), and the pieces it is built from.
///
/// Cost J = ‖W (z − ẑ)‖² over the stacked signals z = [y; u] (u only in
/// closed loop), W the diagonal of 1/std of each measured channel, ẑ the
/// simulation from z0 = argmin J (see simulate_extended for z0's layout).

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <vector>

#include "core/diagnosis/diagnose.hpp"

namespace loopid::diagnosis {

constexpr double kInf = std::numeric_limits<double>::infinity();

inline double sign(double v) { return v > 0 ? 1.0 : (v < 0 ? -1.0 : 0.0); }

/// Population standard deviation of a row.
inline double channel_std(const Eigen::RowVectorXd& s) {
  const double mu = s.mean();
  return std::sqrt((s.array() - mu).square().mean());
}

/// States of a controller that are part of z0 (those of a kStateSpace controller).
inline Eigen::Index controller_states(const Controller* c) {
  return (c != nullptr && c->form == Controller::Form::kStateSpace) ? c->order() : 0;
}

/// The disturbance coefficients are part of the initial state z0.
inline bool has_disturbance(const ExtendedModel& m) { return m.disturbance_omega > 0 && !m.disturbance_known; }

/// Scaled, stacked signals: y rows scaled by 1/std(measured y), then (closed
/// loop) u rows by 1/std(measured u).
struct Scaling {
  Eigen::VectorXd sy, su;
  bool with_u = false;
  Scaling(const Dataset& d, bool closed);
  /// [sy ∘ y; su ∘ u] flattened column-major (sample by sample).
  Eigen::VectorXd stack(const Eigen::MatrixXd& y, const Eigen::MatrixXd& u) const;
};

struct Evaluation {
  ExtendedFit fit;
  Eigen::VectorXd residual;  ///< scaled stacked target − simulation
};

/// Plant and controller columns of the initial-state regressor, computed once
/// for a family (its linear part changes little with θ; used for the fit only,
/// the reported validation fits use the exact columns).
struct StateBasis {
  Eigen::MatrixXd Phi;
  Eigen::Index states = -1;
};

/// The basis of `model` on `data` (`offset`: absolute index of its first sample).
StateBasis state_basis(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                       Eigen::Index offset, const CancelToken* cancel = nullptr);

/// The fit of `model` on `data`: z0 by least squares (the plant and controller
/// part fixed at zero when `at_rest`; taken from `basis` when it matches), the
/// simulation from it, cost and residual. A diverging or non-finite
/// simulation gives cost +inf, fits −inf and a constant residual of 1e6.
/// `cancel` (may be null) is polled in the simulations and the columns.
Evaluation evaluate(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                    Eigen::Index offset, bool at_rest, const StateBasis* basis = nullptr,
                    const CancelToken* cancel = nullptr);

}  // namespace loopid::diagnosis
