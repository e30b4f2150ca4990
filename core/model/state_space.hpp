#pragma once
/// \file state_space.hpp
/// Discrete linear state-space models in innovations form
///   x(k+1) = A x(k) + B u(k) + K e(k),   y(k) = C x(k) + D u(k) + e(k),
/// with an optional state-feedback gain F of the identified controller
/// (u_f = −F x). Sizes: A n×n, B n×m, C q×n, D q×m, K n×q (or empty), F m×n
/// (or empty). Markov parameters are per sample: nothing is divided by dt.

#include <Eigen/Dense>
#include <complex>
#include <string>
#include <vector>

namespace loopid {

struct StateSpace {
  double dt = 1.0;
  Eigen::MatrixXd A, B, C, D;
  Eigen::MatrixXd K;  ///< Kalman gain (innovations form), n × q, or empty
  Eigen::MatrixXd F;  ///< controller state-feedback gain, m × n, or empty

  int order() const { return static_cast<int>(A.rows()); }
  int num_inputs() const { return static_cast<int>(B.cols()); }
  int num_outputs() const { return static_cast<int>(C.rows()); }
  bool has_kalman_gain() const { return K.size() > 0; }
  bool has_controller_gain() const { return F.size() > 0; }

  /// Throws std::invalid_argument (with the sizes) when the matrices disagree.
  void check_consistent() const;

  /// Eigenvalues of A.
  Eigen::VectorXcd poles() const;
  /// max |eig(A)| < 1 − margin.
  bool is_stable(double margin = 1e-9) const;

  /// System Markov parameters Y_0 = D, Y_k = C A^{k−1} B for k = 0..count−1.
  std::vector<Eigen::MatrixXd> markov_parameters(int count) const;
  /// Kalman Markov parameters Z_k = C A^{k−1} K, k = 1..count (index 0 = Z_1).
  std::vector<Eigen::MatrixXd> kalman_markov_parameters(int count) const;
  /// Controller Markov parameters W_k = −F A^{k−1} B, k = 1..count.
  std::vector<Eigen::MatrixXd> controller_markov_parameters(int count) const;

  /// Frequency response C (e^{jωdt} I − A)^{−1} B + D at frequency f [Hz].
  Eigen::MatrixXcd frequency_response(double frequency_hz) const;
  /// DC gain D + C (I − A)^{−1} B (throws when A has an eigenvalue at 1).
  Eigen::MatrixXd dc_gain() const;
};

/// Invariant zeros of a square model (m = q): the finite generalized
/// eigenvalues λ of the Rosenbrock pencil [A − λI, B; C, D] (infinite ones,
/// |β| ≤ 1e-9·‖pencil‖, dropped). Empty for a non-square model.
std::vector<std::complex<double>> invariant_zeros(const StateSpace& model);

/// Zero-order-hold discretization of a continuous model (A, B, C, D) at dt
/// via the matrix exponential of [[A B],[0 0]]·dt.
StateSpace c2d_zoh(const StateSpace& continuous, double dt);

/// A mode of a discrete model: eigenvalue z, s = log(z)/dt, frequency |s|/2π,
/// damping −Re(s)/|s|.
struct Mode {
  std::complex<double> eigenvalue;
  double frequency_hz = 0.0;
  double damping_ratio = 0.0;
  bool stable = true;
};
/// The mode of one eigenvalue z of a model sampled at dt: s = ln(z)/dt,
/// f = |s|/2π, ζ = −Re s/|s| (z = 0: f = inf, ζ = 1), stable when |z| < 1.
Mode eigenvalue_mode(std::complex<double> z, double dt);
/// Modes of A, sorted by frequency then by |z|; one entry per eigenvalue
/// (complex pairs give two entries, conjugates of each other).
std::vector<Mode> modes(const StateSpace& model);

/// Steady-state Kalman filter gain in predictor form for
/// x+ = A x + w, y = C x + v, cov(w) = Q, cov(v) = R, cov(w, v) = S:
/// K = (A P Cᵀ + S)(C P Cᵀ + R)^{−1} with P the stabilizing solution of the
/// discrete algebraic Riccati equation, by doubling iteration.
/// Returns false when the iteration does not converge.
bool kalman_gain(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, const Eigen::MatrixXd& Q,
                 const Eigen::MatrixXd& R, const Eigen::MatrixXd& S, Eigen::MatrixXd* K,
                 Eigen::MatrixXd* P = nullptr);

/// Discrete LQR state-feedback gain F (u = −F x) minimizing Σ xᵀQx + uᵀRu.
bool lqr_gain(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& Q,
              const Eigen::MatrixXd& R, Eigen::MatrixXd* F);

}  // namespace loopid
