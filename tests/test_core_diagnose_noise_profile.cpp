// The intervals of a whitened (prediction-error) estimate under feedback
// with the noise model profiled out (core/diagnosis/intervals.hpp
// profile_noise_model), on a seeded family of closed loops where the
// estimator and its exact asymptotics are simple: y_t = b u_{t−1} + v_t,
// v_t = a v_{t−1} + e_t, u_t = −k y_t + r_t (b = 1; |bk| < 1), estimated by
// the criterion the diagnosis uses, Σ (W (y − b u_{−1}))² with W the AR(p)
// whitening filter of the residual (residuals.hpp joint_whitening), W and b
// alternated to their joint optimum. Configurations: a in 0.3–0.95, k in
// 0.2–0.9, r's share σ_r/σ_e in 0.1–1, 2 000–8 000 samples, p = 10.
//
// Over 150 noise draws per configuration the estimates' spread must match
// the rms of the claimed σ within [0.8, 1.25] (the spread of 150 draws is
// known to about 6 %, so the band is 3.5 of its σ each way), and the
// pooled 95 % coverage must be at least 92 %. The same σ with the noise
// model held known (the whitened Jacobian not profiled) must come out too
// small where the noise drives much of u (σ_r/σ_e ≤ 0.5: spread/σ above
// 1.2, 3 of its σ above 1; 1.3–1.75 measured), so the check can fail.

#include <catch2/catch.hpp>
#include <cmath>
#include <iostream>
#include <random>
#include <vector>

#include "core/diagnosis/intervals.hpp"
#include "core/diagnosis/residuals.hpp"

using namespace loopid::diagnosis;

namespace {

struct Draw {
  double estimate = 0, sigma_profiled = 0, sigma_held = 0;
};

Draw one_draw(double a, double k, double sr, int N, int p, std::mt19937_64& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  const double b = 1.0;
  Eigen::RowVectorXd y(N), u(N);
  double v = 0, u_prev = 0;
  for (int t = 0; t < N; ++t) {
    v = a * v + g(rng);
    y(t) = b * u_prev + v;
    u(t) = -k * y(t) + sr * g(rng);
    u_prev = u(t);
  }
  // y_t against u_{t−1}, t = 1 … N − 1.
  const Eigen::MatrixXd Y = y.tail(N - 1), U = u.head(N - 1);
  double bh = 0;
  Whitening wf;
  for (int it = 0; it < 40; ++it) {
    wf = joint_whitening(Y - bh * U, p);
    const Eigen::MatrixXd wy = wf.apply(Y), wu = wf.apply(U);
    const double next = (wy.array() * wu.array()).sum() / wu.squaredNorm();
    const bool done = std::abs(next - bh) < 1e-12;
    bh = next;
    if (done) break;
  }
  wf = joint_whitening(Y - bh * U, p);
  const Eigen::MatrixXd r = Y - bh * U;
  const Eigen::MatrixXd w = wf.apply(r);
  const double s2 = w.squaredNorm() / static_cast<double>(w.size());
  Eigen::MatrixXd Jw = -wf.apply(U).transpose();  // (N − 1 − p) × 1, one row per sample
  Draw d;
  d.estimate = bh;
  d.sigma_held = std::sqrt(s2 / Jw.squaredNorm());
  profile_noise_model(r, wf.order, false, &Jw);
  d.sigma_profiled = std::sqrt(s2 / Jw.squaredNorm());
  return d;
}

}  // namespace

