// fit_kalman_gain of core/methods/recursive/regressors.hpp: the Kalman gain of
// the recursive model with its plant fixed (core/methods/recursive.hpp).
//
// Predictor: x̂(k+1) = A x̂ + B u + x_o + K ε(k), ε(k) = y − C x̂ − y_o, x̂(0) = 0.
// Sensitivities S_ab = ∂x̂/∂K_ab (one n-vector per entry of K):
//   S_ab(k+1) = (A − K C) S_ab(k) + e_a ε_b(k),   ∂ε/∂K_ab = −C S_ab,
// so ε(K + Δ) ≈ ε + J vec(Δ) with J = −C [S_11 … S_nq] (q × nq, vec column-major).
// Criterion V(K) = log det Σ(K), Σ = mean εεᵀ over the window (the Gaussian
// likelihood of the innovations); a Gauss–Newton step with the weight Σ⁻¹ of
// the current K: (Σ JᵀΣ⁻¹J + μ diag) δ = −Σ JᵀΣ⁻¹ε (Levenberg–Marquardt μ),
// accepted when V falls and A − K C stays stable.
#include <algorithm>
#include <cmath>
#include <limits>

#include "core/methods/recursive/regressors.hpp"

namespace loopid::recursive_detail {

namespace {

struct Window {
  const Eigen::MatrixXd& u;
  const Eigen::MatrixXd& y;
  const Eigen::VectorXd& xo;
  const Eigen::VectorXd& yo;
  Eigen::Index start, end;
};

bool predictor_stable(const StateSpace& m, const Eigen::MatrixXd& K) {
  const Eigen::MatrixXd F = m.A - K * m.C;
  return F.allFinite() && Eigen::EigenSolver<Eigen::MatrixXd>(F, false).eigenvalues().cwiseAbs().maxCoeff() < 1.0 - 1e-9;
}

/// log det of Σ = mean εεᵀ over the window (+inf when not positive definite),
/// Σ into `sigma` (may be null); with `H`, `g` also the Gauss–Newton normal
/// equations with the weight `weight` (q × q, Σ⁻¹ of the current K).
double pass(const Window& w, const StateSpace& m, const Eigen::MatrixXd& K, const Eigen::MatrixXd* weight,
            Eigen::MatrixXd* H, Eigen::VectorXd* g, CancelPoller& poller, Eigen::MatrixXd* sigma = nullptr) {
  const Eigen::Index n = m.A.rows(), q = m.C.rows(), p = n * q;
  const Eigen::MatrixXd F = m.A - K * m.C;
  Eigen::VectorXd x = Eigen::VectorXd::Zero(n);
  Eigen::MatrixXd S = Eigen::MatrixXd::Zero(n, p), J(q, p);
  Eigen::MatrixXd Sigma = Eigen::MatrixXd::Zero(q, q);
  const bool jac = H != nullptr;
  if (jac) {
    H->setZero(p, p);
    g->setZero(p);
  }
  CancelStride stride(poller, static_cast<double>(n * (n + m.B.cols() + q) + (jac ? n * n * p + q * n * p + p * p * q : 0)));
  for (Eigen::Index k = 0; k < w.end; ++k) {
    stride.at(k);
    const Eigen::VectorXd e = w.y.col(k) - m.C * x - w.yo;
    if (k >= w.start) {
      Sigma.noalias() += e * e.transpose();
      if (jac) {
        J.noalias() = -m.C * S;
        const Eigen::MatrixXd WJ = *weight * J;
        H->noalias() += J.transpose() * WJ;
        g->noalias() += WJ.transpose() * e;
      }
    }
    if (jac) {
      S = (F * S).eval();
      for (Eigen::Index b = 0; b < q; ++b)
        for (Eigen::Index a = 0; a < n; ++a) S(a, b * n + a) += e(b);
    }
    x = m.A * x + m.B * w.u.col(k) + w.xo + K * e;
    if (!x.allFinite()) return std::numeric_limits<double>::infinity();
  }
  Sigma /= static_cast<double>(w.end - w.start);
  if (sigma != nullptr) *sigma = Sigma;
  Eigen::LLT<Eigen::MatrixXd> llt(Sigma);
  if (llt.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
  return 2.0 * llt.matrixL().toDenseMatrix().diagonal().array().log().sum();
}

}  // namespace

GainFit fit_kalman_gain(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, const Eigen::VectorXd& x_offset,
                        const Eigen::VectorXd& y_offset, Eigen::Index start, Eigen::Index max_samples,
                        int max_iterations, StateSpace* model, const CancelToken* cancel) {
  GainFit fit;
  const Window w{u, y, x_offset, y_offset, start, std::min<Eigen::Index>(y.cols(), start + max_samples)};
  CancelPoller poller(cancel, "recursive Kalman gain");
  const Eigen::Index n = model->A.rows(), q = model->C.rows();
  Eigen::MatrixXd K = model->K;
  Eigen::MatrixXd Sigma;
  fit.cost_start = fit.cost = pass(w, *model, K, nullptr, nullptr, nullptr, poller, &Sigma);
  const double scale = y.rightCols(w.end - w.start).squaredNorm() / static_cast<double>((w.end - w.start) * q);
  // Noise-free data (round-off innovations) or too few samples: nothing to fit.
  if (!std::isfinite(fit.cost) || w.end - w.start < 10 * n * q || !(Sigma.diagonal().minCoeff() > 1e-20 * scale))
    return fit;
  double mu = 1e-3;
  for (int it = 0; it < max_iterations; ++it) {
    const Eigen::MatrixXd weight = Sigma.inverse();
    Eigen::MatrixXd H;
    Eigen::VectorXd g;
    pass(w, *model, K, &weight, &H, &g, poller);
    bool accepted = false;
    for (int tries = 0; tries < 8 && !accepted; ++tries) {
      Eigen::MatrixXd Hm = H;
      Hm.diagonal() += mu * H.diagonal().cwiseMax(1e-300);
      const Eigen::VectorXd delta = -Hm.ldlt().solve(g);
      const Eigen::MatrixXd Kn = K + Eigen::Map<const Eigen::MatrixXd>(delta.data(), n, q);
      Eigen::MatrixXd Sn;
      const double c = predictor_stable(*model, Kn) ? pass(w, *model, Kn, nullptr, nullptr, nullptr, poller, &Sn)
                                                    : std::numeric_limits<double>::infinity();
      if (c < fit.cost) {
        const double gain = fit.cost - c;
        K = Kn;
        Sigma = Sn;
        fit.cost = c;
        mu = std::max(mu / 10.0, 1e-8);
        accepted = true;
        ++fit.iterations;
        if (gain < 1e-8) it = max_iterations;  // converged
      } else {
        mu *= 10.0;
      }
    }
    if (!accepted) break;
  }
  fit.improved = fit.cost < fit.cost_start;
  if (fit.improved) model->K = K;
  return fit;
}

}  // namespace loopid::recursive_detail
