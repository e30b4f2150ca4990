#pragma once
/// \file intervals.hpp
/// Internal to core/diagnosis: 95 % intervals of a finding's parameters.
///
/// Continuous parameters. With r(θ) the scaled residual of the extension at
/// θ on the identification data, J = ∂r/∂θ by forward differences (each
/// step from 1e-4 of the scale, moved where the response is linear over
/// it: linear_step, up to a tenth of the scale), W the
/// channels' joint whitening filter of r(θ̂) (residuals.hpp joint_whitening:
/// ε_t = Σ_l A_l r_{t−l}, white with unit covariance; one channel: its AR
/// filter), R the covariance of W r(θ̂) at the same sample (about the
/// identity) and τ the remaining correlation time of W r(θ̂) (about 1):
///  - an estimate of the whitened criterion (family.hpp whitened_refit):
///    cov θ̂ = τ H⁻¹ (Σ_ab R_ab J_w,aᵀ J_w,b) H⁻¹, J_w = W J with the
///    filter's own directions profiled out (profile_noise_model: W is
///    estimated from the same record), H = J_wᵀ J_w;
///  - an estimate of the plain ‖r‖² (a closed-form fit): the sandwich
///    cov θ̂ = τ H⁻¹ (Jᵀ Σ J) H⁻¹, H = JᵀJ, Σ = cov r = (WᵀW)⁻¹,
///    Jᵀ Σ J = Σ_ab R_ab K_aᵀ K_b, K = W⁻ᵀ J (the block filter run backwards
///    in time), K_a its channel a rows.
/// A reported parameter p = g(θ) gets var p = G cov Gᵀ (G = ∂g/∂θ, forward
/// differences) and the interval p ± 1.96 √var.
///
/// Integer parameters (a delay, a change sample): the profile set, every
/// value whose whitened cost exceeds the best one's by at most χ²₁(0.95) =
/// 3.84 noise variances (CostExcess; the change sample: kChangePointThreshold).

#include <functional>
#include <map>
#include <string>
#include <vector>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/residuals.hpp"

namespace loopid::diagnosis {

/// The reported parameters of a family at θ (the keys of Finding::parameters).
using ReportFn = std::function<std::map<std::string, std::vector<double>>(const Eigen::VectorXd&)>;

/// The Fisher intervals of the parameters `report` gives, for the family
/// `make` at its optimum `theta` (finite-difference steps from `typical`).
/// A parameter that moves along a direction the information leaves
/// undetermined (a limit no sample reaches) gets (−inf, inf); the others
/// keep theirs.
std::map<std::string, ParameterInterval> fisher_intervals(const DiagnosisContext& c,
                                                          const std::function<ExtendedModel(const Eigen::VectorXd&)>& make,
                                                          const Eigen::VectorXd& theta, const Eigen::VectorXd& typical,
                                                          const ReportFn& report, bool whitened_estimate = false);

/// A forward-difference step for a response whose change at step h is
/// `change(h, &dr)` (false where it cannot be evaluated): h0 when the change
/// at 2h0 is within 20 % of twice that at h0 (a smooth response); else the
/// first step so linear of h0 grown fourfold up to 5 times, never beyond
/// `cap` (a sign or switch that reshuffles the response at small steps),
/// then of h0 shrunk so (curvature); h0 when none is. A change of exactly
/// zero keeps h0. `*h` the step, `*dr` the change at it. False when
/// `change` fails at h0.
bool linear_step(const std::function<bool(double, Eigen::VectorXd*)>& change, double h0, double cap, double* h,
                 Eigen::VectorXd* dr);

/// The whitened Jacobian `Jw` (rows·(N − p) × P: W ∂r/∂θ, sample t's rows
/// at rows·t) with the directions of the noise model profiled out: the
/// filter's AR coefficients are estimated from the same residual `r`
/// (rows × N, p its order; `joint`: one vector AR model, else one per row,
/// each on its own past), so the information of θ is the Schur complement
/// H_θθ − H_θΦ H_ΦΦ⁻¹ H_Φθ, which is JᵀJ of J with each whitened channel's
/// projection on the lagged residuals φ_t = [r_{t−1}; …; r_{t−p}] removed.
/// Under feedback the cross term is not zero: the measured u carries the
/// past noise, so a derivative driven by u correlates with the past
/// residuals. Held known, the noise model lets the noise-driven part of u
/// count as excitation; estimated, only the part the reference drives
/// informs the plant (the direct method's asymptotic covariance: Forssell
/// and Ljung, "Closed-loop identification revisited", Automatica 35, 1999).
/// Open-loop data and a simulation from r leave J nearly orthogonal to the
/// φ_t. A missing mode at 39 Hz on a 2×2 plant under an observer
/// controller (broad family, 2×2 seed 98) had intervals 2.4 (damping) and
/// 2.6 (frequency) times narrower with the noise model held, and fresh
/// draws of its noise spread as the wider ones say.
void profile_noise_model(const Eigen::MatrixXd& r, Eigen::Index p, bool joint, Eigen::MatrixXd* Jw);

/// Xᵀ Σ X for Σ = cov r under the colouring model of `wf` (r_t = Σ_l Φ_l
/// r_{t−l} + C ε_t, ε white in time, cov(ε_t) = R), X with sample t's d rows
/// at rows d·t … d·t + d − 1: from the model's spectrum (Parseval over a
/// zero-padded DFT of length L ≥ 2N), which stays defined where the model's
/// causal recursion is unstable along directions C does not excite. Non-finite
/// when I − Σ_l Φ_l z^{−l} is singular on the unit circle.
Eigen::MatrixXd coloured_meat(const Whitening& wf, const Eigen::MatrixXd& X, Eigen::Index d, const Eigen::MatrixXd& R);

/// The whitened cost excess of an alternative over `best` (both on the
/// same data, `rows` channels × N): (‖W e_alt‖² − ‖W e_best‖²)/(σ² τ) with
/// the best's joint whitening filter W (joint_whitening), σ² the mean square
/// of W e_best over its channels with innovation and τ its correlation time.
/// Below 3.84: within the 95 % set. The filter is computed once, at
/// construction.
class CostExcess {
 public:
  CostExcess(const Evaluation& best, Eigen::Index rows, Eigen::Index N);
  double operator()(const Evaluation& alternative) const;

 private:
  Eigen::Index rows_, N_;
  bool finite_;
  Whitening filter_;
  double best_cost_ = 0, scale_ = 0;  ///< ‖W e_best‖², σ² τ
};

/// χ²₁(0.95): the profile threshold.
constexpr double kProfileThreshold = 3.841458820694124;

/// The change sample's profile threshold. A change point is not a regular
/// parameter: near the true sample s0 the log-likelihood ℓ(s) − ℓ(s0) is a
/// random walk on each side with drift −δ²/2 and variance δ² per sample
/// (δ the change's size in noise units), whose supremum exceeds y with
/// probability e^{−y} (Brownian approximation, any δ and any varying
/// excitation); the cost excess at s0 is twice the larger of the two
/// sides' suprema, so the 95 % set needs c with (1 − e^{−c/2})² = 0.95:
/// c = −2 ln(1 − √0.95) = 7.35, not χ²₁'s 3.84 (whose sets held 40 of 48
/// true change samples).
constexpr double kChangePointThreshold = 7.352276694155739;

}  // namespace loopid::diagnosis
