#pragma once
/// \file intervals.hpp
/// Internal to core/diagnosis: 95 % intervals of a finding's parameters.
///
/// Continuous parameters: from the Fisher information of the whitened
/// simulation error. With r(θ) the scaled residual of the extension at θ on
/// the identification data and W its AR whitening filter (residuals.hpp),
/// J = ∂(W r)/∂θ by forward differences, σ² the variance of W r(θ̂) and τ its
/// remaining correlation time: cov θ̂ = σ² τ (JᵀJ)⁻¹. A reported parameter
/// p = g(θ) gets var p = G cov Gᵀ (G = ∂g/∂θ, forward differences) and the
/// interval p ± 1.96 √var.
///
/// Integer parameters (a delay, a change sample): the profile set, every
/// value whose whitened cost exceeds the best one's by at most χ²₁(0.95) =
/// 3.84 noise variances (cost_excess).

#include <functional>
#include <map>
#include <string>
#include <vector>

#include "core/diagnosis/causes.hpp"

namespace loopid::diagnosis {

/// The reported parameters of a family at θ (the keys of Finding::parameters).
using ReportFn = std::function<std::map<std::string, std::vector<double>>(const Eigen::VectorXd&)>;

/// The Fisher intervals of the parameters `report` gives, for the family
/// `make` at its optimum `theta` (finite-difference steps from `typical`).
/// Parameters whose information is singular get (−inf, inf).
std::map<std::string, ParameterInterval> fisher_intervals(const DiagnosisContext& c,
                                                          const std::function<ExtendedModel(const Eigen::VectorXd&)>& make,
                                                          const Eigen::VectorXd& theta, const Eigen::VectorXd& typical,
                                                          const ReportFn& report);

/// The whitened cost excess of `alternative` over `best` (both on the same
/// data, `rows` channels × N): (‖W e_alt‖² − ‖W e_best‖²)/(σ² τ) with the
/// best's whitening filter W, σ² and τ. Below 3.84: within the 95 % set.
double cost_excess(const Evaluation& best, const Evaluation& alternative, Eigen::Index rows, Eigen::Index N);

/// χ²₁(0.95): the profile threshold.
constexpr double kProfileThreshold = 3.841458820694124;

}  // namespace loopid::diagnosis
