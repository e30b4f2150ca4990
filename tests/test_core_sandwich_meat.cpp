// The sandwich's meat Xᵀ Σ X of the diagnosis intervals (core/diagnosis/
// intervals.hpp coloured_meat), Σ the covariance of a residual under a
// whitening filter's colouring model.
//
// 1. Exact on known models: seeded vector AR(1)/AR(2) colouring models, 1–3
//    channels, spectral radius 0.3–0.9, colouring matrices of full and
//    deficient rank, X random (N = 300, 2 columns). Against Σ built from the
//    stationary autocovariances (γ0 = Φ γ0 Φᵀ + C Cᵀ by fixed-point
//    iteration for AR(1), the AR(2) by its companion form): relative error
//    1e-9 (the DFT of length L ≥ 2N periodises the covariance at lags
//    L − N ≥ N, where ρ^N ≤ 0.9^300 ≈ 2e-14; the rest is rounding).
// 2. Finite and right on the residual of a closed-loop simulation: the
//    command's residual is a dynamic controller's response to the output's
//    (u_t = 0.5 u_{t−1} − k0 y_t − k1 y_{t−1}), so the joint AR(20) fit's
//    regressors are collinear and its companion matrix has roots outside
//    the unit circle (checked: the case a recursion in time overflows on).
//    The meat from the fitted filter must be finite and within 15 % of the
//    meat of the true spectrum, for X white and X low-pass (the AR(20) fit
//    on 8000 samples estimates the spectrum: 0.1–11 % off on these draws,
//    the most on the most lightly damped noise with low-pass X).

#include <catch2/catch.hpp>
#include <Eigen/Eigenvalues>
#include <cmath>
#include <complex>
#include <random>
#include <unsupported/Eigen/FFT>
#include <vector>

#include "core/diagnosis/intervals.hpp"
#include "core/diagnosis/residuals.hpp"

using namespace loopid::diagnosis;

namespace {

// Σ_{t,s} X_tᵀ γ(t − s) X_s, γ(h) = E r_{t+h} r_tᵀ given for h = 0 … N−1.
Eigen::MatrixXd explicit_meat(const std::vector<Eigen::MatrixXd>& gamma, const Eigen::MatrixXd& X, Eigen::Index d) {
  const Eigen::Index N = X.rows() / d, P = X.cols();
  Eigen::MatrixXd m = Eigen::MatrixXd::Zero(P, P);
  for (Eigen::Index t = 0; t < N; ++t)
    for (Eigen::Index s = 0; s < N; ++s) {
      const Eigen::MatrixXd g = t >= s ? gamma[static_cast<size_t>(t - s)]
                                       : Eigen::MatrixXd(gamma[static_cast<size_t>(s - t)].transpose());
      m += X.middleRows(d * t, d).transpose() * g * X.middleRows(d * s, d);
    }
  return m;
}

double spectral_radius(const Whitening& wf) {
  const Eigen::Index p = static_cast<Eigen::Index>(wf.Phi.size());
  if (p == 0) return 0.0;
  const Eigen::Index d = wf.Phi[0].rows();
  Eigen::MatrixXd comp = Eigen::MatrixXd::Zero(d * p, d * p);
  for (Eigen::Index l = 0; l < p; ++l) comp.block(0, d * l, d, d) = wf.Phi[static_cast<size_t>(l)];
  if (p > 1) comp.block(d, 0, d * (p - 1), d * (p - 1)).setIdentity();
  return Eigen::EigenSolver<Eigen::MatrixXd>(comp, false).eigenvalues().cwiseAbs().maxCoeff();
}

}  // namespace

TEST_CASE("the sandwich's meat is exact on known colouring models", "[diagnosis][whitening]") {
  std::mt19937_64 rng(1224);
  std::uniform_real_distribution<double> uni(-1.0, 1.0);
  std::normal_distribution<double> normal(0.0, 1.0);
  int checked = 0;
  for (int draw = 0; draw < 24; ++draw) {
    const Eigen::Index d = 1 + draw % 3, p = 1 + (draw / 3) % 2, N = 300, P = 2;
    // A stable AR(p) model: companion matrix scaled to radius 0.3–0.9.
    Eigen::MatrixXd comp = Eigen::MatrixXd::Zero(d * p, d * p);
    for (Eigen::Index i = 0; i < d; ++i)
      for (Eigen::Index j = 0; j < d * p; ++j) comp(i, j) = uni(rng);
    if (p > 1) comp.block(d, 0, d * (p - 1), d * (p - 1)).setIdentity();
    const double rho = Eigen::EigenSolver<Eigen::MatrixXd>(comp, false).eigenvalues().cwiseAbs().maxCoeff();
    const double target = 0.3 + 0.6 * (0.5 + 0.5 * uni(rng));
    // Scaling Φ_l by s^l scales the roots by s.
    const double s = target / rho;
    Whitening wf;
    wf.order = static_cast<int>(p);
    for (Eigen::Index l = 0; l < p; ++l) wf.Phi.push_back(comp.block(0, d * l, d, d) * std::pow(s, l + 1));
    wf.colouring = Eigen::MatrixXd::Zero(d, d);
    for (Eigen::Index i = 0; i < d; ++i)
      for (Eigen::Index j = 0; j < d; ++j) wf.colouring(i, j) = uni(rng);
    if (d > 1 && draw % 2 == 1) wf.colouring.col(d - 1).setZero();  // deficient rank
    const Eigen::MatrixXd R = Eigen::MatrixXd::Identity(d, d);
    // Stationary autocovariances from the companion form x_t = F x_{t−1} + G ε_t.
    Eigen::MatrixXd F = Eigen::MatrixXd::Zero(d * p, d * p), G = Eigen::MatrixXd::Zero(d * p, d);
    for (Eigen::Index l = 0; l < p; ++l) F.block(0, d * l, d, d) = wf.Phi[static_cast<size_t>(l)];
    if (p > 1) F.block(d, 0, d * (p - 1), d * (p - 1)).setIdentity();
    G.topRows(d) = wf.colouring;
    Eigen::MatrixXd Gam0 = G * G.transpose();
    for (int it = 0; it < 4000; ++it) Gam0 = F * Gam0 * F.transpose() + G * G.transpose();
    std::vector<Eigen::MatrixXd> gamma;
    Eigen::MatrixXd Fh = Eigen::MatrixXd::Identity(d * p, d * p);
    for (Eigen::Index h = 0; h < N; ++h) {
      gamma.push_back((Fh * Gam0).topLeftCorner(d, d));
      Fh = F * Fh;
    }
    Eigen::MatrixXd X(d * N, P);
    for (Eigen::Index i = 0; i < X.rows(); ++i)
      for (Eigen::Index j = 0; j < P; ++j) X(i, j) = normal(rng);
    const Eigen::MatrixXd exact = explicit_meat(gamma, X, d);
    const Eigen::MatrixXd got = coloured_meat(wf, X, d, R);
    INFO("draw " << draw << ": " << d << " channels, AR(" << p << "), radius " << target);
    CHECK((got - exact).norm() <= 1e-9 * exact.norm());
    ++checked;
  }
  CHECK(checked == 24);
}

