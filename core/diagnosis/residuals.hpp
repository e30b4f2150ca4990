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
  double peak_width = 0.0; ///< bins where power is above half the peak
};

/// Periodogram of the rows of e (summed, each normalised), by a direct DFT on
/// a grid of `bins` frequencies in (0, π); returns the largest line and its
/// height over the median floor.
Spectrum largest_line(const Eigen::MatrixXd& e, int bins, const CancelToken* cancel = nullptr);

/// Integrated autocorrelation time of each row of a residual (q×N), averaged
/// with the rows' energies as weights: 1 + 2 Σ ρ(l) over the initial positive
/// run of the autocorrelation (lags up to N/10). N/τ is the number of
/// effectively independent samples of the residual.
double correlation_time(const Eigen::MatrixXd& e, const CancelToken* cancel = nullptr);

/// Whitening filters of the rows of a residual (rows × N): per row the AR(p)
/// prediction-error filter a(q) = 1 + a_1 q⁻¹ + … + a_p q⁻ᵖ by Yule–Walker
/// (Levinson–Durbin on the biased autocorrelation, so a(q) is minimum phase),
/// scaled by the inverse innovation standard deviation.
struct Whitening {
  std::vector<Eigen::VectorXd> a;  ///< per row: 1, a_1 … a_p, times 1/σ
  int order = 0;
  /// Row i of the result is the filtered row i of `e` from sample p on.
  Eigen::MatrixXd apply(const Eigen::MatrixXd& e) const;
};

/// The filters of the rows of `e`, order min(order, N/4).
Whitening whitening(const Eigen::MatrixXd& e, int order);

/// Significance of a candidate's cost reduction on the identification data.
struct Significance {
  double p_value = 1.0;
  std::string text;  ///< the test and its figures, for the evidence (empty: not tested)
};

/// Tests `after` (the extension, `parameters` added) against `before` (the
/// baseline), both evaluated on the identification data (`rows` stacked
/// channels × N samples): χ² = ΔJ·N'/(τ·J) of the residuals whitened by the
/// extension's AR filter, `parameters` degrees of freedom.
Significance significance(const Evaluation& after, const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                          int parameters, const CancelToken* cancel = nullptr);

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
