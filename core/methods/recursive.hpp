#pragma once
/// \file recursive.hpp
/// Matchable-observable model and recursive parameter estimation
/// (matchable-observable-recursive.txt, Romano & Pait).
///
/// Model structure, eqs. (1)–(2): with a fixed observable pair (C, A),
///   x(k+1) = (A + D(θ)(I − G(θ))⁻¹C) x(k) + B(θ) u(k),   y(k) = (I − G(θ))⁻¹ C x(k),
/// G strictly lower triangular (q × q), D(θ) n × q, B(θ) n × m. Equivalently
/// x(k+1) = A x + D(θ) y + B(θ) u and y = C x + G y: the model's own one-step
/// predictor has the fixed dynamics A, and in innovations form the Kalman gain
/// is K = D(θ) (e = (I − G)⁻¹ ε, ε_i the per-output prediction error).
///
/// (C, A) from eqs. (3)–(4): block diagonal over the outputs, block i of size
/// n_i (the observability indices, Σ n_i = n), A_i in right companion form with
/// characteristic polynomial λ_i(q) (ones on the subdiagonal, last column
/// −[λ_{i,0} … λ_{i,n_i−1}]ᵀ), C_i = [0 … 0 1]. Then
///   C_i (zI − A_i)⁻¹ = [1, z, …, z^{n_i−1}] / λ_i(z),
/// and λ_i is a real monic factor of a stable α(q) of degree n̄ = max n_i;
/// here α has real roots (`alpha_poles`) and λ_i is the product of its first
/// n_i factors, κ_i = α/λ_i of the rest.
///
/// Regressors, Proposition 1 / eq. (5)–(6): filtered signals
/// s^f = q^n̄/α(q) s for every output and input channel s, ξ_k stacks
/// s^f(k−n̄) … s^f(k−1) per channel (outputs first); M_i (n̄ × n_i) is the
/// Toeplitz matrix whose column l holds the coefficients of q^l κ_i(q), so the
/// entry (channel c, l) of M_iᵀξ_k is (q^l/λ_i(q)) s_c(k). The predictor of
/// output i is ŷ_i(k) = φ_i(k)ᵀ θ_i with
///   φ_i = [M_iᵀ ξ_k; y_1(k) … y_{i−1}(k); 1],  θ_i = [vec[D_i B_i]; g_i1 … g_i,i−1; c_i],
/// [D_i B_i] the n_i rows of block i (vec stacks columns: channel-major), and a
/// constant c_i for the operating point (data are detrended first; the
/// constant absorbs the offset of the means from the equilibrium).
///
/// Recursive estimation, eqs. (7)–(11): random-walk parameters
/// θ_i(k) = θ_i(k−1) + w_i(k) (cov Q_i), y_i(k) = φ_i(k)ᵀθ_i(k−1) + v_i(k)
/// (var R_i), tracked per output by the Kalman filter
///   K_i(k) = P φ / (R_i + φᵀPφ),  θ̂ += K_i (y_i − φᵀθ̂),  P ← P − P φ φᵀ P/(R_i + φᵀPφ) + Q_i.
/// The batch least-squares solve of the same regressors is computed too.
///
/// Identifiability: the relation of an output j (monic of degree n_j in y_j)
/// shifted by q^s lies in the span of φ_i for s < n_i − n_j, and for
/// s = n_i − n_j too when j < i (its leading term is then y_j(k), the g_ij
/// regressor), so the full φ_i of (5)–(6) is rank deficient on noise-free data
/// whenever some n_j ≤ n_i. The leading terms are dropped: (q^l/λ_i) y_j for
/// l = n_j … n_i − 1 (D_i(l, j) = 0), and g_ij when n_j ≤ n_i (the degree
/// bounds of the echelon form). Every system with these indices keeps a
/// representation and θ is unique.
///
/// Default α in the pipeline (`identify_recursive`): the real parts of the n̄
/// slowest eigenvalues of the Kalman predictor A − KC of an OKID/OCID model of
/// the same data; `recursive_estimate` alone falls back to the bandwidth rule
/// below. With instrumental variables α only shapes the filters (efficiency),
/// not the consistency of the plant estimate.
///
/// Why least squares is biased on noisy data. Write the true system in the
/// structure (it represents every plant with these indices for any α):
/// Λ(q) = diag λ_i, the left matrix fraction A(q) y = B(q) u of the plant with
/// the echelon degree bounds; then y_i(k) = φ_i(k)ᵀθ_i + v_i(k) with the
/// equation error v = Λ(q)⁻¹ C(q) e, C(q) the noise numerator of the same
/// fraction (innovations e). v is white only if Λ⁻¹C = I, i.e. only if the true
/// Kalman predictor A − KC has exactly the fixed dynamics of (C, A) (the
/// structure's predictor has K = D(θ)). In MIMO the rows of Λ are scalar of
/// degree n_i < n, so a generic C(q) is not of that form for any α; in SISO
/// real α roots cannot match complex predictor poles. The regressors hold
/// past y (and y_j(k), j < i), correlated with a coloured v: least squares is
/// inconsistent, and under feedback the bias reaches the plant Ā = A + D C̄, B.
///
/// Instrumental variables (`RecursiveOptions::instruments`). Signals s
/// independent of e (the reference r in closed loop, u in open loop) give
/// the instrument basis z(k) = [s^f_c(k − l), l = 1 … L, c = 1 … m_s; 1]
/// (s^f = q^n̄/α(q) s, the regressors' own filter; the 1 with the offset).
///   Stage 1, extended IV / two-stage least squares, per output:
///     Γ_i = (Σ φ_i zᵀ)(Σ z zᵀ)⁻¹,  ζ_i(k) = Γ_i z(k)  (the part of φ_i that the
///     past of s explains; E ζ_i v_i = 0),  θ_i = (Σ ζ_i φ_iᵀ)⁻¹ Σ ζ_i y_i.
///     Since Σ ζ_i φ_iᵀ = Σ ζ_i ζ_iᵀ, this is θ_i = argmin Σ (y_i − ζ_iᵀθ_i)².
///   Stage 2, refined (approximately optimal) IV, all outputs jointly:
///     the stage-1 residual v(k) = [y_i − φ_iᵀθ_i] is fitted by a VAR(p)
///     v(k) = Σ_{s=1..p} A_s v(k − s) + ε(k) (least squares, cov Σ_ε = L Lᵀ),
///     W(q) = L⁻¹ (I − Σ A_s q^{−s}) whitens it, and
///       [Σ_k Ξ(k)ᵀ Ψ(k)] θ = Σ_k Ξ(k)ᵀ W(q) y(k),
///     θ = all θ_i stacked, Ψ(k) the q × d matrix whose column (i, j) is
///     W(q)[e_i φ_ij](k), Ξ(k) the same with ζ_ij: the IV of the prewhitened
///     equation W v = ε (Söderström & Stoica's optimal IV with the noise
///     model approximated by the VAR). Before each pass ζ is replaced by the
///     regressors of the noise-free signals (u0, y0) of the current θ driven
///     by s (the refined instruments of Young's RIV; closed-loop IV of Gilson
///     & Van den Hof): in open loop u0 = u, y0 = Ĝ u; in closed loop the loop
///     is closed by the feedback law u_f = u − r fitted on the data,
///       u_f(k) = Σ_{s=1..p} (P_s u_f(k−s) + Q_s u(k−s) + S_s y(k−s)) + S_0 y(k),
///     an exact (noise-free) regression for an LTI controller of order ≤ p
///     (p = n, else 2n; used only when its relative residual is below 1e−6,
///     and only while the simulation stays bounded; else ζ of stage 1 is kept).
///     Repeated with the new residual (`refinement_passes`). Consistent for
///     any W: the instruments stay functions of s only.
///   Tracking, recursive IV (in (9)–(11) one φ becomes ζ; P is not symmetric):
///     θ̂ += P ζ (y_i − φᵀθ̂) / (R_i + φᵀPζ),  P ← P − P ζ φᵀ P / (R_i + φᵀPζ) + Q_i;
///     with Q_i = 0 and P(0)⁻¹ → 0 it ends at the stage-1 batch solution.
/// With instruments the Kalman gain is no longer D(θ): K is fitted afterwards
/// with the plant (Ā, B, C̄) and the offsets fixed, by Gauss–Newton on the
/// one-step prediction error of x̂(k+1) = Ā x̂ + B u + D e0 + K ε,
/// ε = y − C̄ x̂ − e0 (criterion log det Σ εεᵀ, started from K = D(θ), whose
/// predictor A is stable; steps that make Ā − K C̄ unstable are refused).
///
/// Sources (core/methods/recursive/): structure.cpp (indices, α, the pair
/// (C, A), the model from θ, the regressors), estimate.cpp (`recursive_estimate`),
/// instruments.cpp (the IV stages), kalman_gain.cpp (K with the plant fixed),
/// stages.cpp (the instrument choice, stage 2, the model from θ),
/// change_point.cpp (`detect_parameter_change`), pipeline.cpp (`identify_recursive`).

