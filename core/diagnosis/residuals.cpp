// Residual analysis of the diagnosis (core/diagnosis/residuals.hpp).

#include "core/diagnosis/residuals.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/diagnosis/format.hpp"

namespace loopid::diagnosis {

Spectrum largest_line(const Eigen::MatrixXd& e, int bins, const CancelToken* cancel) {
  const Eigen::Index N = e.cols();
  Spectrum s;
  if (N < 16) return s;
  CancelPoller poller(cancel, "residual periodogram");
  std::vector<double> power(static_cast<size_t>(bins), 0.0);
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd row = e.row(i).array() - e.row(i).mean();
    const double var = row.squaredNorm();
    if (!(var > 0)) continue;
    for (int b = 0; b < bins; ++b) {
      poller.work(static_cast<double>(2 * N));
      const double w = M_PI * (b + 1.0) / (bins + 1.0);
      // Goertzel recursion: |Σ e_k e^{−iwk}|².
      double s1 = 0, s2 = 0;
      const double c = 2 * std::cos(w);
      for (Eigen::Index k = 0; k < N; ++k) {
        const double s0 = row(k) + c * s1 - s2;
        s2 = s1;
        s1 = s0;
      }
      power[static_cast<size_t>(b)] += (s1 * s1 + s2 * s2 - c * s1 * s2) / var;
    }
  }
  std::vector<double> sorted = power;
  std::nth_element(sorted.begin(), sorted.begin() + bins / 2, sorted.end());
  const double floor = std::max(sorted[static_cast<size_t>(bins / 2)], 1e-300);
  const auto it = std::max_element(power.begin(), power.end());
  const int b = static_cast<int>(it - power.begin());
  s.omega = M_PI * (b + 1.0) / (bins + 1.0);
  s.over_floor_db = 10 * std::log10(*it / floor);
  int width = 0;
  for (double p : power)
    if (p > 0.5 * *it) ++width;
  s.peak_width = width;
  return s;
}

double correlation_time(const Eigen::MatrixXd& e, const CancelToken* cancel) {
  const Eigen::Index N = e.cols();
  if (N < 8) return 1.0;
  CancelPoller poller(cancel, "correlation time");
  const Eigen::Index L = std::max<Eigen::Index>(1, N / 10);
  double weighted = 0, weight = 0;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd r = e.row(i).array() - e.row(i).mean();
    const double c0 = r.squaredNorm();
    if (!(c0 > 0) || !std::isfinite(c0)) continue;
    double tau = 1.0;
    for (Eigen::Index l = 1; l < L; ++l) {
      poller.work(static_cast<double>(N - l));
      const double rho = r.head(N - l).dot(r.tail(N - l)) / c0;
      if (!(rho > 0)) break;
      tau += 2 * rho;
    }
    weighted += tau * c0;
    weight += c0;
  }
  return weight > 0 ? weighted / weight : 1.0;
}

Eigen::MatrixXd Whitening::apply(const Eigen::MatrixXd& e) const {
  const Eigen::Index N = e.cols();
  Eigen::MatrixXd w = Eigen::MatrixXd::Zero(e.rows(), std::max<Eigen::Index>(0, N - order));
  for (Eigen::Index i = 0; i < e.rows(); ++i)
    for (int l = 0; l <= order; ++l)
      w.row(i) += a[static_cast<size_t>(i)](l) * e.row(i).segment(order - l, N - order);
  return w;
}

Whitening whitening(const Eigen::MatrixXd& e, int order) {
  Whitening wf;
  const Eigen::Index N = e.cols();
  wf.order = static_cast<int>(std::clamp<Eigen::Index>(order, 0, N / 4));
  const int p = wf.order;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd x = e.row(i).array() - e.row(i).mean();
    Eigen::VectorXd r(p + 1);
    for (int l = 0; l <= p; ++l) r(l) = x.head(N - l).dot(x.tail(N - l)) / static_cast<double>(N);
    Eigen::VectorXd a = Eigen::VectorXd::Zero(p + 1);
    a(0) = 1.0;
    double err = r(0);
    for (int k = 1; k <= p && err > 1e-14 * r(0); ++k) {
      double acc = r(k);
      for (int l = 1; l < k; ++l) acc += a(l) * r(k - l);
      const double kappa = -acc / err;
      const Eigen::VectorXd prev = a;
      for (int l = 1; l < k; ++l) a(l) = prev(l) + kappa * prev(k - l);
      a(k) = kappa;
      err *= (1 - kappa * kappa);
    }
    const double sigma = std::sqrt(std::max(err, 0.0));
    wf.a.push_back(sigma > 0 && std::isfinite(sigma) ? Eigen::VectorXd(a / sigma) : Eigen::VectorXd::Zero(p + 1));
  }
  return wf;
}

