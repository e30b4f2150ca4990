#pragma once
/// \file regressors.hpp
/// Internal to the recursive method (core/methods/recursive/*.cpp): the
/// identifiable subset of the matchable-observable regressors, shared by the
/// estimator and the change-point test. Readers start at core/methods/recursive.hpp.

#include <Eigen/Dense>
#include <functional>
#include <string>
#include <vector>

#include "core/model/state_space.hpp"
#include "core/model/status.hpp"

namespace loopid::recursive_detail {

/// Rows of the full φ_i that are free parameters (the identifiable subset; see
/// recursive.hpp): drops (q^l/λ_i) y_j for l ≥ n_j when n_j < n_i, and g_ij when n_j ≤ n_i.
std::vector<Eigen::Index> free_rows(const std::vector<int>& indices, int i, int m, Eigen::Index rows);

/// The free rows of every output's full regressor: `kept[i]` the row numbers
/// in φ_i (`free_rows`), `phi[i]` those rows (d_i × N, in the same order).
struct FreeRegressors {
  std::vector<std::vector<Eigen::Index>> kept;
  std::vector<Eigen::MatrixXd> phi;
  /// Σ d_i: the free parameters over all outputs.
  Eigen::Index parameters() const;
  /// A reduced θ_i (free parameters) in the full layout of φ_i, structural zeros included.
  Eigen::VectorXd scatter(int i, Eigen::Index full_rows, const Eigen::VectorXd& reduced) const;
};
FreeRegressors free_regressors(const std::vector<Eigen::MatrixXd>& full, const std::vector<int>& indices, int m);

// ---- instruments.cpp: the IV stages of recursive.hpp ----

/// The instrument basis z(k) = [s^f_c(k − l), l = 1 … lags, c = 1 … m_s; 1 (with
/// `offset`)], s^f = q^n̄/α(q) s from rest: (m_s · lags + offset) × N.
Eigen::MatrixXd instrument_basis(const Eigen::MatrixXd& s, const std::vector<double>& alpha_poles, int lags,
                                 bool offset, const CancelToken* cancel);

/// Stage 1: ζ_i = Γ_i z with Γ_i = (Σ φ_i zᵀ)(Σ z zᵀ)⁺ over the columns [start, N)
/// (column-scaled, minimum norm); ζ_i is d_i × N, the same rows as reg.phi[i].
std::vector<Eigen::MatrixXd> projected_instruments(const FreeRegressors& reg, const Eigen::MatrixXd& z, Eigen::Index start,
                                                   const CancelToken* cancel);

/// The instruments of the tracking filter: ζ_i(k) = Γ_i(k) z(k), the stage-1
/// projection over the filter's own memory, Γ_i(k) = S_φz,i S_zz⁺ with
/// S_ab = Σ_{j<k} λ^{k−1−j} a(j) b(j)ᵀ, λ = 1 − 1/T (causal: Γ_i(k) uses
/// samples before k only; refreshed every max(1, T/40) samples), the sums
/// started with the whole record's moments worth T samples. With the global
/// Γ_i a plant change alters Σ ζφᵀ over the samples after it, which is then
/// no longer Σ ζζᵀ: the recursive-IV error dynamics I − Pζφᵀ/R become
/// non-symmetric and the trajectory converges slowly and overshoots (seen:
/// 38 % of a gain step left after 4 T); with the local Γ_i, Σ ζφᵀ = Σ ζζᵀ
/// holds over the memory and the filter forgets at about 1/T again.
/// `memory` finite and > 0.
std::vector<Eigen::MatrixXd> tracking_instruments(const FreeRegressors& reg, const Eigen::MatrixXd& z, Eigen::Index start,
                                                  double memory, const std::vector<Eigen::MatrixXd>& global,
                                                  const CancelToken* cancel);

/// The feedback law u_f = u − r as the exact (noise-free) regression
///   u_f(k) = Σ_{s=1..p} (P_s u_f(k − s) + Q_s u(k − s) + S_s y(k − s)) + S_0 y(k)
/// (least squares over [start, N)); `exact` when the relative residual is
/// below 1e−6: the controller is LTI of order ≤ p.
struct FeedbackLaw {
  int lags = 0;
  Eigen::MatrixXd coefficients;  ///< m × (p(2m + q) + q): [P_1 Q_1 S_1 … P_p Q_p S_p S_0]
  double relative_residual = 1.0;
  bool exact = false;
};
FeedbackLaw fit_feedback_law(const Eigen::MatrixXd& u, const Eigen::MatrixXd& r, const Eigen::MatrixXd& y, int lags,
                             Eigen::Index start, const CancelToken* cancel);

/// Noise-free signals of the model (A, B, C) driven by s: in closed loop
/// (`law` non-null) u0 = s + u_f0 with the law on (u0, y0), else u0 = s; x(0) = 0.
/// False when the simulation diverges (|y0| beyond 1e6 · rms(y)).
bool simulate_noise_free(const StateSpace& model, const FeedbackLaw* law, const Eigen::MatrixXd& s, double y_rms,
                         Eigen::MatrixXd* u0, Eigen::MatrixXd* y0, const CancelToken* cancel);

/// Stage 2: `passes` refined IV solves of all outputs jointly with the VAR(p)
/// whitening of the previous residual (recursive.hpp). `theta` (reduced θ_i)
/// is the stage-1 start and receives the result; before each pass
/// `instruments(θ, &ζ)` may replace ζ (the noise-free regressors of the
/// current θ; it returns false to keep the previous ζ). Returns the passes
/// run: 0 (θ unchanged) when the residual covariance is singular (noise-free
/// data) or a solve is not finite; `rule` says why.
int refine_instruments(const FreeRegressors& reg, std::vector<Eigen::MatrixXd> zeta, const Eigen::MatrixXd& y,
                       Eigen::Index start, int order, int passes,
                       const std::function<bool(const std::vector<Eigen::VectorXd>&, std::vector<Eigen::MatrixXd>*)>& instruments,
                       std::vector<Eigen::VectorXd>* theta, std::string* rule, const CancelToken* cancel);

// ---- kalman_gain.cpp ----

/// The Kalman gain with the plant fixed: Gauss–Newton (Levenberg–Marquardt)
/// on log det Σ ε εᵀ of x̂(k+1) = A x̂ + B u + x_offset + K ε, ε = y − C x̂ − y_offset,
/// x̂(0) = 0, over the samples [start, start + max_samples) (model.A, B, C
/// fixed; model.K the start, with A − K C stable). Replaces model->K when the
/// criterion falls; returns the criterion (log det of the mean εεᵀ) before and after.
struct GainFit {
  double cost_start = 0.0, cost = 0.0;
  int iterations = 0;
  bool improved = false;
};
GainFit fit_kalman_gain(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, const Eigen::VectorXd& x_offset,
                        const Eigen::VectorXd& y_offset, Eigen::Index start, Eigen::Index max_samples,
                        int max_iterations, StateSpace* model, const CancelToken* cancel);

}  // namespace loopid::recursive_detail
