#pragma once
/// \file residuals.hpp
/// Internal to core/diagnosis: analysis of simulation residuals — the
/// baseline's (starting values and evidence for the causes) and the
/// significance test of a candidate's cost reduction.

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "core/diagnosis/evaluation.hpp"
#include "core/okid/validate.hpp"

namespace loopid::diagnosis {

/// Order of the AR whitening filter of the significance test: enough for the
/// closed-loop noise response of a plant and an observer-based controller of
/// a few states each.
constexpr int kWhiteningOrder = 20;

struct Spectrum {
  double omega = 0.0;      ///< rad/sample of the largest line
  double over_floor_db = 0.0;
  double peak_width = 0.0; ///< DFT bins (2π/N) of the contiguous run above half the peak (a line: about 1)
};

/// The smallest FFT length >= n whose prime factors are 2, 3 and 5.
Eigen::Index fast_fft_size(Eigen::Index n);

/// Periodogram of the rows of e (summed, each normalised by its energy) by an
/// FFT zero-padded to at least 4N (bins 2π/(4N) apart), from one DFT bin
/// 2π/N up to π; returns the largest line, its height over the median floor
/// and its width in DFT bins.
Spectrum largest_line(const Eigen::MatrixXd& e, const CancelToken* cancel = nullptr);

/// The screen of a line at ω (rad/sample) in the rows of e: per row the
/// periodogram at ω (the largest of the DFT bins within one bin) over the
/// median of the bins 3..24 away on either side, x_i. Without a line a
/// periodogram ordinate is exponential, so P(x > t) = 2^−t; the p-value is the
/// smallest row's, times the rows and N/2 frequencies (the line is the
/// largest of the band's).
double line_screen_p_value(const Eigen::MatrixXd& e, double omega);

/// Phase coherence of the component at ω (rad/sample) of the rows of e over
/// `segments` equal parts of the record: with z_s,i = Σ_{k in part s}
/// e_i(k) e^{−iωk} (absolute k, so a steady sinusoid keeps its phase),
/// C = Σ_i |Σ_s z_s,i|² / (segments · Σ_i Σ_s |z_s,i|²) in [0, 1]. A
/// sinusoid gives C near 1; noise (a resonance of the noise response too,
/// once a part is longer than its coherence time) about 1/segments, with
/// P(C > c) ≈ (1 − c)^(segments − 1).
double line_coherence(const Eigen::MatrixXd& e, double omega, int segments);

/// Integrated autocorrelation time of each row of a residual (q×N), averaged
/// with the rows' energies as weights: 1 + 2 Σ ρ(l) over the initial positive
/// run of the autocorrelation (lags up to N/10). N/τ is the number of
/// effectively independent samples of the residual.
double correlation_time(const Eigen::MatrixXd& e, const CancelToken* cancel = nullptr);

/// Whitening filters of the rows of a residual (rows × N): per row the AR(p)
/// prediction-error filter a(q) = 1 + a_1 q⁻¹ + … + a_p q⁻ᵖ by Burg's method
/// (minimum phase; resolves lightly damped resonances of the noise), scaled
/// by the inverse innovation standard deviation.
struct Whitening {
  std::vector<Eigen::VectorXd> a;  ///< per row: 1, a_1 … a_p, times 1/σ
  int order = 0;
  /// A joint filter (joint_whitening): ε_t = Σ_l A_l e_{t−l}, from the
  /// model e_t = Σ_l Φ_l e_{t−l} + C ε_t (C = `colouring`, A_0 its
  /// pseudo-inverse, A_l = −A_0 Φ_l); `a` is then empty. Rows of ε for
  /// directions without innovation are zero.
  std::vector<Eigen::MatrixXd> A;
  /// The colouring model both forms share: Φ_1 … Φ_p and C (per-row
  /// filters: diagonal, Φ_l = −a_l/a_0, C = 1/a_0).
  std::vector<Eigen::MatrixXd> Phi;
  Eigen::MatrixXd colouring;
  /// Row i of the result is the filtered row i of `e` from sample p on.
  Eigen::MatrixXd apply(const Eigen::MatrixXd& e) const;
};

/// The filters of the rows of `e`, order min(order, N/4).
Whitening whitening(const Eigen::MatrixXd& e, int order);

/// The joint whitening filter of the rows of `e` (a vector AR(p) model by
/// least squares, p = min(order, N/4), its innovations η decorrelated:
/// cov η = U Λ Uᵀ, ε = Λ^{-1/2} Uᵀ η), so ε is white in time and across rows
/// with unit covariance when the model holds. Directions of Λ below
/// kJointRankTolerance of its largest are dropped (weight 0). One row: as
/// whitening().
constexpr double kJointRankTolerance = 1e-9;
Whitening joint_whitening(const Eigen::MatrixXd& e, int order);

/// The lagged regressors of `x` (d rows) for the samples t = p + t0 …
/// p + t0 + len − 1: column j is z_t = [x_{t−1}; …; x_{t−p}] (d·p rows).
/// Long records are regressed in blocks of kRegressorBlock samples: a
/// d·p × N regressor matrix would not fit in memory.
constexpr Eigen::Index kRegressorBlock = 4096;
Eigen::MatrixXd lagged_regressors(const Eigen::MatrixXd& x, int p, Eigen::Index t0, Eigen::Index len);

/// Significance of a candidate's cost reduction on the identification data.
struct Significance {
  double p_value = 1.0;
  double chi2 = 0.0;
  std::string text;  ///< the test and its figures, for the evidence (empty: not tested)
};

/// The matched-filter statistic of the baseline's residual along the change
/// Δ of the simulation that an extension makes, both whitened by the
/// extension's AR filter (see residuals.cpp).
struct MatchedStatistic {
  bool valid = false;      ///< Δ ≠ 0 and the figures are finite
  double statistic = 0.0;  ///< S = ⟨e_before, Δ⟩ / (σ ‖Δ‖ √τ)
  double lambda = 0.0;     ///< ‖Δ‖²/(σ²τ): S's mean squared with the effect
  /// Effective correlation time of the whitened noise along Δ: its
  /// smoothed spectral density weighted by |Δ(f)|², over σ² (1 if white).
  double tau = 1.0;
  double samples = 0.0;    ///< whitened samples per channel
  int order = 0;           ///< of the whitening filter
};
/// The smoothed spectral density of whitened noise w (rows × L) that the
/// matched statistic's variance is taken from (residuals.cpp).
struct NoiseDensity {
  Eigen::Index M = 0, L = 0;  ///< FFT length (>= 2L) and samples
  std::vector<std::vector<double>> density;  ///< per row, M values
  double sigma2 = 0.0;        ///< mean square of w
};
NoiseDensity noise_density(const Eigen::MatrixXd& w, const CancelToken* cancel = nullptr);

/// The baseline's whitening, shared by many small changes of it (the
/// screen's probes): its filter, its whitened residual and that residual's
/// noise density.
struct SharedWhitening {
  Whitening filter;
  Eigen::MatrixXd whitened_before;
  NoiseDensity noise;
};
SharedWhitening shared_whitening(const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                                 const CancelToken* cancel = nullptr);

/// `shared` (may be null): the baseline's whitening, used instead of a filter
/// and a noise estimate from after's residual.
MatchedStatistic matched_statistic(const Evaluation& after, const Evaluation& before, Eigen::Index rows,
                                   Eigen::Index N, const CancelToken* cancel = nullptr,
                                   const SharedWhitening* shared = nullptr);

/// Tests `after` (the extension, `parameters` added) against `before` (the
/// baseline), both evaluated on the identification data (`rows` stacked
/// channels × N samples): S² of matched_statistic as χ² with `parameters`
/// degrees of freedom (S <= 0: p = 1).
Significance significance(const Evaluation& after, const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                          int parameters, const CancelToken* cancel = nullptr);

/// The held-out test of a candidate: whether the validation data show the
/// change of the simulation that the extension predicts.
struct HeldOut {
  double p_value = 1.0;    ///< one-sided, of the statistic below
  double statistic = 0.0;  ///< S: N(0, 1) without the effect
  double lambda = 0.0;     ///< ‖Δ‖²/(σ²τ): S's mean squared if the effect is real
  double z_needed = 0.0;   ///< the normal quantile of the level
  bool testable = false;   ///< √λ >= z_needed: the record can show the effect
  std::string text;
};

/// Tests `after` against `before`, both evaluated on the validation data
/// (`rows` stacked channels × N samples): the matched-filter statistic of
/// the baseline's residual along the predicted change Δ, both whitened by
/// the extension's AR filter (see residuals.cpp), at `level` (one-sided).
/// `fitted_here` counts the extension's parameters estimated on these data
/// themselves (the coefficients of a disturbance on a separate record): then
/// S² is tested as χ² with that many degrees of freedom (the change lies in
/// their span), else S one-sided as N(0, 1).
HeldOut held_out_test(const Evaluation& after, const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                      double level, int fitted_here = 0, const CancelToken* cancel = nullptr);

/// P(Z > z) of a standard normal Z.
double normal_upper_tail(double z);
/// z with P(Z > z) = p.
double normal_quantile_upper(double p);

/// The baseline's residual on the identification data.
struct BaselineResidual {
  Eigen::MatrixXd ey;     ///< q×N output residual y − ŷ
  bool finite = false;    ///< the residual (outputs, and inputs in closed loop) is finite
  ResidualAnalysis ra;    ///< correlations of ey and u (when finite)
  Spectrum line;          ///< largest periodogram line of the residual (when finite)
  std::string summary;    ///< per output: mean, its standard errors, whiteness and independence p-values
};

/// Analyses the baseline's simulation `sim` of `ident` (`closed`: its input
/// residual counts too), correlations up to `max_lag`. The analyses below
/// poll `cancel` (may be null) inside their loops.
BaselineResidual analyze_baseline_residual(const Dataset& ident, const ExtendedSignals& sim, bool closed,
                                           int max_lag, const CancelToken* cancel = nullptr);

}  // namespace loopid::diagnosis
