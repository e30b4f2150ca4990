#pragma once
/// \file frequency.hpp
/// Frequency-domain state-space identification (SSFD, okid-ocid-ssfd-notes.txt §9).
///
/// Data: FRF samples G(z_k) (q × m) at z_k = exp(j 2π f_k dt), optional weights
/// w_k ≥ 0. Fit (§9.2): minimise Σ_k w_k² ‖G(z_k) − Ĝ(z_k)‖² in two linear
/// steps, Markov parameters from a matrix-fraction curve fit, then ERA.
///
/// LMFD (§9.3): G = Q̄⁻¹R̄, Q̄(z) = I_q + Σ_{i=1..p} Q̄_i z^{−i}, R̄(z) = Σ_{i=0..p} R̄_i z^{−i}.
/// Q̄ G = R̄ gives, per frequency, G(z_k) = Θ̄ Φ̄_k with
///   Θ̄ = [−Q̄_1 … −Q̄_p  R̄_0 … R̄_p],   Φ̄_k = [G z_k^{−1}; …; G z_k^{−p}; I_m; z_k^{−1} I_m; …; z_k^{−p} I_m];
/// Θ̄ real: [Re Ψ̄  Im Ψ̄] = Θ̄ [Re Φ̄  Im Φ̄] (the stacked Re/Im system of §9.3),
/// solved by least squares with column k scaled by w_k.
/// Markov parameters (§9.3): Y_0 = R̄_0, Y_k = R̄_k − Σ_{i=1..min(k,p)} Q̄_i Y_{k−i}
/// (R̄_k = 0 for k > p): the coefficients of z^{−k} in Q̄ G = R̄.
///
/// RMFD (§9.4): G = R Q⁻¹, Q(z) = I_m + Σ Q_i z^{−i}: G(z_k) = Φ_k Θ with
///   Φ_k = [G z_k^{−1} … G z_k^{−p}  I_q  z_k^{−1} I_q … z_k^{−p} I_q],  Θ = [−Q_1; …; −Q_p; R_0; …; R_p],
/// [Re Ψ; Im Ψ] = [Re Φ; Im Φ] Θ; Markov Y_0 = R_0, Y_k = R_k − Σ_{i=1..min(k,p)} Y_{k−i} Q_i.
///
/// Canonical realisations as a check: LMFD → observable form (§9.3)
///   A = [0 … 0 −Q̄_p; I … 0 −Q̄_{p−1}; …; 0 … I −Q̄_1], B = [R̄_p − Q̄_p D; …; R̄_1 − Q̄_1 D],
///   C = [0 … 0 I_q], D = R̄_0 (pq states);
/// RMFD → controllable form (§9.4)
///   A = [0 I … 0; …; 0 … 0 I; −Q_p … −Q_1], B = [0; …; 0; I_m],
///   C = [R_p − R_0 Q_p … R_1 − R_0 Q_1], D = R_0 (pm states).
///
/// FRF from time data (H1, Welch): Hann-windowed segments of length L with 50 %
/// overlap; per bin, cross-spectra S_ab = Σ_segments A(f) B(f)ᴴ. Open loop,
/// Ĝ = S_yu S_uu⁻¹ (H1). With a reference r (closed loop) the H1 estimate
/// against u is biased by the feedback, so Ĝ = S_yr S_ur⁻¹ (r is independent
/// of the noise). Resolution 1/(L dt).
///
/// Sources (core/methods/frequency/): frf.cpp (FRF data, Welch, FRF errors),
/// mfd_fit.cpp (the matrix-fraction fits), identify.cpp (`identify_frequency`),
/// pipeline.cpp (`identify_frequency_frf`, `identify_frequency_data`).

#include <Eigen/Dense>
#include <complex>
#include <string>
#include <vector>

#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"
#include "core/okid/era.hpp"
#include "core/okid/identify.hpp"
#include "core/okid/uncertainty.hpp"
#include "core/okid/uncertainty.hpp"