TEST_CASE("whitened intervals under feedback profile the estimated noise model", "[diagnosis][intervals]") {
  std::mt19937_64 rng(20261225);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  const int configurations = 8, draws = 150, p = 10;
  int covered = 0, judged = 0, held_narrow = 0, noise_driven = 0;
  for (int cfg = 0; cfg < configurations; ++cfg) {
    const double a = 0.3 + 0.65 * uni(rng);
    const double k = 0.2 + 0.7 * uni(rng);
    const double sr = std::exp(std::log(0.1) + std::log(10.0) * uni(rng));
    const int N = static_cast<int>(std::exp(std::log(2000.0) + std::log(4.0) * uni(rng)));
    std::vector<Draw> ds;
    for (int i = 0; i < draws; ++i) ds.push_back(one_draw(a, k, sr, N, p, rng));
    double mean = 0, s2p = 0, s2h = 0;
    for (const Draw& d : ds) {
      mean += d.estimate / draws;
      s2p += d.sigma_profiled * d.sigma_profiled / draws;
      s2h += d.sigma_held * d.sigma_held / draws;
      const bool in = std::abs(d.estimate - 1.0) <= 1.959963984540054 * d.sigma_profiled;
      covered += in;
      ++judged;
    }
    double var = 0;
    for (const Draw& d : ds) var += (d.estimate - mean) * (d.estimate - mean) / (draws - 1);
    const double spread = std::sqrt(var);
    const double ratio_profiled = spread / std::sqrt(s2p), ratio_held = spread / std::sqrt(s2h);
    std::cout << "a " << a << " k " << k << " sr " << sr << " N " << N << ": spread/σ profiled " << ratio_profiled
              << ", held " << ratio_held << ", mean error " << (mean - 1.0) / std::sqrt(s2p) << " σ\n";
    CHECK(ratio_profiled >= 0.8);
    CHECK(ratio_profiled <= 1.25);
    if (sr <= 0.5) {
      ++noise_driven;
      held_narrow += ratio_held > 1.2;
    }
  }
  std::cout << "pooled coverage " << covered << "/" << judged << "\n";
  CHECK(covered >= 0.92 * judged);
  REQUIRE(noise_driven > 0);
  CHECK(held_narrow == noise_driven);
}

TEST_CASE("profiling the noise model is the projection off the lagged residuals", "[diagnosis][intervals]") {
  // Exact algebra against a dense least-squares projection: 3 channels, the
  // third a multiple of the first one sample late (collinear lags, as a
  // command residual in closed-loop simulation), 9 000 samples (three of
  // the blocks the normal equations are accumulated in), p = 6, P = 2; the
  // joint filter and the per-row one. Agreement to 1e-9 of the Jacobian's
  // size (rounding of normal equations on regressors of condition ~1e3).
  std::mt19937_64 rng(7);
  std::normal_distribution<double> g(0.0, 1.0);
  const Eigen::Index rows = 3, N = 9000, p = 6, P = 2, Nw = N - p;
  Eigen::MatrixXd r(rows, N);
  double a = 0, b = 0;
  for (Eigen::Index t = 0; t < N; ++t) {
    a = 0.8 * a + g(rng);
    b = -0.5 * b + g(rng) + 0.3 * a;
    r(0, t) = a;
    r(1, t) = b;
    r(2, t) = t > 0 ? -0.7 * r(0, t - 1) : 0.0;
  }
  Eigen::MatrixXd J(rows * Nw, P);
  for (Eigen::Index i = 0; i < J.size(); ++i) J.data()[i] = g(rng) + 0.5 * r.data()[i % r.size()];
  for (bool joint : {true, false}) {
    Eigen::MatrixXd got = J;
    profile_noise_model(r, p, joint, &got);
    double worst = 0;
    for (Eigen::Index ch = 0; ch < rows; ++ch) {
      const Eigen::Index lags = joint ? rows : 1;
      Eigen::MatrixXd Phi(Nw, lags * p);
      for (Eigen::Index t = 0; t < Nw; ++t)
        for (Eigen::Index l = 1; l <= p; ++l)
          for (Eigen::Index c = 0; c < lags; ++c) Phi(t, lags * (l - 1) + c) = r(joint ? c : ch, p + t - l);
      const Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(Phi);
      for (Eigen::Index i = 0; i < P; ++i) {
        Eigen::VectorXd row(Nw), out(Nw);
        for (Eigen::Index t = 0; t < Nw; ++t) {
          row(t) = J(ch + rows * t, i);
          out(t) = got(ch + rows * t, i);
        }
        const Eigen::VectorXd expect = row - Phi * cod.solve(row);
        worst = std::max(worst, (out - expect).cwiseAbs().maxCoeff());
        // The profiled row is orthogonal to every lagged regressor.
        CHECK((Phi.transpose() * out).cwiseAbs().maxCoeff() <= 1e-7 * row.norm() * Phi.norm());
      }
    }
    INFO("joint " << joint);
    CHECK(worst <= 1e-9 * J.cwiseAbs().maxCoeff());
  }
}
