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

// K = A⁻ᵀ X for the lower-triangular Toeplitz matrix A of the filter a
// (a(0) on the diagonal): the all-pole filter 1/a(q) run backwards in time
// over the rows of X (samples × columns).
Eigen::MatrixXd backward_inverse_filter(const Eigen::VectorXd& a, const Eigen::MatrixXd& X) {
  const Eigen::Index N = X.rows(), p = a.size() - 1;
  Eigen::MatrixXd K(N, X.cols());
  for (Eigen::Index t = N - 1; t >= 0; --t) {
    K.row(t) = X.row(t);
    for (Eigen::Index k = 1; k <= p && t + k < N; ++k) K.row(t) -= a(k) * K.row(t + k);
    K.row(t) /= a(0);
  }
  return K;
}

}  // namespace

std::map<std::string, ParameterInterval> fisher_intervals(const DiagnosisContext& c,
                                                          const std::function<ExtendedModel(const Eigen::VectorXd&)>& make,
                                                          const Eigen::VectorXd& theta, const Eigen::VectorXd& typical,
                                                          const ReportFn& report, bool whitened_estimate) {
  std::map<std::string, ParameterInterval> out;
  const Eigen::Index P = theta.size();
  const Eigen::Index rows = c.q + (c.closed ? c.m : 0);
  const Evaluation at = evaluate(make(theta), c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
  const std::map<std::string, std::vector<double>> p0 = report(theta);
  const Eigen::VectorXd g0 = flatten(p0);
  Eigen::MatrixXd covp = Eigen::MatrixXd::Constant(g0.size(), g0.size(), HUGE_VAL);
  if (P > 0 && std::isfinite(at.fit.cost)) {
    // The fit minimises ‖r(θ)‖² (r unwhitened), so cov θ̂ = H⁻¹ (Jᵀ Σ J) H⁻¹
    // with H = JᵀJ, J = ∂r/∂θ and Σ = cov r from the AR model of each channel,
    // r_i = a_i(q)⁻¹ ε_i with ε_i of unit variance, the channels' ε correlated
    // at lag 0 (below).
    // (The whitened information alone is the covariance of the estimate that
    // minimises the whitened cost, smaller than this one's when r is coloured.)
    const Eigen::MatrixXd r0 = at.residual.reshaped(rows, c.N);
    const Whitening wf = whitening(r0, kWhiteningOrder);
    const Eigen::MatrixXd w0 = wf.apply(r0);
    const double n_eff = static_cast<double>(w0.size());
    const double s2 = n_eff > 0 ? w0.squaredNorm() / n_eff : 0.0;  // about 1: the filters carry 1/σ
    const double tau = correlation_time(w0, c.cancel);
    Eigen::MatrixXd J(at.residual.size(), P), G(g0.size(), P);
    bool ok = s2 > 0;
    for (Eigen::Index i = 0; i < P && ok; ++i) {
      c.check();
      Eigen::VectorXd th = theta;
      const double h = 1e-4 * std::max(std::abs(theta(i)), typical(i) > 0 ? typical(i) : 1.0);
      th(i) += h;
      const Evaluation e = evaluate(make(th), c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
      if (!std::isfinite(e.fit.cost) || e.residual.size() != at.residual.size()) {
        ok = false;
        break;
      }
      J.col(i) = (e.residual - at.residual) / h;
      const Eigen::VectorXd gi = flatten(report(th));
      G.col(i) = gi.size() == g0.size() ? Eigen::VectorXd((gi - g0) / h) : Eigen::VectorXd::Zero(g0.size());
    }
    // The channels' whitened residuals are white in time but correlated
    // with each other at the same sample (in closed loop u and y carry the
    // same noise; outputs share process noise): R, their covariance at lag
    // 0, weighs the channel pairs of the meat below. (Per channel alone,
    // as before, the closed-loop intervals came out too narrow.)
    const Eigen::MatrixXd R = w0.cols() > 0 ? Eigen::MatrixXd(w0 * w0.transpose() / static_cast<double>(w0.cols()))
                                            : Eigen::MatrixXd::Zero(rows, rows);
    using Strided = Eigen::Map<const Eigen::MatrixXd, 0, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>>;
    // Σ_ch,ch' R(ch, ch') X_chᵀ X_ch', X_ch the P columns of channel ch.
    const auto paired = [&](const std::vector<Eigen::MatrixXd>& X) {
      Eigen::MatrixXd m = Eigen::MatrixXd::Zero(P, P);
      for (Eigen::Index a = 0; a < rows; ++a)
        for (Eigen::Index b = 0; b < rows; ++b)
          if (X[static_cast<size_t>(a)].size() && X[static_cast<size_t>(b)].size() && R(a, b) != 0)
            m += R(a, b) * X[static_cast<size_t>(a)].transpose() * X[static_cast<size_t>(b)];
      return m;
    };
    const auto pinv = [](const Eigen::MatrixXd& H, Eigen::MatrixXd* out) {
      Eigen::JacobiSVD<Eigen::MatrixXd> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
      const Eigen::VectorXd sv = svd.singularValues();
      if (!(sv.size() && sv(sv.size() - 1) > 1e-12 * sv(0))) return false;
      *out = svd.matrixV() * sv.cwiseInverse().asDiagonal() * svd.matrixU().transpose();
      return true;
    };
    std::vector<Eigen::MatrixXd> X(static_cast<size_t>(rows));
    Eigen::MatrixXd H, Hinv;
    if (ok && whitened_estimate) {
      // θ̂ minimises ‖W r‖²: cov θ̂ = τ H⁻¹ (Σ R_ab J_w,aᵀ J_w,b) H⁻¹, J_w = W J,
      // H = J_wᵀ J_w (τ H⁻¹ s² when the channels are independent).
      Eigen::MatrixXd Jw(w0.size(), P);
      for (Eigen::Index i = 0; i < P; ++i) Jw.col(i) = wf.apply(J.col(i).reshaped(rows, c.N)).reshaped();
      const Eigen::Index Nw = w0.cols();
      for (Eigen::Index ch = 0; ch < rows; ++ch)
        X[static_cast<size_t>(ch)] =
            Strided(Jw.data() + ch, Nw, P, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>(Jw.rows(), rows));
      H = Jw.transpose() * Jw;
    } else if (ok) {
      // θ̂ minimises ‖r‖²: cov θ̂ = τ H⁻¹ (Jᵀ Σ J) H⁻¹, H = JᵀJ, r_a = A_a⁻¹ ε_a
      // with the innovations ε white, cov(ε_a, ε_b) = R_ab at lag 0:
      // Jᵀ Σ J = Σ R_ab K_aᵀ K_b, K_a = A_a⁻ᵀ J_a.
      H = J.transpose() * J;
      for (Eigen::Index ch = 0; ch < rows; ++ch) {
        // A channel without residual (σ = 0: its filter is zero) adds nothing.
        if (!(wf.a[static_cast<size_t>(ch)].size() > 0 && wf.a[static_cast<size_t>(ch)](0) > 0)) continue;
        // Channel ch's rows of J: every rows-th from ch (samples × P).
        const Strided Ji(J.data() + ch, c.N, P, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>(J.rows(), rows));
        X[static_cast<size_t>(ch)] = backward_inverse_filter(wf.a[static_cast<size_t>(ch)], Ji);
      }
    }
    if (ok && s2 > 0 && pinv(H, &Hinv)) covp = G * (tau * Hinv * paired(X) * Hinv) * G.transpose();
  }
  Eigen::Index k = 0;
  for (const auto& [key, values] : p0) {
    ParameterInterval& pi = out[key];
    pi.method = whitened_estimate ? "information of the whitened simulation error (the fit's criterion)"
                                  : "sandwich covariance of the simulation-error fit, the residual's colour from its AR model";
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
