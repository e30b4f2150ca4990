// check_assumptions of core/okid/pipeline.hpp: whether the residuals of the
// identified model on its own data look like what the method assumes.
#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/model/simulate.hpp"
#include "core/okid/pipeline.hpp"
#include "core/okid/validate.hpp"

namespace loopid {

namespace {

/// Largest |ρ(l)| over the lags 1 … L of output i's autocorrelation.
double largest_autocorrelation(const ResidualAnalysis& ra, int i) {
  return ra.max_lag >= 1 ? ra.autocorrelation.row(i).tail(ra.max_lag).cwiseAbs().maxCoeff() : 0.0;
}

/// Largest |cross-correlation| of output i's residual with any excitation channel.
double largest_cross_correlation(const ResidualAnalysis& ra, int i) {
  double c = 0.0;
  for (const Eigen::VectorXd& v : ra.cross_correlation[static_cast<std::size_t>(i)]) c = std::max(c, v.cwiseAbs().maxCoeff());
  return c;
}

}  // namespace

void check_assumptions(IdentifyResult* res, const Dataset& identification, const CancelToken* cancel) {
  const StateSpace& model = res->model;
  if (model.order() == 0 && model.D.size() == 0) return;
  const Dataset d = remove_means(identification, res->operating_point);
  const Eigen::Index N = d.samples();
  const int q = d.num_outputs();
  const bool predictor = model.has_kalman_gain() && model.K.lpNorm<Eigen::Infinity>() > 0.0;
  Eigen::MatrixXd yhat;
  if (predictor) {
    StateSpace p = model;
    p.A = model.A - model.K * model.C;
    if (!p.is_stable(1e-9)) return;
    yhat = predict(model, d.u, d.y, Eigen::VectorXd(), cancel);
  } else {
    if (!model.is_stable(1e-9)) return;  // a free run of an unstable model diverges: nothing to test
    yhat = simulate(model, d.u, Eigen::VectorXd(), cancel);
  }
  // The start transient (zero initial state) is left out: the first tenth, at most 500 samples.
  const Eigen::Index skip = std::min<Eigen::Index>(N / 10, 500);
  const Eigen::Index rows = N - skip;
  const int lags = 20;
  if (rows < 10 * lags || !yhat.allFinite()) return;
  const Eigen::MatrixXd e = (d.y - yhat).rightCols(rows);
  const bool closed = d.has_reference() || d.has_feedback();
  const Eigen::MatrixXd x = (closed ? d.reference() : d.u).rightCols(rows);
  const ResidualAnalysis ra = analyze_residuals(e, x, lags, cancel);
  // Significant (p < 1e-4) and large enough to matter: a correlation above
  // both 0.05 and 4/√N' (4 standard errors), so that long records do not
  // flag effects too small to change the model.
  const double effect = std::max(0.05, 4.0 / std::sqrt(static_cast<double>(rows)));
  const char* source = closed ? "the reference r" : "the input u";
  for (int i = 0; i < q; ++i) {
    std::ostringstream s;
    s.precision(3);
    const double rho = largest_autocorrelation(ra, i);
    if (predictor && ra.whiteness_p_value(i) < 1e-4 && rho > effect) {
      s << "output " << i + 1 << ": the one-step prediction errors of the model on its identification data are not "
        << "white (Ljung-Box p = " << ra.whiteness_p_value(i) << " over lags 1-" << lags << ", largest |autocorrelation| "
        << rho << "): the model's noise description (K) or its order does not fit the data";
      res->warnings.push_back({"residuals_not_white", s.str()});
    }
    s.str("");
    const double cc = largest_cross_correlation(ra, i);
    if (ra.independence_p_value(i) < 1e-4 && cc > effect) {
      s << "output " << i + 1 << ": the " << (predictor ? "prediction" : "simulation") << " errors are correlated with "
        << source << " (p = " << ra.independence_p_value(i) << " over lags 0-" << lags << ", largest |correlation| " << cc
        << "): the model misses part of the response to " << source << " (order, delay, a nonlinearity or a bias of the "
        << "method under feedback)";
      res->warnings.push_back({"residuals_not_independent", s.str()});
    }
  }
}

}  // namespace loopid
