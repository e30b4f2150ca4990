#include "core/model/state_space.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <Eigen/Eigenvalues>
#include <unsupported/Eigen/MatrixFunctions>

#include "core/model/status.hpp"

namespace loopid {

void StateSpace::check_consistent() const {
  std::ostringstream why;
  const Eigen::Index n = A.rows();
  if (A.cols() != n) why << "A is " << A.rows() << "x" << A.cols() << " (not square); ";
  if (B.rows() != n) why << "B has " << B.rows() << " rows, expected " << n << "; ";
  if (C.cols() != n) why << "C has " << C.cols() << " columns, expected " << n << "; ";
  if (D.rows() != C.rows() || D.cols() != B.cols())
    why << "D is " << D.rows() << "x" << D.cols() << ", expected " << C.rows() << "x" << B.cols() << "; ";
  if (K.size() > 0 && (K.rows() != n || K.cols() != C.rows()))
    why << "K is " << K.rows() << "x" << K.cols() << ", expected " << n << "x" << C.rows() << "; ";
  if (F.size() > 0 && (F.rows() != B.cols() || F.cols() != n))
    why << "F is " << F.rows() << "x" << F.cols() << ", expected " << B.cols() << "x" << n << "; ";
  if (!(dt > 0)) why << "dt = " << dt << " must be positive; ";
  const std::string s = why.str();
  LOOPID_THROW_UNLESS(s.empty(), s);
}

Eigen::VectorXcd StateSpace::poles() const {
  if (A.rows() == 0) return Eigen::VectorXcd();
  return Eigen::EigenSolver<Eigen::MatrixXd>(A, false).eigenvalues();
}

bool StateSpace::is_stable(double margin) const {
  const Eigen::VectorXcd p = poles();
  for (Eigen::Index i = 0; i < p.size(); ++i)
    if (std::abs(p(i)) >= 1.0 - margin) return false;
  return true;
}

std::vector<Eigen::MatrixXd> StateSpace::markov_parameters(int count) const {
  std::vector<Eigen::MatrixXd> out;
  if (count <= 0) return out;
  out.push_back(D);
  Eigen::MatrixXd AkB = B;
  for (int k = 1; k < count; ++k) {
    out.push_back(C * AkB);
    AkB = A * AkB;
  }
  return out;
}

static std::vector<Eigen::MatrixXd> markov_of(const Eigen::MatrixXd& left, const Eigen::MatrixXd& A,
                                              const Eigen::MatrixXd& right, int count) {
  std::vector<Eigen::MatrixXd> out;
  Eigen::MatrixXd Ak = right;
  for (int k = 1; k <= count; ++k) {
    out.push_back(left * Ak);
    Ak = A * Ak;
  }
  return out;
}

std::vector<Eigen::MatrixXd> StateSpace::kalman_markov_parameters(int count) const {
  LOOPID_THROW_UNLESS(has_kalman_gain(), "model has no Kalman gain");
  return markov_of(C, A, K, count);
}

std::vector<Eigen::MatrixXd> StateSpace::controller_markov_parameters(int count) const {
  LOOPID_THROW_UNLESS(has_controller_gain(), "model has no controller gain");
  return markov_of(-F, A, B, count);
}

Eigen::MatrixXcd StateSpace::frequency_response(double frequency_hz) const {
  const std::complex<double> z = std::exp(std::complex<double>(0.0, 2.0 * M_PI * frequency_hz * dt));
  const Eigen::Index n = A.rows();
  Eigen::MatrixXcd M = z * Eigen::MatrixXcd::Identity(n, n) - A.cast<std::complex<double>>();
  Eigen::MatrixXcd X = M.partialPivLu().solve(B.cast<std::complex<double>>());
  return C.cast<std::complex<double>>() * X + D.cast<std::complex<double>>();
}

Eigen::MatrixXd StateSpace::dc_gain() const {
  const Eigen::Index n = A.rows();
  Eigen::MatrixXd M = Eigen::MatrixXd::Identity(n, n) - A;
  Eigen::FullPivLU<Eigen::MatrixXd> lu(M);
  LOOPID_THROW_UNLESS(lu.isInvertible(), "A has an eigenvalue at 1: no DC gain");
  return C * lu.solve(B) + D;
}

std::vector<std::complex<double>> invariant_zeros(const StateSpace& model) {
  const Eigen::Index n = model.order(), m = model.num_inputs(), q = model.num_outputs();
  std::vector<std::complex<double>> zeros;
  if (m != q || n == 0) return zeros;
  Eigen::MatrixXd M = Eigen::MatrixXd::Zero(n + m, n + m), E = Eigen::MatrixXd::Zero(n + m, n + m);
  M.topLeftCorner(n, n) = model.A;
  M.topRightCorner(n, m) = model.B;
  M.bottomLeftCorner(q, n) = model.C;
  M.bottomRightCorner(q, m) = model.D.size() ? model.D : Eigen::MatrixXd::Zero(q, m);
  E.topLeftCorner(n, n).setIdentity();
  Eigen::GeneralizedEigenSolver<Eigen::MatrixXd> ges(M, E);
  if (ges.info() != Eigen::Success) return zeros;
  const double scale = std::max(1.0, M.norm());
  for (Eigen::Index k = 0; k < ges.alphas().size(); ++k) {
    const double beta = ges.betas()(k);
    if (std::abs(beta) <= 1e-9 * scale) continue;
    const std::complex<double> z = ges.alphas()(k) / beta;
    if (std::isfinite(z.real()) && std::isfinite(z.imag()) && std::abs(z) < 1e6) zeros.push_back(z);
  }
  return zeros;
}

StateSpace c2d_zoh(const StateSpace& c, double dt) {
  LOOPID_THROW_UNLESS(dt > 0, "dt must be positive");
  const Eigen::Index n = c.A.rows(), m = c.B.cols();
  Eigen::MatrixXd M = Eigen::MatrixXd::Zero(n + m, n + m);
  M.topLeftCorner(n, n) = c.A * dt;
  M.topRightCorner(n, m) = c.B * dt;
  const Eigen::MatrixXd E = M.exp();
  StateSpace d = c;
  d.dt = dt;
  d.A = E.topLeftCorner(n, n);
  d.B = E.topRightCorner(n, m);
  return d;
}

Mode eigenvalue_mode(std::complex<double> z, double dt) {
  Mode md;
  md.eigenvalue = z;
  const double r = std::abs(z);
  md.stable = r < 1.0;
  if (r > 0) {
    const std::complex<double> s = std::log(z) / dt;
    const double w = std::abs(s);
    md.frequency_hz = w / (2.0 * M_PI);
    md.damping_ratio = w > 0 ? -s.real() / w : 1.0;
  } else {
    md.frequency_hz = std::numeric_limits<double>::infinity();
    md.damping_ratio = 1.0;
  }
  return md;
}

std::vector<Mode> modes(const StateSpace& model) {
  std::vector<Mode> out;
  const Eigen::VectorXcd p = model.poles();
  for (Eigen::Index i = 0; i < p.size(); ++i) out.push_back(eigenvalue_mode(p(i), model.dt));
  std::sort(out.begin(), out.end(), [](const Mode& a, const Mode& b) {
    if (a.frequency_hz != b.frequency_hz) return a.frequency_hz < b.frequency_hz;
    return a.eigenvalue.imag() > b.eigenvalue.imag();
  });
  return out;
}

// Structure-preserving doubling for X = AᵀXA − AᵀXB(R + BᵀXB)^{−1}BᵀXA + Q.
static bool dare_control(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& Q,
                         const Eigen::MatrixXd& R, Eigen::MatrixXd* X) {
  const Eigen::Index n = A.rows();
  Eigen::LDLT<Eigen::MatrixXd> Rf(R);
  if (Rf.info() != Eigen::Success) return false;
  Eigen::MatrixXd Ak = A;
  Eigen::MatrixXd G = B * Rf.solve(B.transpose());
  Eigen::MatrixXd H = Q;
  const Eigen::MatrixXd I = Eigen::MatrixXd::Identity(n, n);
  for (int it = 0; it < 100; ++it) {
    Eigen::PartialPivLU<Eigen::MatrixXd> W(I + G * H);
    const Eigen::MatrixXd WA = W.solve(Ak);
    const Eigen::MatrixXd WG = W.solve(G);
    const Eigen::MatrixXd Hn = H + Ak.transpose() * H * WA;
    const Eigen::MatrixXd Gn = G + Ak * WG * Ak.transpose();
    Ak = Ak * WA;
    const double change = (Hn - H).norm() / std::max(1.0, Hn.norm());
    H = 0.5 * (Hn + Hn.transpose());
    G = 0.5 * (Gn + Gn.transpose());
    if (!H.allFinite()) return false;
    if (change < 1e-14) {
      *X = H;
      return true;
    }
  }
  return false;
}

bool kalman_gain(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, const Eigen::MatrixXd& Q,
                 const Eigen::MatrixXd& R, const Eigen::MatrixXd& S, Eigen::MatrixXd* K, Eigen::MatrixXd* P) {
  const Eigen::Index n = A.rows(), q = C.rows();
  Eigen::MatrixXd Sx = S.size() ? S : Eigen::MatrixXd::Zero(n, q);
  // Remove the cross covariance: A_s = A − S R^{−1} C, Q_s = Q − S R^{−1} Sᵀ.
  Eigen::LDLT<Eigen::MatrixXd> Rf(R);
  const Eigen::MatrixXd As = A - Sx * Rf.solve(C);
  const Eigen::MatrixXd Qs = Q - Sx * Rf.solve(Sx.transpose());
  Eigen::MatrixXd X;
  if (!dare_control(As.transpose(), C.transpose(), Qs, R, &X)) return false;
  const Eigen::MatrixXd M = C * X * C.transpose() + R;
  *K = (A * X * C.transpose() + Sx) * M.inverse();
  if (P) *P = X;
  return K->allFinite();
}

bool lqr_gain(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& Q,
              const Eigen::MatrixXd& R, Eigen::MatrixXd* F) {
  Eigen::MatrixXd X;
  if (!dare_control(A, B, Q, R, &X)) return false;
  const Eigen::MatrixXd M = R + B.transpose() * X * B;
  *F = M.ldlt().solve(B.transpose() * X * A);
  return F->allFinite();
}

}  // namespace loopid
