// Intervals of the diagnosis parameters (core/diagnosis/intervals.hpp).

#include "core/diagnosis/intervals.hpp"

#include <cmath>

#include "core/diagnosis/residuals.hpp"

namespace loopid::diagnosis {

namespace {

// Every value of a report, in key order, flattened.
Eigen::VectorXd flatten(const std::map<std::string, std::vector<double>>& p) {
  std::vector<double> v;
  for (const auto& [key, values] : p) v.insert(v.end(), values.begin(), values.end());
  return Eigen::Map<const Eigen::VectorXd>(v.data(), static_cast<Eigen::Index>(v.size()));
}

}  // namespace

std::map<std::string, ParameterInterval> fisher_intervals(const DiagnosisContext& c,
                                                          const std::function<ExtendedModel(const Eigen::VectorXd&)>& make,
                                                          const Eigen::VectorXd& theta, const Eigen::VectorXd& typical,
                                                          const ReportFn& report) {
  std::map<std::string, ParameterInterval> out;
  const Eigen::Index P = theta.size();
  const Eigen::Index rows = c.q + (c.closed ? c.m : 0);
  const Evaluation at = evaluate(make(theta), c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
  const std::map<std::string, std::vector<double>> p0 = report(theta);
  const Eigen::VectorXd g0 = flatten(p0);
  Eigen::MatrixXd covp = Eigen::MatrixXd::Constant(g0.size(), g0.size(), HUGE_VAL);
  if (P > 0 && std::isfinite(at.fit.cost)) {
    const Eigen::MatrixXd r0 = at.residual.reshaped(rows, c.N);
    const Whitening wf = whitening(r0, kWhiteningOrder);
    const Eigen::MatrixXd w0 = wf.apply(r0);
    const double n_eff = static_cast<double>(w0.size());
    const double sigma2 = n_eff > 0 ? w0.squaredNorm() / n_eff : 0.0;
    const double tau = correlation_time(w0, c.cancel);
    Eigen::MatrixXd J(w0.size(), P), G(g0.size(), P);
    bool ok = sigma2 > 0;
    for (Eigen::Index i = 0; i < P && ok; ++i) {
      c.check();
      Eigen::VectorXd th = theta;
      const double h = 1e-4 * std::max(std::abs(theta(i)), typical(i) > 0 ? typical(i) : 1.0);
      th(i) += h;
      const Evaluation e = evaluate(make(th), c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
      if (!std::isfinite(e.fit.cost)) {
        ok = false;
        break;
      }
      J.col(i) = (wf.apply(e.residual.reshaped(rows, c.N)) - w0).reshaped() / h;
      const Eigen::VectorXd gi = flatten(report(th));
      G.col(i) = gi.size() == g0.size() ? Eigen::VectorXd((gi - g0) / h) : Eigen::VectorXd::Zero(g0.size());
    }
    if (ok) {
      const Eigen::MatrixXd info = J.transpose() * J;
      Eigen::JacobiSVD<Eigen::MatrixXd> svd(info, Eigen::ComputeFullU | Eigen::ComputeFullV);
      const Eigen::VectorXd sv = svd.singularValues();
      if (sv.size() && sv(sv.size() - 1) > 1e-12 * sv(0)) {
        const Eigen::MatrixXd cov =
            sigma2 * tau * svd.matrixV() * sv.cwiseInverse().asDiagonal() * svd.matrixU().transpose();
        covp = G * cov * G.transpose();
      }
    }
  }
  Eigen::Index k = 0;
  for (const auto& [key, values] : p0) {
    ParameterInterval& pi = out[key];
    pi.method = "Fisher information of the whitened simulation error";
    for (double v : values) {
      const double var = covp(k, k);
      const double half = std::isfinite(var) && var >= 0 ? 1.959963984540054 * std::sqrt(var) : HUGE_VAL;
      pi.low.push_back(v - half);
      pi.high.push_back(v + half);
      ++k;
    }
  }
  return out;
}

double cost_excess(const Evaluation& best, const Evaluation& alternative, Eigen::Index rows, Eigen::Index N) {
  if (!std::isfinite(alternative.fit.cost)) return HUGE_VAL;
  if (!std::isfinite(best.fit.cost)) return 0.0;
  const Eigen::MatrixXd rb = best.residual.reshaped(rows, N);
  const Whitening wf = whitening(rb, kWhiteningOrder);
  const Eigen::MatrixXd wb = wf.apply(rb), wa = wf.apply(alternative.residual.reshaped(rows, N));
  const double n_eff = static_cast<double>(wb.size());
  const double sigma2 = n_eff > 0 ? wb.squaredNorm() / n_eff : 0.0;
  if (!(sigma2 > 0)) return HUGE_VAL;
  const double tau = correlation_time(wb);
  return (wa.squaredNorm() - wb.squaredNorm()) / (sigma2 * tau);
}

}  // namespace loopid::diagnosis
