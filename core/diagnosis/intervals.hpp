#pragma once
/// \file intervals.hpp
/// Internal to core/diagnosis: 95 % intervals of a finding's parameters.
///
/// Continuous parameters. With r(θ) the scaled residual of the extension at
/// θ on the identification data, J = ∂r/∂θ by forward differences, W each
/// channel's AR whitening filter of r(θ̂) (residuals.hpp: r_i = a_i(q)⁻¹ ε_i,
/// ε_i of unit variance), R the covariance of the channels' W r(θ̂) at the
/// same sample (in closed loop u and y carry the same noise) and τ the
/// remaining correlation time of W r(θ̂) (about 1):
///  - an estimate of the whitened criterion (family.hpp whitened_refit):
///    cov θ̂ = τ H⁻¹ (Σ_ab R_ab J_w,aᵀ J_w,b) H⁻¹, J_w = W J, H = J_wᵀ J_w
///    (s² τ H⁻¹ with independent channels of variance s²);
///  - an estimate of the plain ‖r‖² (a closed-form fit): the sandwich
///    cov θ̂ = τ H⁻¹ (Jᵀ Σ J) H⁻¹, H = JᵀJ, Σ = cov r from the AR models,
///    Jᵀ Σ J = Σ_ab R_ab K_aᵀ K_b, K_a = A_a⁻ᵀ J_a (the filter 1/a_a(q) run
///    backwards over channel a's rows of J).
/// A reported parameter p = g(θ) gets var p = G cov Gᵀ (G = ∂g/∂θ, forward
/// differences) and the interval p ± 1.96 √var.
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
                                                          const ReportFn& report, bool whitened_estimate = false);

/// The whitened cost excess of `alternative` over `best` (both on the same
/// data, `rows` channels × N): (‖W e_alt‖² − ‖W e_best‖²)/(σ² τ) with the
/// best's whitening filter W, σ² and τ. Below 3.84: within the 95 % set.
double cost_excess(const Evaluation& best, const Evaluation& alternative, Eigen::Index rows, Eigen::Index N);

/// χ²₁(0.95): the profile threshold.
constexpr double kProfileThreshold = 3.841458820694124;

}  // namespace loopid::diagnosis
