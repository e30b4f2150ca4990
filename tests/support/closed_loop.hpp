#pragma once
/// \file closed_loop.hpp
/// Closed-loop experiment generator for the tests: a seeded random plant under
/// an observer-based state-feedback controller, with process and measurement
/// noise (or none), and hooks to hide effects in the experiment (input
/// transform, output disturbance, a plant change).
///
/// Plant (standard form):      x+ = A x + B u_p + w,  y = C x + D u_p + v + d_y,
///   w ~ N(0, Q), v ~ N(0, R), independent; u_p = input_transform(u) (default u_p = u).
/// Plant (innovations form):   x+ = A x + B u_p + K e, y = C x + D u_p + e + d_y,
///   e ~ N(0, Re) with K = K_true, Re = C P Cᵀ + R from the DARE of (A, C, Q, R):
///   the same output spectrum as the standard form, but its one-step predictor is
///   exactly the Kalman predictor with dynamics A − K C (fast when Q ≫ R).
/// Controller (designed on the nominal A, B, C, D):
///   u = r − F x̂,  x̂+ = A x̂ + B u + L (y − C x̂ − D u),
///   F from loopid::lqr_gain(A, B, CᵀC + ρ I, I), L from the dual LQR with other
///   weights (not the Kalman gain). x̂ starts at zero, so on noise-free data
///   started from x0 = 0 the estimate equals the state throughout.
///
/// Signals are channel-major (core/model/dataset.hpp). The recorded u is the
/// commanded control signal (the controller output), unless
/// `record_applied_input` is set; r is the excitation, so u_f = u − r = −F x̂.

#include <Eigen/Dense>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/model/dataset.hpp"
#include "core/model/controller.hpp"
#include "core/model/state_space.hpp"

namespace loopid {
namespace testing {

enum class PlantKind {
  kStable,        ///< all poles inside radius max_radius, lightly damped pairs
  kUnstableReal,  ///< as kStable plus one real pole in [1.02, 1.1]
  kUnstablePair,  ///< as kStable with one complex pair of radius in [1.02, 1.06]
};

struct PlantOptions {
  int order = 4;         ///< n
  int inputs = 1;        ///< m
  int outputs = 1;       ///< q
  PlantKind kind = PlantKind::kStable;
  double max_radius = 0.95;  ///< largest |pole| of the stable part
  double min_radius = 0.6;   ///< smallest |pole| of complex pairs
  bool feedthrough = false;  ///< D ≠ 0 (random) instead of D = 0
  /// Rejects a draw (and draws again) when the Hankel singular values of the
  /// plant (Markov blocks of [B], `hankel_rows` × `hankel_rows` blocks) fall
  /// below this fraction of σ_1 at the true order: keeps every mode visible.
  double min_hsv_ratio = 1e-3;
  int hankel_rows = 20;
  /// Damping ratios of the stable complex pairs: when max_damping > 0 each
  /// stable pair's radius comes from a damping ratio ζ drawn log-uniformly in
  /// [min_damping, max_damping] instead of the radius rule above, at its
  /// angle θ (the same draws otherwise): radius = exp(−ζ θ / √(1 − ζ²)), the
  /// pole of s² + 2ζω s + ω² sampled with ω dt = θ / √(1 − ζ²). 0 = the radius rule.
  double min_damping = 0.0;
  double max_damping = 0.0;
  /// Rank of B (1 … m); 0 = full (a Gaussian n × m). A lower rank r draws B
  /// as the product of a Gaussian n × r and r × m after the other draws.
  int input_rank = 0;
};

/// A random plant as described by `options`, in a random (well-conditioned)
/// basis: A = T blockdiag(poles) T⁻¹, B and C Gaussian. Deterministic in `rng`.
StateSpace random_plant(const PlantOptions& options, std::mt19937_64& rng);

/// The SISO/MIMO presets the tests use: 4th-order SISO stable, 4th-order SISO
/// with one unstable real pole, 4th-order 2×2 stable.
PlantOptions siso_stable(int order = 4);
PlantOptions siso_unstable(int order = 4);
PlantOptions mimo_2x2(int order = 4, PlantKind kind = PlantKind::kStable);

/// The closed-loop family members the recursive tests share: SISO and 2×2,
/// stable, one unstable real pole, one unstable pair, and a 2×2 plant whose
/// B has rank 1.
struct FamilyMember {
  const char* name;
  int outputs;
  PlantKind kind;
  int input_rank;  ///< 0 = full
};
const std::vector<FamilyMember>& closed_loop_family();

/// A member's plant of order `order`: square (inputs = outputs), damping
/// ratios log-uniform in [0.005, 0.3], every mode visible (Hankel singular
/// values ≥ 1e-2 σ_1).
PlantOptions family_plant(const FamilyMember& member, int order);

enum class NoiseForm { kStandard, kInnovations };
enum class ExcitationKind { kWhite, kPrbs };

struct ExperimentOptions {
  Eigen::Index samples = 4000;  ///< N recorded samples
  Eigen::Index burn_in = 500;   ///< samples simulated before recording starts
  double dt = 1.0;
  /// Excitation r: white Gaussian with standard deviation `amplitude`, or a
  /// random binary signal ±amplitude that switches with probability 1/`prbs_hold`.
  ExcitationKind excitation = ExcitationKind::kWhite;
  double amplitude = 1.0;
  double prbs_hold = 3.0;
  /// Explicit reference (m × N); overrides the random excitation when non-empty.
  Eigen::MatrixXd reference;

