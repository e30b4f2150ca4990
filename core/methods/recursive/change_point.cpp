// detect_parameter_change of core/methods/recursive.hpp: the least-squares
// change point of the matchable-observable regressors and its χ² test.
#include <algorithm>
#include <cmath>
#include <limits>

#include "core/methods/recursive.hpp"
#include "core/methods/recursive/regressors.hpp"
#include "core/okid/validate.hpp"

namespace loopid {

namespace {

/// The candidate splits: `candidates` samples evenly over [start + min_seg, N − min_seg], duplicates dropped.
std::vector<Eigen::Index> candidate_splits(Eigen::Index start, Eigen::Index rows, Eigen::Index min_seg, int candidates) {
  std::vector<Eigen::Index> splits;
  for (int c = 0; c < candidates; ++c) {
    const Eigen::Index s = start + min_seg + (rows - 2 * min_seg) * c / std::max(1, candidates - 1);
    if (splits.empty() || s != splits.back()) splits.push_back(s);
  }
  return splits;
}

/// Gram-matrix least squares (diagonal scaling, complete orthogonal decomposition).
Eigen::VectorXd gram_solve(const Eigen::MatrixXd& G, const Eigen::VectorXd& b) {
  Eigen::VectorXd sc = G.diagonal().cwiseSqrt();
  for (Eigen::Index j = 0; j < sc.size(); ++j)
    if (!(sc(j) > 0)) sc(j) = 1.0;
  const Eigen::MatrixXd Gs = sc.cwiseInverse().asDiagonal() * G * sc.cwiseInverse().asDiagonal();
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(Gs);
  cod.setThreshold(1e-12);
  return Eigen::VectorXd(sc.cwiseInverse().asDiagonal() * cod.solve(Eigen::VectorXd(sc.cwiseInverse().asDiagonal() * b)));
}

/// Residual sum of squares of the least-squares fit with Gram G, moment b and yᵀy = yy.
double gram_rss(const Eigen::MatrixXd& G, const Eigen::VectorXd& b, double yy) {
  const Eigen::VectorXd th = gram_solve(G, b);
  return std::max(yy - b.dot(th), 1e-300 * std::max(yy, 1.0));
}

/// Adds output i's term (N'/τ) (log RSS_1 − log RSS_2(c)) to `stat[c]` for
/// every split c; returns τ, the integrated autocorrelation time of the
/// single-fit residual.
double add_output_statistic(const Eigen::MatrixXd& Xi, const Eigen::RowVectorXd& yi, Eigen::Index start,
                            const std::vector<Eigen::Index>& splits, const CancelToken* cancel,
                            std::vector<double>* stat) {
  const Eigen::Index N = Xi.cols(), rows = N - start;
  const double Np = static_cast<double>(rows);
  const Eigen::Index di = Xi.rows();
  // Prefix Gram matrices at the candidate splits.
  Eigen::MatrixXd G_total = Eigen::MatrixXd::Zero(di, di);
  Eigen::VectorXd b_total = Eigen::VectorXd::Zero(di);
  double yy_total = 0.0;
  std::vector<Eigen::MatrixXd> G_pre;
  std::vector<Eigen::VectorXd> b_pre;
  std::vector<double> yy_pre;
  std::size_t next = 0;
  CancelPoller poller(cancel, "change-point Gram sums");
  CancelStride stride(poller, static_cast<double>(di * (di + 2)));
  for (Eigen::Index k = start; k < N; ++k) {
    stride.at(k - start);
    while (next < splits.size() && splits[next] == k) {
      G_pre.push_back(G_total);
      b_pre.push_back(b_total);
      yy_pre.push_back(yy_total);
      ++next;
    }
    const auto x = Xi.col(k);
    G_total.noalias() += x * x.transpose();
    b_total.noalias() += x * yi(k);
    yy_total += yi(k) * yi(k);
  }
  const double rss1 = gram_rss(G_total, b_total, yy_total);
  // The fixed-α predictor is not the optimal one, so the residuals may be
  // coloured: the effective number of independent samples is N'/τ with
  // τ = 1 + 2 Σ ρ_k the integrated autocorrelation time of the single-fit
  // residual (initial positive sequence, lags up to 100).
  const Eigen::VectorXd th1 = gram_solve(G_total, b_total);
  const Eigen::VectorXd e = yi.segment(start, rows).transpose() - Xi.rightCols(rows).transpose() * th1;
  const double e0 = e.squaredNorm();
  double tau = 1.0;
  for (Eigen::Index lag = 1; lag <= std::min<Eigen::Index>(100, rows / 10) && e0 > 0; ++lag) {
    const double rho = e.head(rows - lag).dot(e.tail(rows - lag)) / e0;
    if (rho <= 0) break;
    tau += 2.0 * rho;
  }
  for (std::size_t c = 0; c < splits.size(); ++c) {
    const double r2 = gram_rss(G_pre[c], b_pre[c], yy_pre[c]) +
                      gram_rss(G_total - G_pre[c], b_total - b_pre[c], yy_total - yy_pre[c]);
    (*stat)[c] += (Np / tau) * (std::log(rss1) - std::log(std::max(r2, 1e-300)));
  }
  return tau;
}

/// Models of the two segments (the options with the same indices and α) and their DC-gain ratio.
void segment_models(const Dataset& data, const RecursiveOptions& options, const RecursiveResult& fitted,
                    Eigen::Index min_seg, const CancelToken* cancel, ParameterChange* out) {
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index N = data.samples();
  RecursiveOptions seg = options;
  seg.observability_indices = fitted.observability_indices;
  seg.alpha_poles = fitted.alpha_poles;
  seg.memory = std::numeric_limits<double>::infinity();
  seg.transient = static_cast<int>(std::min<Eigen::Index>(fitted.transient, min_seg / 4));
  const RecursiveResult a = recursive_estimate(data.segment(0, out->change_sample), seg, cancel);
  const RecursiveResult b = recursive_estimate(data.segment(out->change_sample, N - out->change_sample), seg, cancel);
  if (a.status != Status::kSuccess || b.status != Status::kSuccess) return;
  out->before = a.model;
  out->after = b.model;
  Eigen::FullPivLU<Eigen::MatrixXd> la(Eigen::MatrixXd::Identity(a.model.order(), a.model.order()) - a.model.A),
      lb(Eigen::MatrixXd::Identity(b.model.order(), b.model.order()) - b.model.A);
  if (!la.isInvertible() || !lb.isInvertible()) return;
  const Eigen::MatrixXd ga = a.model.C * la.solve(a.model.B), gb = b.model.C * lb.solve(b.model.B);
  out->gain_ratio.resize(q, m);
  for (int i = 0; i < q; ++i)
    for (int j = 0; j < m; ++j)
      out->gain_ratio(i, j) = std::abs(ga(i, j)) > 1e-12 * ga.norm() ? gb(i, j) / ga(i, j)
                                                                      : std::numeric_limits<double>::quiet_NaN();
}

}  // namespace

ParameterChange detect_parameter_change(const Dataset& data, const RecursiveOptions& options,
                                        const RecursiveResult& fitted, int candidates, Eigen::Index min_segment,
                                        double significance, const CancelToken* cancel) {
  LOOPID_THROW_UNLESS(fitted.status == Status::kSuccess, "the recursive fit did not succeed");
  ParameterChange out;
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index N = data.samples();
  const Dataset d = options.detrend ? detrend(data) : data;
  const recursive_detail::FreeRegressors X = recursive_detail::free_regressors(
      matchable_observable_regressors(d.u, d.y, fitted.observability_indices, fitted.alpha_poles, options.detrend,
                                      cancel),
      fitted.observability_indices, m);
  const int dof = static_cast<int>(X.parameters());
  out.dof = dof;
  const Eigen::Index start = fitted.transient;
  const Eigen::Index rows = N - start;
  const Eigen::Index min_seg = min_segment > 0 ? min_segment : std::max<Eigen::Index>(10 * dof, rows / 10);
  if (2 * min_seg >= rows) return out;
  const std::vector<Eigen::Index> splits = candidate_splits(start, rows, min_seg, candidates);
  out.candidates = static_cast<int>(splits.size());
  std::vector<double> stat(splits.size(), 0.0);
  for (int i = 0; i < q; ++i) {
    const double tau =
        add_output_statistic(X.phi[static_cast<std::size_t>(i)], d.y.row(i), start, splits, cancel, &stat);
    out.correlation_time = std::max(out.correlation_time, tau);
  }
  std::size_t best = 0;
  for (std::size_t c = 1; c < splits.size(); ++c)
    if (stat[c] > stat[best]) best = c;
  out.change_sample = splits[best];
  out.change_time_s = data.t0 + static_cast<double>(out.change_sample) * data.dt;
  out.statistic = stat[best];
  out.p_value = std::min(1.0, chi_square_survival(std::max(0.0, out.statistic), dof) * static_cast<double>(splits.size()));
  out.detected = out.p_value < significance;
  segment_models(data, options, fitted, min_seg, cancel, &out);
  return out;
}

}  // namespace loopid