#include <Eigen/Dense>
#include <limits>
#include <string>
#include <vector>

#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"
#include "core/okid/identify.hpp"

namespace loopid {

/// What the instruments of the batch and the tracking are built from.
enum class RecursiveInstruments {
  kAuto,       ///< kReference when the data have r or u_f (r = u − u_f), else kNone
  kReference,  ///< z from the reference r: consistent under feedback
  kInput,      ///< z from u: consistent in open loop only (u independent of the noise)
  kNone,       ///< plain least squares on φ (and the Kalman filter (9)–(11))
};
const char* to_string(RecursiveInstruments instruments);
/// "auto", "reference", "input", "none"; false for anything else.
bool parse_instruments(const std::string& name, RecursiveInstruments* instruments);

struct RecursiveOptions {
  /// Observability indices n_1 … n_q (Σ = model order); empty = the generic
  /// indices of `order`: n_i = ⌊n/q⌋, plus one for the first n mod q outputs.
  std::vector<int> observability_indices;
  /// Model order used when no indices are given (`recursive_estimate` needs
  /// it ≥ the number of outputs then; 0 in `identify_recursive` = from the data).
  int order = 0;
  /// Real roots of α (n̄ = max n_i of them, each in (−1, 1)); empty = automatic:
  /// all n̄ roots at ρ = clamp(exp(−2π f_b dt), 0, 0.9), f_b the frequency below
  /// which 90 % of the output power lies (Welch periodogram of the detrended y).
  std::vector<double> alpha_poles;
  /// Process-noise covariances Q_i = process_noise[i] · I (one per output);
  /// empty = automatic from `memory`.
  std::vector<double> process_noise;
  /// Automatic Q_i = R_i / T² · M_i⁺, M_i = mean φ_i φ_iᵀ (pseudo-inverse over
  /// the excited directions): steady state P ≈ (R_i/T) M_i⁺, so the filter
  /// forgets at the rate 1/T in every direction (an effective memory of T samples). 0 = auto:
  /// T = clamp(N/20, 50, 1000). +inf = Q_i = 0 (time-invariant parameters).
  double memory = 0.0;
  /// Measurement-noise variances R_i (one per output); empty or ≤ 0 entries =
  /// the residual variance of the batch least-squares solve (floored at
  /// 1e−14 · mean y_i²).
  std::vector<double> measurement_noise;
  /// Initial covariance P_i(0) = initial_covariance · R_i · diag(1 / mean φ_j²)
  /// (a prior worth 1/initial_covariance samples), θ_i(0) = 0.
  double initial_covariance = 1e6;
  /// Samples skipped at the start (the α filters start at rest, so their
  /// transient is excluded). −1 = auto: until the impulse response of 1/α(q)
  /// has decayed below 1e−10 of its peak (at most N/4).
  int transient = -1;
  /// Remove channel means and estimate the constant c_i.
  bool detrend = true;
  /// Which estimate gives the model: the batch solve (true; with instruments
  /// the refined stage 2 when it ran, else stage 1) or the final
  /// Kalman-filter estimate (false).
  bool model_from_batch = true;
  /// Instruments of the batch solve and the tracking (see the file comment):
  /// auto = the reference when the data have one, else plain least squares.
  RecursiveInstruments instruments = RecursiveInstruments::kAuto;
  /// Lags L per instrument channel in z(k) = [s^f_c(k − l), l = 1 … L; 1]; 0 =
  /// auto: L = max(30, ⌈2 d/m_s⌉), d the largest parameter count of an output
  /// (at least twice as many instruments as parameters). >= 0.
  int instrument_lags = 0;
  /// Order p of the VAR whitening filter of stage 2; 0 = auto: p = 10. >= 0.
  int prefilter_order = 0;
  /// Stage-2 passes (each refits the VAR to the previous residual, with noise-free
  /// simulated instruments where the loop can be simulated); 0 = stage 1 only. >= 0.
  int refinement_passes = 3;
  /// Fit K by Gauss–Newton with the plant fixed (see the file comment);
  /// false: K = D(θ), the structure's own predictor.
  bool estimate_kalman_gain = true;
  /// Checks the fields on their own (messages print field and value,
  /// "alpha_poles[0] = 1.5, must lie in (-1, 1)"); the data-dependent checks
  /// (order vs outputs, counts per output) are `recursive_estimate`'s.
  bool is_valid(std::string* why) const;
};

struct RecursiveResult {
  Status status = Status::kNotRun;
  std::string message;
  std::vector<int> observability_indices;
  std::string indices_rule;
  std::vector<double> alpha_poles;
  Eigen::VectorXd alpha;  ///< α coefficients, highest power first: [1, a_1, …, a_n̄]
  std::string alpha_rule;
  double bandwidth_hz = 0.0;  ///< f_b of the automatic α rule (0 when given)
  int transient = 0;          ///< samples skipped
  double memory = 0.0;        ///< T of the automatic Q (inf when Q = 0; 0 when Q given)
  std::string q_rule, r_rule;
  /// Per output i: names of the free parameters; batch and final KF θ_i in the
  /// full layout (structural zeros included); Q_i diagonal (free parameters).
  std::vector<std::vector<std::string>> parameter_names;
  std::vector<Eigen::VectorXd> theta_batch, theta_final, process_noise_diagonal;
  /// Numerical rank of each output's regressor (below the parameter count:
  /// θ_i not unique, the minimum-norm batch solution is reported).
  std::vector<int> batch_rank;
  /// How θ is estimated (the solver of the batch least squares and the filter).
  std::string solver;
  /// The instruments used (kReference, kInput or kNone after auto) and why;
  /// the lags L, the instrument count (rows of z) and the stage-2 VAR order
  /// and passes run (0 when none).
  RecursiveInstruments instruments = RecursiveInstruments::kNone;
  std::string instruments_rule;
  int instrument_lags = 0;
  int instrument_count = 0;
  int prefilter_order = 0;
  int refinement_passes = 0;
  /// Stage-2 θ_i (full layout; empty when stage 2 did not run) and why it did or did not.
  std::vector<Eigen::VectorXd> theta_refined;
  std::string refinement_rule;
  /// How K was obtained, and the criterion log det Σεεᵀ/N' before (K = D(θ))
  /// and after the Gauss–Newton fit (equal when not fitted).
  std::string kalman_gain_rule;
  double kalman_cost_start = 0.0, kalman_cost = 0.0;
  /// Samples in the batch least squares and the filter: N − transient.
  Eigen::Index rows = 0;
  Eigen::VectorXd measurement_noise;     ///< R_i
  Eigen::VectorXd innovation_variance;   ///< mean (y_i − φᵀθ̂(k−1))² over the processed samples, per output
  Eigen::VectorXd batch_residual_variance;
  /// θ trajectory: one row per free parameter (`parameter_names`; all outputs' in order),
  /// one column per processed sample (sample index `first_sample` + column).
  Eigen::MatrixXd theta_trajectory;
  /// Predicted innovation variance R_i + φᵀPφ per output and sample (same columns).
  Eigen::MatrixXd innovation_variance_trajectory;
  Eigen::Index first_sample = 0;
  /// The model from the chosen θ (K fitted, or K = D(θ); D = 0) and the fixed pair (A, C).
  StateSpace model;
  Eigen::MatrixXd A_fixed, C_fixed;
  Eigen::MatrixXd output_injection;  ///< D(θ) of the chosen θ (Ā = A_fixed + D(θ) C̄)
  Eigen::VectorXd offset;     ///< c_i of the chosen θ
  DetrendInfo detrend;        ///< means removed
  Eigen::VectorXd y_equilibrium;  ///< y0 − ȳ implied by the offsets
  std::string model_from;
};

/// Generic observability indices of an order-n model with q outputs.
std::vector<int> generic_observability_indices(int order, int outputs);

/// Monic polynomial coefficients (highest power first) with the given real roots.
Eigen::VectorXd poly_from_roots(const std::vector<double>& roots);

/// The fixed pair (C, A) of eqs. (3)–(4) for the indices and α roots.
void matchable_observable_pair(const std::vector<int>& indices, const std::vector<double>& alpha_poles,
                               Eigen::MatrixXd* A, Eigen::MatrixXd* C);

/// The model (1)–(2) from θ (one vector per output, layout as above; the
/// trailing constant c_i may be present or not) and the fixed pair.
StateSpace matchable_observable_model(const std::vector<int>& indices, const std::vector<double>& alpha_poles,
                                      int inputs, const std::vector<Eigen::VectorXd>& theta, double dt);

/// Regressors φ_i(k) of Proposition 1 for every output i: phi[i] is d_i × N
/// (columns before the filters have n̄ past samples use zero initial state).
/// `cancel` (may be null) is polled inside the sample loops.
std::vector<Eigen::MatrixXd> matchable_observable_regressors(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y,
                                                             const std::vector<int>& indices,
                                                             const std::vector<double>& alpha_poles, bool offset,
                                                             const CancelToken* cancel = nullptr);

/// Runs the estimator (batch solve, with instrumental variables or by least
/// squares, and the Kalman filter (7)–(11)) on `data`, then fits K.
/// \param data     identification data (u, y; r or u_f give the instruments
///                 of kReference/kAuto); detrended first when `options.detrend`.
/// \param options  indices or order, α, Q, R, P(0), transient, which θ gives the model.
/// \param cancel   polled between the stages and inside the regressor, spectrum
///                 and filter loops (may be null).
/// \return the structure actually used with the rule behind each default, θ
///         batch and final, the θ trajectory, innovation variances and the
///         model. `status`: kSuccess; kInvalidInput (`options.is_valid` fails,
///         or no indices and `order` below the number of outputs, or
///         kReference without r or u_f in the data);
///         kNotEnoughData (an output has fewer than twice as many samples after
///         the transient as free parameters); kNoExcitation (the regressors of
///         an output are all zero). Any other field is unset on failure.
/// \throws std::invalid_argument when `data` is inconsistent, or the counts
///         of `observability_indices` or `process_noise` differ from the
///         outputs, or of `alpha_poles` from the largest index;
///         loopid::Cancelled when `cancel` fires.
RecursiveResult recursive_estimate(const Dataset& data, const RecursiveOptions& options,
                                   const CancelToken* cancel = nullptr);

/// A change of the plant during the record, found on the same regressors: the
/// split sample c minimising the total residual of separate batch fits on
/// [start, c) and [c, N) (least-squares change point), tested against the
/// single fit with the likelihood ratio ((N'/τ) log(RSS_1/RSS_2) ~ χ²_d, d the
/// number of free parameters, τ the integrated autocorrelation time of the
/// single-fit residual: the fixed-α predictor leaves coloured residuals) and a
/// Bonferroni factor for the candidates. The statistic uses least squares on
/// every record (a detection statistic, not an estimate: a change of the
/// plant changes the best least-squares fit too); the segment models are
/// `recursive_estimate`'s with the options given (instruments included).
/// Reported as `recursive.parameter_change` of the result (a parameter jump is
/// also visible in the θ trajectory; the diagnosis' `time_variation` is a
/// separate test of core/diagnosis).
struct ParameterChange {
  bool detected = false;
  Eigen::Index change_sample = -1;  ///< first sample of the second segment (data index)
  double change_time_s = 0.0;       ///< t0 + change_sample · dt
  double statistic = 0.0;           ///< N' log(RSS_1 / RSS_2), summed over outputs
  int dof = 0;                      ///< free parameters over all outputs
  double p_value = 1.0;             ///< χ² survival × number of candidates (capped at 1)
  int candidates = 0;
  double correlation_time = 1.0;    ///< largest τ over the outputs
  StateSpace before, after;         ///< models of the two segments
  /// DC-gain ratio after/before, q × m (entrywise; NaN where the gain before is ~0).
  Eigen::MatrixXd gain_ratio;
};

/// Searches change points on a grid of candidate samples.
/// \param data          the data `fitted` was estimated on.
/// \param options       the options of that estimate (detrend, R, P(0); the
///                      segment models use them with Q = 0).
/// \param fitted        a successful `recursive_estimate` of `data` with
///                      `options`: its indices, α and transient are used.
/// \param candidates    grid size (evenly spaced split samples; duplicates dropped).
/// \param min_segment   shortest segment in samples; 0 = max(10 × parameters, N'/10),
///                      N' = N − transient.
/// \param significance  detection level of the Bonferroni-corrected p-value.
/// \return the best split with its statistic and p-value, and the models and
///         DC-gain ratio of the two segments. No status: `detected` = false
///         with `candidates` = 0 when the record is shorter than two minimum
///         segments; `before`, `after` and `gain_ratio` are empty when a
///         segment fit fails, `gain_ratio` also when I − A of a segment model
///         is singular.
/// \param cancel        polled inside the regressor, Gram and segment-fit loops (may be null).
/// \throws std::invalid_argument when `fitted.status` is not kSuccess or its
///         structure does not fit `data`; loopid::Cancelled when `cancel` fires.
ParameterChange detect_parameter_change(const Dataset& data, const RecursiveOptions& options,
                                        const RecursiveResult& fitted, int candidates = 200,
                                        Eigen::Index min_segment = 0, double significance = 1e-3,
                                        const CancelToken* cancel = nullptr);

/// The result of `identify_recursive`.
struct RecursiveIdentifyResult {
  IdentifyResult result;   ///< model, Markov parameters, modes, validation; `method = kRecursive`
  RecursiveResult recursive;
  ParameterChange change;  ///< `detect_parameter_change` on the identification data
};

/// The job-level pipeline of `method: recursive` (the skeleton of
/// core/okid/pipeline.hpp): the order (when neither `recursive.order` nor
/// indices are given) comes from the Hankel singular values of an OKID/OCID
/// run on the same data (`options.era.order` given is used as is); α (when not
/// given) from that run's Kalman predictor; that run's identified controller
/// closes the loop in closed-loop validation when no controller is given. The
/// OKID/OCID run is made when the order or α is wanted from it or the data
/// are closed loop.
/// \param identification  identification data (time domain).
/// \param validation      validation data (null = unit step responses instead).
/// \param options         OKID/OCID settings of the order run (its `method` is
///                        replaced by auto), `era.order`, `era` of the Hankel
///                        singular values, `validation`; `refine` and `pem`: the
///                        prediction-error refinement (core/okid/pem.hpp) of the
///                        recursive model into `result.model` (auto = on when the
///                        instruments came from the reference; kept only when
///                        the one-step cost falls; `result.refinement` says).
///                        `recursive.model` stays the model of θ.
/// \param recursive       the estimator's settings (`recursive_estimate`).
/// \param prior           analytical model validated the same way (may be null).
/// \param prior_controller the controller that ran (may be null).
/// \param cancel          cancellation token (may be null).
/// \return `result.status`: kSuccess; kInvalidInput (`options` or `recursive`
///         invalid; the messages print field and value); the failure status of
///         the OKID/OCID run when the order was to come from it (its message
///         prefixed); the failure statuses of `recursive_estimate`; kCancelled.
///         `recursive` and `change` are set on success.
/// \throws std::invalid_argument when the data are inconsistent, the prior's
///         channels or dt differ from the data's, the validation data's
///         channels differ, or `recursive_estimate` throws.
RecursiveIdentifyResult identify_recursive(const Dataset& identification, const Dataset* validation,
                                           const IdentifyOptions& options, const RecursiveOptions& recursive,
                                           const StateSpace* prior = nullptr, const Controller* prior_controller = nullptr,
                                           const CancelToken* cancel = nullptr);

}  // namespace loopid