  bool noise_free = false;      ///< no w, v, e at all
  NoiseForm noise = NoiseForm::kStandard;
  /// Q = process_noise² · I_n, R = measurement_noise² · I_q.
  double process_noise = 0.05;
  double measurement_noise = 0.05;

  /// Controller design weights: F from Q_F = CᵀC + lqr_state_weight·I, R_F = lqr_input_weight·I;
  /// L from the dual problem with Q_L = observer_state_weight·I, R_L = observer_output_weight·I.
  double lqr_state_weight = 0.1;
  double lqr_input_weight = 1.0;
  double observer_state_weight = 1.0;
  double observer_output_weight = 0.5;

  /// Plant state at the first simulated sample (empty = zero). With burn_in = 0 this
  /// is the state at the first recorded sample; the controller estimate starts at zero.
  Eigen::VectorXd x0;

  /// Hooks for hidden effects. k is the recorded sample index (negative during
  /// burn-in). `input_transform(k, u_cmd, x)` returns the input that reaches the
  /// plant (delay, offset, saturation, friction via the state, ...).
  std::function<Eigen::VectorXd(Eigen::Index, const Eigen::VectorXd&, const Eigen::VectorXd&)> input_transform;
  /// Additive output disturbance d_y(k) (q-vector), seen by the controller too.
  std::function<Eigen::VectorXd(Eigen::Index)> output_disturbance;
  /// The sensor: y_measured = output_transform(k, y) after noise and
  /// disturbance (e.g. a clip); the controller sees the measured y.
  std::function<Eigen::VectorXd(Eigen::Index, const Eigen::VectorXd&)> output_transform;
  /// Another controller instead of the observer-based one (e.g. a PID in
  /// state-space form, loopid::Controller from [r; y] to u), run by
  /// loopid::ControllerRunner; its y feedthrough acts on the current
  /// measured y, so the plant must have D = 0 when it has one.
  const Controller* controller = nullptr;
  /// A plant change: from recorded sample `change_sample` on, the plant matrices
  /// of `changed_plant` are used (the controller keeps the nominal design).
  Eigen::Index change_sample = -1;
  StateSpace changed_plant;
  /// Record the input that reached the plant instead of the commanded one.
  bool record_applied_input = false;
  /// The plant that actually runs, when it differs from the nominal one the
  /// controller is designed on (e.g. with a mode the nominal model lacks); any
  /// order. Empty (order 0) = the nominal plant. Needs the standard noise form
  /// (process noise of its own dimension); `changed_plant` must have its order.
  StateSpace true_plant;
};

/// Everything known about the experiment.
struct Truth {
  StateSpace plant;      ///< A, B, C, D, K = K_true (predictor form), F, dt
  Eigen::MatrixXd L;     ///< controller observer gain, n × q
  Eigen::MatrixXd Q, R;  ///< covariances of w and v
  Eigen::MatrixXd P;     ///< DARE solution (prediction-error covariance)
  Eigen::MatrixXd Re;    ///< innovation covariance C P Cᵀ + R
  Eigen::MatrixXd x;     ///< plant state, n × N (at the recorded samples)
  Eigen::MatrixXd xhat;  ///< controller estimate, n × N
  Eigen::MatrixXd e;     ///< innovations, q × N (innovations form; zero otherwise)
  Eigen::MatrixXd u_applied;  ///< input that reached the plant, m × N
  double predictor_radius = 0.0;   ///< max |eig(A − K_true C)|
  double closed_loop_radius = 0.0; ///< max |eig(A − B F)|
  double observer_radius = 0.0;    ///< max |eig(A − L C)|
};

struct Experiment {
  Dataset data;  ///< u, y, r (channel-major), dt; uf left empty (uf = u − r)
  Truth truth;
};

/// Designs F, L and K_true for `plant` (throws std::runtime_error when a design
/// fails or does not stabilise) and simulates the closed loop. Deterministic in `seed`.
Experiment run_closed_loop(const StateSpace& plant, const ExperimentOptions& options, std::uint64_t seed);

/// Convenience: random plant from `plant_options` and `seed`, then `run_closed_loop`
/// with a seed derived from it.
Experiment make_experiment(const PlantOptions& plant_options, const ExperimentOptions& options, std::uint64_t seed);

/// Independent steady-state Kalman gain (predictor form) by plain Riccati
/// iteration P+ = A P Aᵀ + Q − (A P Cᵀ + S)(C P Cᵀ + R)⁻¹(A P Cᵀ + S)ᵀ from P = Q,
/// until the relative change is below 1e-14 (at most `max_iterations`).
/// Returns false without convergence. Used to cross-check loopid::kalman_gain.
bool riccati_iteration_kalman(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, const Eigen::MatrixXd& Q,
                              const Eigen::MatrixXd& R, const Eigen::MatrixXd& S, Eigen::MatrixXd* K,
                              Eigen::MatrixXd* P, int max_iterations = 200000);

/// Independent discrete LQR gain by the same iteration on the dual problem.
bool riccati_iteration_lqr(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& Q,
                           const Eigen::MatrixXd& R, Eigen::MatrixXd* F, int max_iterations = 200000);

/// Markov parameters computed here by powers of A (independent of core/):
/// result[k] = C A^{k−1} G for k = 1..count, result[0] = G0 (pass D, or zeros).
std::vector<Eigen::MatrixXd> markov_sequence(const Eigen::MatrixXd& A, const Eigen::MatrixXd& G,
                                             const Eigen::MatrixXd& C, const Eigen::MatrixXd& G0, int count);

/// Singular values of the block Hankel matrix of blocks markov[1..] with
/// `rows` block rows and `cols` block columns ((i, j) block = markov[i + j + 1]).
Eigen::VectorXd hankel_singular_values(const std::vector<Eigen::MatrixXd>& markov, int rows, int cols);

/// Spectral radius.
double spectral_radius(const Eigen::MatrixXd& A);

/// Standard normal matrix, rows × cols, from `rng`.
Eigen::MatrixXd gaussian(Eigen::Index rows, Eigen::Index cols, std::mt19937_64& rng, double sigma = 1.0);

}  // namespace testing
}  // namespace loopid
