// Matrix-fraction fits of core/methods/frequency.hpp (§9.3 LMFD, §9.4 RMFD):
// the linear least squares, the Markov parameters and the canonical realisations.
#include <algorithm>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"

namespace loopid {

using frequency_detail::cd;
using frequency_detail::weight;

const char* to_string(MatrixFraction form) { return form == MatrixFraction::kLeft ? "lmfd" : "rmfd"; }

MfdFit fit_matrix_fraction(const FrequencyData& data, MatrixFraction form, int p) {
  data.check_consistent();
  LOOPID_THROW_UNLESS(p >= 1, "degree p = " + std::to_string(p) + " must be >= 1");
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index K = data.f.size();
  MfdFit fit;
  fit.form = form;
  fit.degree = p;
  const bool left = form == MatrixFraction::kLeft;
  // Left: equations X Θ̄ᵀ = Y, one row pair per (k, input j): X row = Φ̄_k(:, j)ᵀ.
  // Right: X Θ = Y, one row pair per (k, output i): X row = Φ_k(i, :).
  const int d = left ? p * q + (p + 1) * m : p * m + (p + 1) * q;
  const int per = left ? m : q;   // equation rows per frequency (complex)
  const int rhs = left ? q : m;
  Eigen::MatrixXd X(2 * K * per, d), Y(2 * K * per, rhs);
  for (Eigen::Index k = 0; k < K; ++k) {
    const double wk = weight(data, k);
    const cd z = frequency_detail::unit_circle_point(data, k);
    const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
    Eigen::MatrixXcd Phi(left ? d : q, left ? m : d);
    Phi.setZero();
    cd zi(1.0, 0.0);
    if (left) {
      for (int i = 1; i <= p; ++i) {
        zi /= z;
        Phi.middleRows((i - 1) * q, q) = G * zi;
      }
      zi = cd(1.0, 0.0);
      for (int i = 0; i <= p; ++i) {
        Phi.middleRows(p * q + i * m, m) = Eigen::MatrixXcd::Identity(m, m) * zi;
        zi /= z;
      }
      // rows (k, j): Φ̄_k(:, j)ᵀ; rhs G(:, j)ᵀ.
      for (int j = 0; j < m; ++j) {
        const Eigen::Index r = 2 * (k * per + j);
        X.row(r) = wk * Phi.col(j).real().transpose();
        X.row(r + 1) = wk * Phi.col(j).imag().transpose();
        Y.row(r) = wk * G.col(j).real().transpose();
        Y.row(r + 1) = wk * G.col(j).imag().transpose();
      }
    } else {
      for (int i = 1; i <= p; ++i) {
        zi /= z;
        Phi.middleCols((i - 1) * m, m) = G * zi;
      }
      zi = cd(1.0, 0.0);
      for (int i = 0; i <= p; ++i) {
        Phi.middleCols(p * m + i * q, q) = Eigen::MatrixXcd::Identity(q, q) * zi;
        zi /= z;
      }
      for (int i = 0; i < q; ++i) {
        const Eigen::Index r = 2 * (k * per + i);
        X.row(r) = wk * Phi.row(i).real();
        X.row(r + 1) = wk * Phi.row(i).imag();
        Y.row(r) = wk * G.row(i).real();
        Y.row(r + 1) = wk * G.row(i).imag();
      }
    }
  }
  // Column scaling, then a rank-revealing minimum-norm solve (an over-specified
  // degree leaves a null space: common factors of Q and R).
  Eigen::VectorXd sc = X.colwise().norm().transpose();
  for (Eigen::Index i = 0; i < sc.size(); ++i)
    if (!(sc(i) > 0)) sc(i) = 1.0;
  const Eigen::MatrixXd Xs = X * sc.cwiseInverse().asDiagonal();
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(Xs);
  cod.setThreshold(1e-13);
  const Eigen::MatrixXd T = sc.cwiseInverse().asDiagonal() * cod.solve(Y);
  fit.rank = static_cast<int>(cod.rank());
  fit.unknowns = d * rhs;
  fit.rows = X.rows();
  const double yn = Y.norm();
  fit.weighted_residual = yn > 0 ? (X * T - Y).norm() / yn : 0.0;
  // Θ̄ = Tᵀ = [−Q̄_1 … −Q̄_p R̄_0 … R̄_p]; Θ = T = [−Q_1; …; −Q_p; R_0; …; R_p].
  if (left) {
    const Eigen::MatrixXd Th = T.transpose();  // q × d
    for (int i = 0; i < p; ++i) fit.Q.push_back(-Th.middleCols(i * q, q));
    for (int i = 0; i <= p; ++i) fit.R.push_back(Th.middleCols(p * q + i * m, m));
  } else {
    for (int i = 0; i < p; ++i) fit.Q.push_back(-T.middleRows(i * m, m));
    for (int i = 0; i <= p; ++i) fit.R.push_back(T.middleRows(p * m + i * q, q));
  }
  return fit;
}

std::vector<Eigen::MatrixXd> mfd_markov(const MfdFit& fit, int count) {
  const int p = fit.degree;
  std::vector<Eigen::MatrixXd> Y;
  Y.reserve(static_cast<std::size_t>(count) + 1);
  for (int k = 0; k <= count; ++k) {
    Eigen::MatrixXd Yk = k <= p ? fit.R[static_cast<std::size_t>(k)] : Eigen::MatrixXd::Zero(fit.R[0].rows(), fit.R[0].cols());
    for (int i = 1; i <= std::min(k, p); ++i) {
      const Eigen::MatrixXd& Qi = fit.Q[static_cast<std::size_t>(i - 1)];
      if (fit.form == MatrixFraction::kLeft) Yk -= Qi * Y[static_cast<std::size_t>(k - i)];
      else Yk -= Y[static_cast<std::size_t>(k - i)] * Qi;
    }
    Y.push_back(std::move(Yk));
  }
  return Y;
}

StateSpace canonical_realization(const MfdFit& fit, double dt) {
  const int p = fit.degree;
  const Eigen::Index q = fit.R[0].rows(), m = fit.R[0].cols();
  StateSpace s;
  s.dt = dt;
  const Eigen::MatrixXd& D = fit.R[0];
  s.D = D;
  if (fit.form == MatrixFraction::kLeft) {
    // States x_1 … x_p (q each); z x_1 = −Q̄_p x_p + (R̄_p − Q̄_p D) u,
    // z x_j = x_{j−1} − Q̄_{p−j+1} x_p + (R̄_{p−j+1} − Q̄_{p−j+1} D) u, y = x_p + D u.
    const Eigen::Index n = p * q;
    s.A = Eigen::MatrixXd::Zero(n, n);
    s.B = Eigen::MatrixXd::Zero(n, m);
    s.C = Eigen::MatrixXd::Zero(q, n);
    for (int j = 1; j <= p; ++j) {
      const int idx = p - j + 1;  // Q̄ index of block row j
      const Eigen::MatrixXd& Qi = fit.Q[static_cast<std::size_t>(idx - 1)];
      s.A.block((j - 1) * q, (p - 1) * q, q, q) = -Qi;
      if (j > 1) s.A.block((j - 1) * q, (j - 2) * q, q, q) = Eigen::MatrixXd::Identity(q, q);
      s.B.middleRows((j - 1) * q, q) = fit.R[static_cast<std::size_t>(idx)] - Qi * D;
    }
    s.C.rightCols(q) = Eigen::MatrixXd::Identity(q, q);
  } else {
    // States X_1 … X_p (m each); z X_j = X_{j+1}, z X_p = −Σ Q_i X_{p−i+1} + u,
    // y = Σ (R_i − R_0 Q_i) X_{p−i+1} + R_0 u.
    const Eigen::Index n = p * m;
    s.A = Eigen::MatrixXd::Zero(n, n);
    s.B = Eigen::MatrixXd::Zero(n, m);
    s.C = Eigen::MatrixXd::Zero(q, n);
    for (int j = 1; j < p; ++j) s.A.block((j - 1) * m, j * m, m, m) = Eigen::MatrixXd::Identity(m, m);
    for (int i = 1; i <= p; ++i) {
      const Eigen::MatrixXd& Qi = fit.Q[static_cast<std::size_t>(i - 1)];
      s.A.block((p - 1) * m, (p - i) * m, m, m) = -Qi;
      s.C.middleCols((p - i) * m, m) = fit.R[static_cast<std::size_t>(i)] - D * Qi;
    }
    s.B.bottomRows(m) = Eigen::MatrixXd::Identity(m, m);
  }
  return s;
}

}  // namespace loopid