Significance significance(const Evaluation& after, const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                          int parameters, const CancelToken* cancel) {
  // The cost reduction against what fitting k parameters to the noise
  // explains. The residual is coloured (in a closed-loop simulation it is the
  // loop's response to the noise, often dominated by low frequencies), so both
  // residuals are first passed through the whitening filter of the extended
  // model's residual (AR prediction-error filter per channel, unit innovation
  // variance): the reduction is then weighted by how much noise there is at
  // the frequencies where the extension acts, as in a likelihood-ratio test on
  // the innovations. Under "no effect", (J_before − J_after)·N'/(τ·J_after)
  // of the whitened residuals (N' samples, τ their remaining correlation
  // time, ≈ 1) is at most about χ²_k: the extension was fitted to the
  // unweighted cost, so its whitened reduction is no larger than the optimum
  // of the whitened cost, and channels that are correlated with each other
  // count once (the ratio of sums, not the sum of ratios).
  Significance s;
  const int k = parameters;
  if (std::isfinite(after.fit.cost) && after.fit.cost > 0 && std::isfinite(before.fit.cost) && k > 0) {
    const Eigen::MatrixXd res_after = after.residual.reshaped(rows, N);
    const Whitening wf = whitening(res_after, kWhiteningOrder);
    const Eigen::MatrixXd wa = wf.apply(res_after), wb = wf.apply(before.residual.reshaped(rows, N));
    const double ja = wa.squaredNorm(), jb = wb.squaredNorm();
    const double tau = correlation_time(wa, cancel);
    const double n_eff = static_cast<double>(wa.cols());
    const double chi2 = ja > 0 && std::isfinite(jb) ? (jb - ja) * n_eff / (tau * ja) : 0.0;
    s.p_value = chi2 > 0 ? chi_square_survival(chi2, k) : 1.0;
    s.text = "χ² = " + fmt(chi2, 3) + " for " + std::to_string(k) + " parameter" + (k == 1 ? "" : "s") +
             " on the residuals whitened by an AR(" + std::to_string(wf.order) + ") filter (" +
             fmt(n_eff / tau, 3) + " effective samples, correlation time " + fmt(tau, 3) + "), p = " +
             fmt(s.p_value, 2);
  } else if (!std::isfinite(before.fit.cost) && std::isfinite(after.fit.cost)) {
    s.p_value = 0.0;  // the baseline diverges, the extension does not
    s.text = "the baseline's simulation diverges on the identification data, the extension's does not";
  }
  return s;
}

BaselineResidual analyze_baseline_residual(const Dataset& ident, const ExtendedSignals& sim, bool closed,
                                           int max_lag, const CancelToken* cancel) {
  BaselineResidual b;
  const Eigen::Index q = ident.num_outputs(), m = ident.num_inputs(), N = ident.samples();
  b.ey = ident.y - sim.y;
  Eigen::MatrixXd eall = b.ey;
  if (closed) {
    const Eigen::MatrixXd eu = ident.u - sim.u;
    eall.resize(q + m, N);
    eall.topRows(q) = b.ey;
    eall.bottomRows(m) = eu;
  }
  b.finite = eall.allFinite();
  if (b.finite) b.ra = analyze_residuals(b.ey, ident.u, max_lag, cancel);
  if (b.finite) b.line = largest_line(eall, static_cast<int>(std::min<Eigen::Index>(N / 2, 1500)), cancel);
  std::ostringstream o;
  for (int i = 0; i < q && b.finite; ++i) {
    const double mu = b.ey.row(i).mean(), sd = channel_std(b.ey.row(i));
    double tau = 1.0;
    for (int k = 1; k < b.ra.autocorrelation.cols(); ++k) tau += 2 * std::max(0.0, b.ra.autocorrelation(i, k));
    const double se = sd * std::sqrt(tau / static_cast<double>(N));
    o << (i ? "; " : "") << ident.output_names.at(static_cast<size_t>(i)) << " residual mean " << fmt(mu) << " ("
      << fmt(se > 0 ? std::abs(mu) / se : 0.0, 2) << " standard errors), whiteness p = "
      << fmt(b.ra.whiteness_p_value(i), 2) << ", independence from u p = " << fmt(b.ra.independence_p_value(i), 2);
  }
  b.summary = o.str();
  return b;
}

}  // namespace loopid::diagnosis