TEST_CASE("the sandwich's meat is finite and right on a closed-loop simulation's residual",
          "[diagnosis][whitening]") {
  std::mt19937_64 rng(77);
  std::normal_distribution<double> normal(0.0, 1.0);
  int checked = 0;
  for (int draw = 0; draw < 6; ++draw) {
    const Eigen::Index N = 8000, d = 2;
    // y: AR(2) noise, poles at radius 0.9–0.97 and angle 0.1–0.6 rad; u:
    // a dynamic controller's response to it.
    const double r = 0.9 + 0.014 * draw, th = 0.1 + 0.1 * draw, k0 = 0.8 + 0.1 * draw, k1 = -0.3;
    const double a1 = 2 * r * std::cos(th), a2 = -r * r;
    Eigen::MatrixXd e = Eigen::MatrixXd::Zero(d, N);
    for (Eigen::Index t = 2; t < N; ++t) {
      e(0, t) = a1 * e(0, t - 1) + a2 * e(0, t - 2) + normal(rng);
      e(1, t) = 0.5 * e(1, t - 1) - k0 * e(0, t) - k1 * e(0, t - 1);
    }
    const Whitening wf = joint_whitening(e, kWhiteningOrder);
    const Eigen::MatrixXd w = wf.apply(e);
    const Eigen::MatrixXd R = w * w.transpose() / static_cast<double>(w.cols());
    INFO("draw " << draw << ": companion radius of the fit " << spectral_radius(wf));
    // The case the meat must handle: a root outside the unit circle.
    CHECK(spectral_radius(wf) > 1.0);
    for (bool lowpass : {false, true}) {
      Eigen::MatrixXd X = Eigen::MatrixXd::Zero(d * N, 2);
      for (Eigen::Index j = 0; j < 2; ++j)
        for (Eigen::Index t = 0; t < N; ++t)
          for (Eigen::Index a = 0; a < d; ++a)
            X(d * t + a, j) = normal(rng) + (lowpass && t > 0 ? 0.95 * X(d * (t - 1) + a, j) : 0.0);
      // The true spectrum: S(ω) = v(ω) S_y(ω) v(ω)ᴴ, v = [1; K(ω)],
      // K(ω) = −(k0 + k1 z⁻¹)/(1 − 0.5 z⁻¹), S_y = 1/|1 − a1 z⁻¹ − a2 z⁻²|².
      const Eigen::Index L = fast_fft_size(2 * N);
      std::vector<std::vector<std::complex<double>>> Xh(static_cast<size_t>(2 * d));
      Eigen::FFT<double> fft;
      for (Eigen::Index j = 0; j < 2; ++j)
        for (Eigen::Index a = 0; a < d; ++a) {
          std::vector<double> buf(static_cast<size_t>(L), 0.0);
          for (Eigen::Index t = 0; t < N; ++t) buf[static_cast<size_t>(t)] = X(d * t + a, j);
          fft.fwd(Xh[static_cast<size_t>(d * j + a)], buf);
        }
      Eigen::MatrixXd truth = Eigen::MatrixXd::Zero(2, 2);
      for (Eigen::Index k = 0; k < L; ++k) {
        const std::complex<double> zi = std::polar(1.0, -2.0 * M_PI * static_cast<double>(k) / static_cast<double>(L));
        const double Sy = 1.0 / std::norm(1.0 - a1 * zi - a2 * zi * zi);
        const std::complex<double> K = -(k0 + k1 * zi) / (1.0 - 0.5 * zi);
        Eigen::RowVectorXcd q(2);  // vᴴ X̂, v = [1; K]
        for (Eigen::Index j = 0; j < 2; ++j)
          q(j) = Xh[static_cast<size_t>(d * j)][static_cast<size_t>(k)] +
                 std::conj(K) * Xh[static_cast<size_t>(d * j + 1)][static_cast<size_t>(k)];
        truth += (q.adjoint() * q).real() * Sy;
      }
      truth /= static_cast<double>(L);
      const Eigen::MatrixXd got = coloured_meat(wf, X, d, R);
      INFO((lowpass ? "low-pass X" : "white X") << ": meat " << got << "\ntrue " << truth);
      REQUIRE(got.allFinite());
      CHECK((got - truth).norm() <= 0.15 * truth.norm());
      ++checked;
    }
  }
  CHECK(checked == 12);
}
