// Matrix-fraction fits of core/methods/frequency.hpp (§9.3 LMFD, §9.4 RMFD):
// the linear least squares, the Markov parameters and the canonical realisations.
#include <algorithm>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"

namespace loopid {

using frequency_detail::cd;
using frequency_detail::weight;

const char* to_string(MatrixFraction form) { return form == MatrixFraction::kLeft ? "lmfd" : "rmfd"; }

namespace {

/// Φ̄_k (LMFD, d × m) or Φ_k (RMFD, q × d) of §9.3/§9.4 at frequency k.
Eigen::MatrixXcd regressor(const FrequencyData& data, MatrixFraction form, int p, Eigen::Index k) {
  const int q = data.num_outputs(), m = data.num_inputs();
  const bool left = form == MatrixFraction::kLeft;
  const int d = left ? p * q + (p + 1) * m : p * m + (p + 1) * q;
  const cd z = frequency_detail::unit_circle_point(data, k);
  const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
  Eigen::MatrixXcd Phi = Eigen::MatrixXcd::Zero(left ? d : q, left ? m : d);
  cd zi(1.0, 0.0);
  for (int i = 1; i <= p; ++i) {
    zi /= z;
    if (left) Phi.middleRows((i - 1) * q, q) = G * zi;
    else Phi.middleCols((i - 1) * m, m) = G * zi;
  }
  zi = cd(1.0, 0.0);
  for (int i = 0; i <= p; ++i) {
    if (left) Phi.middleRows(p * q + i * m, m) = Eigen::MatrixXcd::Identity(m, m) * zi;
    else Phi.middleCols(p * m + i * q, q) = Eigen::MatrixXcd::Identity(q, q) * zi;
    zi /= z;
  }
  return Phi;
}

/// Column-scaled, rank-revealing minimum-norm solve of X T = Y (an
/// over-specified degree leaves a null space: common factors of Q and R).
Eigen::MatrixXd solve_scaled(const Eigen::MatrixXd& X, const Eigen::MatrixXd& Y, int* rank) {
  Eigen::VectorXd sc = X.colwise().norm().transpose();
  for (Eigen::Index i = 0; i < sc.size(); ++i)
    if (!(sc(i) > 0)) sc(i) = 1.0;
  const Eigen::MatrixXd Xs = X * sc.cwiseInverse().asDiagonal();
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(Xs);
  cod.setThreshold(1e-13);
  *rank = static_cast<int>(cod.rank());
  return sc.cwiseInverse().asDiagonal() * cod.solve(Y);
}

/// Unpacks Θ̄ᵀ (LMFD, d × q) or Θ (RMFD, d × m) into the fit's Q_i, R_i.
void unpack(const Eigen::MatrixXd& T, int p, int q, int m, MfdFit* fit) {
  fit->Q.clear();
  fit->R.clear();
  if (fit->form == MatrixFraction::kLeft) {
    const Eigen::MatrixXd Th = T.transpose();  // q × d = [−Q̄_1 … −Q̄_p R̄_0 … R̄_p]
    for (int i = 0; i < p; ++i) fit->Q.push_back(-Th.middleCols(i * q, q));
    for (int i = 0; i <= p; ++i) fit->R.push_back(Th.middleCols(p * q + i * m, m));
  } else {  // [−Q_1; …; −Q_p; R_0; …; R_p]
    for (int i = 0; i < p; ++i) fit->Q.push_back(-T.middleRows(i * m, m));
    for (int i = 0; i <= p; ++i) fit->R.push_back(T.middleRows(p * m + i * q, q));
  }
}

}  // namespace

Eigen::MatrixXcd mfd_denominator(const MfdFit& fit, std::complex<double> z) {
  const Eigen::Index r = fit.form == MatrixFraction::kLeft ? fit.R[0].rows() : fit.R[0].cols();
  Eigen::MatrixXcd Qz = Eigen::MatrixXcd::Identity(r, r);
  cd zi(1.0, 0.0);
  for (const Eigen::MatrixXd& Qi : fit.Q) {
    zi /= z;
    Qz += Qi.cast<cd>() * zi;
  }
  return Qz;
}

Eigen::MatrixXcd mfd_response(const MfdFit& fit, std::complex<double> z) {
  Eigen::MatrixXcd Rz = Eigen::MatrixXcd::Zero(fit.R[0].rows(), fit.R[0].cols());
  cd zi(1.0, 0.0);
  for (const Eigen::MatrixXd& Ri : fit.R) {
    Rz += Ri.cast<cd>() * zi;
    zi /= z;
  }
  const Eigen::MatrixXcd Qz = mfd_denominator(fit, z);
  Eigen::PartialPivLU<Eigen::MatrixXcd> lu(fit.form == MatrixFraction::kLeft ? Qz : Eigen::MatrixXcd(Qz.transpose()));
  if (fit.form == MatrixFraction::kLeft) return lu.solve(Rz);
  return lu.solve(Eigen::MatrixXcd(Rz.transpose())).transpose();
}

MfdFit fit_matrix_fraction(const FrequencyData& data, MatrixFraction form, int p, const MfdFit* previous) {
  data.check_consistent();
  LOOPID_THROW_UNLESS(p >= 1, "degree p = " + std::to_string(p) + " must be >= 1");
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index K = data.f.size();
  MfdFit fit;
  fit.form = form;
  fit.degree = p;
  const bool left = form == MatrixFraction::kLeft;
  const int d = left ? p * q + (p + 1) * m : p * m + (p + 1) * q;
  LOOPID_THROW_UNLESS(previous == nullptr || (previous->form == form && !previous->R.empty() &&
                                              previous->R[0].rows() == q && previous->R[0].cols() == m),
                      "the previous fit of a reweighted matrix-fraction fit must be of the same form and channels");
  Eigen::MatrixXd X, Y;
  if (previous == nullptr) {
    // Unweighted by a denominator: the equations decouple. Left: X Θ̄ᵀ = Y,
    // one row pair per (k, input j), X row = Φ̄_k(:, j)ᵀ. Right: X Θ = Y, one
    // row pair per (k, output i), X row = Φ_k(i, :).
    const int per = left ? m : q, rhs = left ? q : m;
    X.resize(2 * K * per, d);
    Y.resize(2 * K * per, rhs);
    for (Eigen::Index k = 0; k < K; ++k) {
      const double wk = weight(data, k);
      const Eigen::MatrixXcd Phi = regressor(data, form, p, k);
      const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
      for (int j = 0; j < per; ++j) {
        const Eigen::Index r = 2 * (k * per + j);
        const Eigen::RowVectorXcd x = left ? Eigen::RowVectorXcd(Phi.col(j).transpose()) : Eigen::RowVectorXcd(Phi.row(j));
        const Eigen::RowVectorXcd yv = left ? Eigen::RowVectorXcd(G.col(j).transpose()) : Eigen::RowVectorXcd(G.row(j));
        X.row(r) = wk * x.real();
        X.row(r + 1) = wk * x.imag();
        Y.row(r) = wk * yv.real();
        Y.row(r + 1) = wk * yv.imag();
      }
    }
  } else {
    // Sanathanan–Koerner: the residual of frequency k weighted by the previous
    // denominator's inverse, W_k (Θ̄ Φ̄_k − G_k) (left, W_k = Q̄_prev(z_k)⁻¹) or
    // (Φ_k Θ − G_k) V_k (right, V_k = Q_prev(z_k)⁻¹); the unknowns vec(Θ̄) or
    // vec(Θ) (column-major) enter through (Φ̄_kᵀ ⊗ W_k) or (V_kᵀ ⊗ Φ_k). One
    // real row pair per entry (i, j) of the q × m residual.
    const Eigen::Index cols = left ? static_cast<Eigen::Index>(d) * q : static_cast<Eigen::Index>(d) * m;
    X.resize(2 * K * q * m, cols);
    Y.resize(2 * K * q * m, 1);
    for (Eigen::Index k = 0; k < K; ++k) {
      const double wk = weight(data, k);
      const cd z = frequency_detail::unit_circle_point(data, k);
      const Eigen::MatrixXcd Phi = regressor(data, form, p, k);
      const Eigen::MatrixXcd W = mfd_denominator(*previous, z).inverse();
      const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
      const Eigen::MatrixXcd target = left ? Eigen::MatrixXcd(W * G) : Eigen::MatrixXcd(G * W);
      for (int j = 0; j < m; ++j)
        for (int i = 0; i < q; ++i) {
          const Eigen::Index r = 2 * (k * q * m + j * q + i);
          Eigen::RowVectorXcd x(cols);
          if (left) {  // Θ̄(l, c) at l + q c: Φ̄_k(c, j) W(i, l)
            for (int c = 0; c < d; ++c)
              for (int l = 0; l < q; ++l) x(l + q * c) = Phi(c, j) * W(i, l);
          } else {  // Θ(l, c) at l + d c: V(c, j) Φ_k(i, l)
            for (int c = 0; c < m; ++c)
              for (int l = 0; l < d; ++l) x(l + d * c) = W(c, j) * Phi(i, l);
          }
          X.row(r) = wk * x.real();
          X.row(r + 1) = wk * x.imag();
          Y(r, 0) = wk * target(i, j).real();
          Y(r + 1, 0) = wk * target(i, j).imag();
        }
    }
  }
  int rank = 0;
  Eigen::MatrixXd T = solve_scaled(X, Y, &rank);
  fit.rank = rank;
  fit.rows = X.rows();
  const double yn = Y.norm();
  fit.weighted_residual = yn > 0 ? (X * T - Y).norm() / yn : 0.0;
  if (previous != nullptr) {
    // vec(Θ̄) (q d, column-major) → Θ̄ᵀ (d × q); vec(Θ) (d m) → Θ (d × m).
    const Eigen::MatrixXd v = T;
    T = left ? Eigen::MatrixXd(Eigen::Map<const Eigen::MatrixXd>(v.data(), q, d).transpose())
             : Eigen::MatrixXd(Eigen::Map<const Eigen::MatrixXd>(v.data(), d, m));
  }
  fit.unknowns = left ? d * q : d * m;
  unpack(T, p, q, m, &fit);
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