namespace loopid {

/// FRF samples: f [Hz] increasing in [0, Nyquist), G[k] q × m, weights (empty = ones).
/// The one type of frequency-response data: the FRF CSV parser of the API
/// (api/csv.hpp `parse_frf_csv`) and the Welch estimate both produce it.
struct FrequencyData {
  double dt = 1.0;
  Eigen::VectorXd f;
  Eigen::VectorXd w;
  std::vector<Eigen::MatrixXcd> G;
  int num_outputs() const { return G.empty() ? 0 : static_cast<int>(G.front().rows()); }
  int num_inputs() const { return G.empty() ? 0 : static_cast<int>(G.front().cols()); }
  /// Throws std::invalid_argument when sizes or frequencies are inconsistent.
  void check_consistent() const;
};

/// Frequency response of `model` at the frequencies of `data` (f in Hz);
/// `cancel` (may be null) is polled between the frequencies (one complex LU
/// of the n×n resolvent each, which no checkpoint splits).
std::vector<Eigen::MatrixXcd> frequency_response(const StateSpace& model, const Eigen::VectorXd& f,
                                                 const CancelToken* cancel = nullptr);

struct WelchOptions {
  /// Segment length L (samples); 0 = automatic: the largest power of two
  /// ≤ N/8, at least 32 (and ≤ N).
  int segment_length = 0;
  double overlap = 0.5;  ///< fraction of L shared by consecutive segments
  /// With a reference in the data, estimate G = S_yr S_ur⁻¹ (closed loop);
  /// false = H1 against u always.
  bool use_reference = true;
  /// Messages print field and value ("segment_length = 3, must be 0 (auto) or >= 8").
  bool is_valid(std::string* why) const;
};

struct WelchResult {
  Status status = Status::kNotRun;
  std::string message;
  FrequencyData frf;  ///< bins 1 … L/2 − 1 (DC and Nyquist excluded)
  int segment_length = 0, segments = 0;
  double overlap = 0.5;
  double resolution_hz = 0.0;
  std::string window = "hann";
  std::string estimator;  ///< "H1: S_yu S_uu^-1" or "S_yr S_ur^-1 (reference)"
  /// Multiple coherence of each output with the excitation, per bin (q × bins).
  Eigen::MatrixXd coherence;
};

/// FRF estimate from time-domain data (means removed per segment): H1 against
/// u, or S_yr S_ur⁻¹ with the reference (or feedback) signal of `data` when
/// `options.use_reference`.
/// \param data     time-domain data, N ≥ the segment length.
/// \param options  segment length, overlap, whether to use the reference.
/// \return the FRF at bins 1 … L/2 − 1 with the coherence and the settings
///         used. `status`: kSuccess; kInvalidInput (`options.is_valid` fails);
///         kNotEnoughData (fewer samples than the segment length, or an
///         automatic length below 8); kNoExcitation (the cross-spectrum of u
///         with the excitation is singular at some bin).
/// \throws std::invalid_argument when `data` is inconsistent; Cancelled when
///         `cancel` (may be null, polled between the segments) is set.
WelchResult estimate_frf(const Dataset& data, const WelchOptions& options, const CancelToken* cancel = nullptr);

/// Welch auto-spectrum (Hann, 50 % overlap) of every row of `x`, summed over
/// rows, at bins 0 … L/2 (frequencies k/(L dt)); `f` receives the frequencies.
/// `cancel` (may be null) is polled between the segments.
Eigen::VectorXd welch_power(const Eigen::MatrixXd& x, double dt, int segment_length, Eigen::VectorXd* f,
                            const CancelToken* cancel = nullptr);

enum class MatrixFraction { kLeft, kRight };
const char* to_string(MatrixFraction form);

/// A matrix-fraction fit: Q_i, R_i (LMFD: Q̄_i q × q, R̄_i q × m; RMFD: Q_i m × m, R_i q × m).
struct MfdFit {
  MatrixFraction form = MatrixFraction::kLeft;
  int degree = 0;                     ///< p
  std::vector<Eigen::MatrixXd> Q;     ///< Q_1 … Q_p (index i−1)
  std::vector<Eigen::MatrixXd> R;     ///< R_0 … R_p
  double weighted_residual = 0.0;     ///< ‖w (Q̄G − R̄)‖ of the linear equations, relative to ‖w G‖
  int rank = 0, unknowns = 0;         ///< numerical rank of the scaled regressor; real unknowns (all columns)
  Eigen::Index rows = 0;              ///< real equations (2 × frequencies × m for the LMFD, × q for the RMFD)
};

/// LMFD (§9.3) or RMFD (§9.4) linear least-squares fit of degree p ≥ 1.
///
/// With `previous` (a fit of the same form and channels): one
/// Sanathanan–Koerner step. The equation error of the LMFD at z_k is
///   E_k = Q̄(z_k) G_k − R̄(z_k) = Q̄(z_k) (G_k − Ĝ(z_k)),
/// so it weights the output error by Q̄(z_k), smallest exactly at the
/// resonances. Weighting by W_k = Q̄_prev(z_k)⁻¹ (the previous denominator),
///   min Σ_k w_k² ‖W_k (Θ̄ Φ̄_k − G_k)‖_F²,  vec: (Φ̄_kᵀ ⊗ W_k) vec Θ̄ = vec(W_k G_k),
/// is linear in Θ̄ and tends to the output error G_k − Ĝ_k as Q̄ → Q̄_prev
/// (Sanathanan & Koerner, IEEE TAC 8, 1963). RMFD: E_k = (G_k − Ĝ_k) Q(z_k),
/// weighted on the right by V_k = Q_prev(z_k)⁻¹: (V_kᵀ ⊗ Φ_k) vec Θ = vec(G_k V_k).
/// The outputs' (columns') equations no longer decouple: one solve of
/// 2·K·q·m real rows and d·q (d·m) unknowns.
MfdFit fit_matrix_fraction(const FrequencyData& data, MatrixFraction form, int degree,
                           const MfdFit* previous = nullptr);

/// The fit's denominator at z: Q̄(z) = I_q + Σ Q̄_i z^{−i} (LMFD) or
/// Q(z) = I_m + Σ Q_i z^{−i} (RMFD).
Eigen::MatrixXcd mfd_denominator(const MfdFit& fit, std::complex<double> z);

/// The fit's response Ĝ(z) = Q̄(z)⁻¹ R̄(z) (LMFD) or R(z) Q(z)⁻¹ (RMFD).
Eigen::MatrixXcd mfd_response(const MfdFit& fit, std::complex<double> z);

/// What the grid can support of `model`'s modes, for the result's warnings:
/// `frequency_grid_too_coarse` for an underdamped mode (0 < ζ < 0.5) inside
/// the measured band with fewer than 5 frequencies in its half-power band
/// [f_n (1 − ζ), f_n (1 + ζ)] (its frequency and damping are then not
/// resolved by the data), `mode_outside_band` for a mode above the highest or
/// below the lowest measured frequency (extrapolated). `remedy` ends the
/// coarse-grid detail (what the user can do about it).
std::vector<ResultWarning> frequency_grid_warnings(const FrequencyData& data, const StateSpace& model,
                                                   const std::string& remedy = "measure a finer grid near it");

/// System Markov parameters Y_0 … Y_count of a fit (recursions of §9.3/§9.4).
std::vector<Eigen::MatrixXd> mfd_markov(const MfdFit& fit, int count);

/// Observable (LMFD) or controllable (RMFD) canonical realisation of a fit.
StateSpace canonical_realization(const MfdFit& fit, double dt);

/// Weighted relative FRF error ‖w (G − Ĝ)‖_F / ‖w G‖_F over all frequencies.
double frf_relative_error(const FrequencyData& data, const std::vector<Eigen::MatrixXcd>& fitted);

/// Per channel (i, j), row-major over outputs then inputs:
/// 100 (1 − ‖w (G_ij − Ĝ_ij)‖ / ‖w G_ij‖).
Eigen::VectorXd frf_fit_percent(const FrequencyData& data, const std::vector<Eigen::MatrixXcd>& fitted);

/// Output-error refinement of a model fitted to an FRF:
///   min_θ Σ_k w_k² ‖G_k − Ĝ(z_k; θ)‖_F²,  Ĝ(z) = C (zI − A)⁻¹ B + D,
/// by Levenberg–Marquardt (Marquardt's diagonal scaling) over a real modal
/// realisation: A = blockdiag(λ_i, [σ_j ω_j; −ω_j σ_j]) (n parameters: one per
/// real pole, two per pair σ ± jω), B, C and D free. With R_b = (zI − A_b)⁻¹
/// of block b (1/(z − λ), or [z−σ, ω; −ω, z−σ] / ((z−σ)² + ω²)) the
/// derivatives are ∂Ĝ/∂λ = C_b R_b² B_b, ∂Ĝ/∂σ = C_b R_b² B_b,
/// ∂Ĝ/∂ω = C_b R_b E R_b B_b (E = [0 1; −1 0]), ∂Ĝ/∂B_ij = (C R)_{:i} e_jᵀ,
/// ∂Ĝ/∂C_li = e_l (R B)_{i:}, ∂Ĝ/∂D_lj = e_l e_jᵀ. The modal form is well
/// conditioned for lightly damped modes, where the linear fits are weakest.
/// Stability (default): poles outside the unit circle are reflected to 1/p̄
/// before the first step, and steps that leave the circle are rejected.
/// A real pole stays real and a pair stays a pair.
struct FrfRefineOptions {
  int max_iterations = 100;          ///< Levenberg–Marquardt iterations; 0 = no refinement
  bool allow_unstable = false;       ///< true: poles may leave the unit circle (FRFs of unstable plants)
  double relative_tolerance = 1e-10; ///< stop when an accepted step lowers the cost by less (relative)
  /// Per-entry weights ω_k (q × m, one per frequency) multiplying w_k: the
  /// cost is Σ_k Σ_ij (w_k ω_k,ij |G_k,ij − Ĝ_k,ij|)². Empty = all ones.
  /// `identify_frequency` fills them from `FrequencyOptions::relative_weighting`.
  std::vector<Eigen::MatrixXd> entry_weights;
  /// Messages print field and value ("refine_iterations = -1, must be >= 0").
  bool is_valid(std::string* why) const;
};

struct FrfRefinement {
  Status status = Status::kNotRun;   ///< kSuccess (ran), kNotRun (off), kRankDeficient (no modal basis)
  std::string message;
  bool applied = false;              ///< the refined model replaced the start model
  int iterations = 0;
  double error_before = 0.0, error_after = 0.0;  ///< weighted relative FRF error (frf_relative_error)
  std::string parameterization, stability_rule;
};

/// Refines `model` in place (when the refinement lowers the error, or made an
/// unstable start stable) and reports what it did; `feedthrough` = false
/// keeps D = 0. K is set to zero (an FRF carries no noise model).
/// 	hrows std::invalid_argument when the model's channels differ from the
///         FRF's; loopid::Cancelled when `cancel` (may be null) fires.
FrfRefinement refine_frf_model(const FrequencyData& data, bool feedthrough, const FrfRefineOptions& options,
                               StateSpace* model, const CancelToken* cancel = nullptr);

struct FrequencyOptions {
  /// Matrix-fraction degree p (0 = automatic: for each form, the p in
  /// 1 … p_max minimising K' log(RSS_p / K') + 2 · unknowns, K' = 2 · frequencies · channels;
  /// p_max = ceil(max_order / q) for the LMFD, ceil(max_order / m) for the RMFD,
  /// bounded by the equations available). A given p must not have more
  /// unknowns per column than real equations.
  int degree = 0;
  /// Both forms are fitted and realised; the one whose ERA model has the smaller
  /// weighted FRF error is kept (`both = false` with `form` fixes one).
  bool both = true;
  MatrixFraction form = MatrixFraction::kLeft;
  EraOptions era;  ///< model order (0 = from the Hankel singular values), max_order (default 30), Hankel sizes
  /// After ERA, refit B and D by weighted linear least squares on the FRF with
  /// A and C fixed (Ĝ is linear in B, D).
  bool refit_input_matrices = true;
  /// Sanathanan–Koerner reweightings of the chosen degree's fit (each weights
  /// the equations by the previous fit's inverse denominator; the iterate
  /// with the smallest output error is kept). 0 = the plain linear fit.
  int sk_iterations = 20;
  /// The output-error refinement of the realised model (`refine_frf_model`).
  FrfRefineOptions refine;
  /// The estimation weighs each entry's error relative to its measured
  /// magnitude, ω_k,ij = 1 / max(|G_k,ij|, 1e-3 max_k |G_k,ij|) (times the data's
  /// w_k): the errors of a measured FRF scale with its magnitude (the
  /// variance of an H1 estimate is (1 − γ²)/(2 n_seg γ²) |G|²), so this is the
  /// maximum-likelihood weighting for them. The Sanathanan–Koerner fits use
  /// the frequency's scalar share 1/‖G_k‖_F · √(q m). false: absolute errors
  /// (times w_k). The reported fits (`fit_percent`, `relative_error`) use the
  /// data's w_k only.
  bool relative_weighting = true;
  /// With relative weighting, the refinement runs a second time with the
  /// weights from the refined model's own FRF, ω_k,ij = 1 / max(|Ĝ_k,ij|, …):
  /// a weight from the measured |G| correlates with the measurement's error
  /// (for G = G₀(1 + ε), E[ε / |1 + ε|²] ≠ 0), and biases the fit; the
  /// model's magnitude does not. `identify_frequency_frf` (FRF data) sets
  /// it; on time data the model is refined on the time data, so it is not.
  bool model_weights = false;
  /// Messages print field and value ("degree = -1, must be >= 0 (0 = auto)").
  bool is_valid(std::string* why) const;
};

struct FrequencyFitSummary {
  MfdFit fit;
  int sk_iterations = 0;          ///< reweightings run
  double sk_output_error = 0.0;   ///< output error ‖w (G − Q̄⁻¹R̄)‖ / ‖w G‖ of the kept fit
  double linear_output_error = 0.0;  ///< the same of the plain linear fit
  /// `frequency_grid_too_coarse` for a better-scoring order that was not kept
  /// because the grid does not resolve one of its modes.
  std::vector<ResultWarning> warnings;
  std::vector<std::pair<int, double>> degree_candidates;  ///< (p, criterion)
  std::string degree_rule;
  EraResult era;
  StateSpace model;
  double model_error = 0.0;      ///< frf_relative_error of the ERA (+ refit) model
  double canonical_error = 0.0;  ///< frf_relative_error of the canonical realisation
  bool ok = false;
  std::string message;
};

struct FrequencyResult {
  Status status = Status::kNotRun;
  std::string message;
  StateSpace model;
  EraResult era;  ///< ERA of the chosen fit's Markov parameters
  std::vector<Eigen::MatrixXd> markov;  ///< Y_0 … of the chosen fit
  FrequencyFitSummary lmfd, rmfd;
  MatrixFraction chosen = MatrixFraction::kLeft;
  std::string chosen_rule;
  bool input_matrices_refit = false;
  std::vector<Eigen::MatrixXcd> fitted;  ///< model FRF at the data frequencies
  Eigen::VectorXd fit_percent;           ///< per channel
  double relative_error = 0.0;
  std::string solver;  ///< how the chosen fit's linear equations were solved
  FrfRefinement refinement;  ///< output-error refinement of the chosen form's model
  /// The refinement's per-entry weights ω_k (FrfRefineOptions::entry_weights; empty = ones).
  std::vector<Eigen::MatrixXd> entry_weights;
  /// Facts the user must see (`frequency_grid_too_coarse`, `mode_outside_band`).
  std::vector<ResultWarning> warnings;
};

/// SSFD identification from FRF data: per form (both, or `options.form`)
/// the degree, the linear fit, ERA on its Markov parameters and the optional
/// refit of B and D; the form whose model has the smaller weighted FRF error
/// is kept.
/// \param data                  the FRF (f, G, optional weights; dt of the model).
/// \param options               degree, forms, ERA settings, refit.
/// \param estimate_feedthrough  estimate D (= Y_0, and in the refit); false:
///                              D = 0 (the pipelines pass
///                              `IdentifyOptions::estimate_feedthrough`).
/// \param cancel                polled between the degree candidates (may be null).
/// \return the model, its ERA, the Markov parameters of the chosen fit, both
///         forms' summaries and the model FRF with its fit. `status`:
///         kSuccess; kInvalidInput (`options.is_valid` fails); kRankDeficient
///         (no form could be realised: ERA failed, the realisation is not
///         finite, or a given degree has more unknowns than equations; the
///         message joins the forms' reasons).
/// \throws std::invalid_argument when `data` is inconsistent;
///         loopid::Cancelled when `cancel` fires.
FrequencyResult identify_frequency(const FrequencyData& data, const FrequencyOptions& options,
                                   bool estimate_feedthrough, const CancelToken* cancel = nullptr);

/// The job-level pipeline of `method: frequency`. `frf` holds the data FRF the
/// model was fitted to; `welch` is set when it was estimated from time data.
struct FrequencyIdentifyResult {
  IdentifyResult result;
  FrequencyResult frequency;
  FrequencyData frf;
  bool estimated = false;
  WelchResult welch;
};

/// From FRF data, on the skeleton of core/okid/pipeline.hpp: the FRF fitted
/// by `identify_frequency` with `frequency` (`options.era.order` used when
/// `frequency.era.order` is 0; D estimated when
/// `options.estimate_feedthrough`). With a time-domain `validation` dataset
/// the model (and the prior) are validated on it about its own means; without,
/// their unit step responses are reported.
/// \param frf               the FRF data (its dt is the model's).
/// \param validation        time-domain validation data (may be null).
/// \param options           `era.order`, `estimate_feedthrough`, `validation`
///                          (the ARX settings are not used).
/// \param frequency         the fit's settings (degree, forms, ERA, refit).
/// \param prior             analytical model validated the same way (may be null).
/// \param prior_controller  closes the loop in closed-loop validation (may be null).
/// \param cancel            cancellation token (may be null).
/// \return `result.status`: kSuccess; kInvalidInput (`options` or `frequency`
///         invalid; the messages print field and value); kRankDeficient (of
///         `identify_frequency`); kCancelled.
/// \throws std::invalid_argument when `frf` is inconsistent, the prior's
///         channels or dt differ from the FRF's, or the validation data's
///         channels differ from the model's.
/// The covariance of the FRF fit's A, B, C, D (K = 0 and x̂(0) fixed) from its
/// own weighted least squares, Σ_k Σ_ij |w_k ω_k,ij (G_ij(θ; z_k) − Ĝ_ij,k)|²
/// (`weights` ω, empty = ones; w from `data`): the sandwich H⁺ M H⁺ with
/// H = Σ J_kᴴJ_k (real form) and M = Σ_k J_kᵀ diag(σ̂²_k) J_k (FRF errors
/// independent across frequencies), σ̂²_k,ij the error variance of entry ij
/// pooled over the 21 nearest frequencies from residuals with each
/// frequency's leverage undone, (I − J_k H⁺ J_kᵀ)^(-1/2) e_k (HC2);
/// restricted to the basis-free directions. Its parameters are those of the
/// prediction-error covariance (core/okid/uncertainty.hpp), so every
/// propagation applies. status kSuccess, or kRankDeficient / kNotEnoughData
/// with the reason.
ParameterCovariance frequency_fit_covariance(const FrequencyData& data, const std::vector<Eigen::MatrixXd>& weights,
                                            const StateSpace& model, bool with_feedthrough);

FrequencyIdentifyResult identify_frequency_frf(const FrequencyData& frf, const Dataset* validation,
                                               const IdentifyOptions& options, const FrequencyOptions& frequency,
                                               const StateSpace* prior = nullptr,
                                               const Controller* prior_controller = nullptr,
                                               const CancelToken* cancel = nullptr);

/// From time data, on the skeleton of core/okid/pipeline.hpp: means removed,
/// FRF estimated by Welch (with the reference when there is one), fitted like
/// `identify_frequency_frf`, and the model validated like `identify` (a
/// closed-loop validation uses the given controller, else the one OCID
/// identifies on the same data with `options`).
/// \param identification    time-domain identification data.
/// \param validation        validation data (null = unit step responses instead).
/// \param options           `era.order`, `estimate_feedthrough`, `validation`,
///                          and the OKID/OCID settings of the controller run.
/// \param frequency         the fit's settings.
/// \param welch             the FRF estimate's settings.
/// \param prior, prior_controller, cancel  as for `identify_frequency_frf`.
/// \return `result.status`: kSuccess; kInvalidInput (`options`, `frequency`
///         or `welch` invalid); the failure statuses of `estimate_frf`
///         (kNotEnoughData, kNoExcitation) and of `identify_frequency`
///         (kRankDeficient); kCancelled. A failed controller run is not a
///         failure (the validation then runs without that controller).
/// \throws std::invalid_argument when the data are inconsistent, the prior's
///         channels or dt differ from the data's, or the validation data's
///         channels differ.
FrequencyIdentifyResult identify_frequency_data(const Dataset& identification, const Dataset* validation,
                                                const IdentifyOptions& options, const FrequencyOptions& frequency,
                                                const WelchOptions& welch, const StateSpace* prior = nullptr,
                                                const Controller* prior_controller = nullptr,
                                                const CancelToken* cancel = nullptr);

}  // namespace loopid
