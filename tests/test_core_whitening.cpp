// The joint whitening filter (core/diagnosis/residuals.hpp joint_whitening)
// on seeded vector ARMA(1,1) families: 2–4 channels, coupled dynamics of
// spectral radius 0.3–0.95, MA part up to 0.6, correlated innovations
// (correlations up to about ±0.9), 4000–20000 samples. The filter fitted on
// one record whitens another record of the same process: its rows must be white in time and across channels with unit covariance: every
// entry of their covariance at lags 0–5 within 6/√T of the identity's
// (the sample covariance of T white unit samples has entries of standard
// deviation 1/√T; 6 of them for the 40 draws × up to 96 entries) plus
// 3·d·p/T (the error of d·p fitted coefficients per row raises the
// whitened variance on new data by about d·p/T). The per-row filters, which
// ignore the coupling, must fail that check on the strongly coupled draws
// (so the check can fail).

#include <catch2/catch.hpp>
#include <cmath>
#include <random>

#include "core/diagnosis/residuals.hpp"

using namespace loopid::diagnosis;

namespace {

// max over lags 0..L and entries of |cov_l(w) − δ_l I|.
double whiteness_error(const Eigen::MatrixXd& w, int L) {
  const Eigen::Index d = w.rows(), T = w.cols();
  double worst = 0;
  for (int l = 0; l <= L; ++l) {
    const Eigen::MatrixXd c = w.rightCols(T - l) * w.leftCols(T - l).transpose() / static_cast<double>(T);
    const Eigen::MatrixXd target = Eigen::MatrixXd::Identity(d, d) * (l == 0 ? 1.0 : 0.0);
    worst = std::max(worst, (c - target).cwiseAbs().maxCoeff());
  }
  return worst;
}

}  // namespace

TEST_CASE("the joint whitening filter whitens coupled vector ARMA noise", "[diagnosis][whitening]") {
  std::mt19937_64 rng(20261224);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  std::normal_distribution<double> normal(0.0, 1.0);
  int coupled = 0, per_row_failed = 0;
  for (int draw = 0; draw < 40; ++draw) {
    const Eigen::Index d = 2 + static_cast<Eigen::Index>(uni(rng) * 2.999);
    const Eigen::Index N = 4000 + static_cast<Eigen::Index>(uni(rng) * 16000);
    Eigen::MatrixXd Phi(d, d), Theta(d, d), Lc(d, d);
    for (Eigen::Index i = 0; i < d; ++i)
      for (Eigen::Index j = 0; j < d; ++j) {
        Phi(i, j) = normal(rng);
        Theta(i, j) = normal(rng);
        Lc(i, j) = normal(rng);
      }
    const double radius = 0.3 + 0.65 * uni(rng);
    Phi *= radius / Phi.eigenvalues().cwiseAbs().maxCoeff();
    Theta *= 0.6 * uni(rng) / std::max(Theta.eigenvalues().cwiseAbs().maxCoeff(), 1e-12);
    // Two records of the process: the filter from the first, the check on
    // the second (on its own record a least-squares filter is orthogonal to
    // the lags it used: white by construction, a check that cannot fail).
    const auto record = [&]() {
      Eigen::MatrixXd out(d, N);
      Eigen::VectorXd prev = Eigen::VectorXd::Zero(d), e_prev = Eigen::VectorXd::Zero(d);
      for (Eigen::Index t = 0; t < N + 200; ++t) {
        Eigen::VectorXd e(d);
        for (Eigen::Index i = 0; i < d; ++i) e(i) = normal(rng);
        e = Lc * e;
        const Eigen::VectorXd now = Phi * prev + e + Theta * e_prev;
        prev = now;
        e_prev = e;
        if (t >= 200) out.col(t - 200) = now;
      }
      return out;
    };
    const Eigen::MatrixXd x = record(), y = record();
    const Whitening joint = joint_whitening(x, kWhiteningOrder);
    const Eigen::MatrixXd w = joint.apply(y);
    const double T = static_cast<double>(w.cols());
    const double tol = 6.0 / std::sqrt(T) + 3.0 * static_cast<double>(d * joint.order) / T;
    const double err = whiteness_error(w, 5);
    INFO("draw " << draw << ": d " << d << " N " << N << " radius " << radius << " error " << err << " tol " << tol);
    REQUIRE(joint.A.size() == static_cast<size_t>(kWhiteningOrder + 1));
    CHECK(err <= tol);
    // The coupling the per-row filters miss: the off-diagonal share of Φ.
    const double off = (Phi - Eigen::MatrixXd(Phi.diagonal().asDiagonal())).norm() / Phi.norm();
    if (off > 0.5 && radius > 0.6) {
      ++coupled;
      if (whiteness_error(whitening(x, kWhiteningOrder).apply(y), 5) > tol) ++per_row_failed;
    }
  }
  INFO(per_row_failed << " of " << coupled << " strongly coupled draws fail with per-row filters");
  CHECK(coupled >= 5);
  CHECK(per_row_failed == coupled);
}

TEST_CASE("the joint whitening filter of one row is the per-row filter", "[diagnosis][whitening]") {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> normal(0.0, 1.0);
  Eigen::MatrixXd x(1, 3000);
  double prev = 0;
  for (Eigen::Index t = 0; t < x.cols(); ++t) x(0, t) = prev = 0.9 * prev + normal(rng);
  const Eigen::MatrixXd a = joint_whitening(x, kWhiteningOrder).apply(x), b = whitening(x, kWhiteningOrder).apply(x);
  // The same arithmetic: equal to rounding.
  CHECK((a - b).cwiseAbs().maxCoeff() <= 1e-12 * b.cwiseAbs().maxCoeff());
}

TEST_CASE("the joint whitening filter gives a channel the others determine no weight", "[diagnosis][whitening]") {
  // Rows 0, 1: coupled AR(1) noise; row 2 a filter of them (as a command's
  // residual is the controller's response to the output's in closed-loop
  // simulation). The whitened rows: two of unit variance, white on a new
  // record (tolerance as above), one exactly zero (not an amplified
  // rounding error).
  std::mt19937_64 rng(11);
  std::normal_distribution<double> normal(0.0, 1.0);
  const Eigen::Index N = 8000;
  const auto record = [&]() {
    Eigen::MatrixXd x(3, N);
    double a = 0, b = 0;
    for (Eigen::Index t = 0; t < N; ++t) {
      const double na = 0.8 * a + 0.3 * b + normal(rng), nb = -0.2 * a + 0.6 * b + normal(rng);
      a = na;
      b = nb;
      x(0, t) = a;
      x(1, t) = b;
      x(2, t) = -0.7 * a + 0.4 * (t > 0 ? x(1, t - 1) : 0.0);
    }
    return x;
  };
  const Eigen::MatrixXd x = record(), y = record();
  const Whitening wf = joint_whitening(x, kWhiteningOrder);
  const Eigen::MatrixXd w = wf.apply(y);
  const double T = static_cast<double>(w.cols());
  Eigen::Index zero_rows = 0, unit_rows = 0;
  for (Eigen::Index i = 0; i < 3; ++i) {
    const double v = w.row(i).squaredNorm() / T;
    if (v == 0.0) ++zero_rows;
    if (std::abs(v - 1.0) <= 6.0 * std::sqrt(2.0 / T) + 3.0 * 3 * kWhiteningOrder / T) ++unit_rows;
  }
  CHECK(zero_rows == 1);
  CHECK(unit_rows == 2);
  CHECK(w.allFinite());
}

TEST_CASE("both whitening forms' colouring model inverts their filter", "[diagnosis][whitening]") {
  // The sandwich covariance takes Σ from the colouring model r_t = Σ_l Φ_l
  // r_{t−l} + C ε_t (its spectrum, intervals.hpp coloured_meat) for either
  // form: colouring any ε with it and
  // filtering with apply() must give ε back from sample p on, to rounding
  // (1e-9 of its size: 20 lags of a stable recursion). Per-row filters on
  // 1–3 rows, one of them without residual (zero filter, zero colouring);
  // the joint filter on coupled rows.
  std::mt19937_64 rng(29);
  std::normal_distribution<double> normal(0.0, 1.0);
  for (int rows = 1; rows <= 3; ++rows)
    for (bool joint : {false, true}) {
      const Eigen::Index N = 3000;
      Eigen::MatrixXd x = Eigen::MatrixXd::Zero(rows, N);
      for (Eigen::Index t = 1; t < N; ++t)
        for (int i = 0; i < rows; ++i)
          x(i, t) = (i == 2 && !joint) ? 0.0
                                       : 0.7 * x(i, t - 1) + (rows > 1 ? 0.2 * x((i + 1) % rows, t - 1) : 0.0) +
                                             normal(rng);  // spectral radius 0.9
      const Whitening wf = joint ? joint_whitening(x, kWhiteningOrder) : whitening(x, kWhiteningOrder);
      const int p = static_cast<int>(wf.Phi.size());
      REQUIRE(p == wf.order);
      Eigen::MatrixXd eps(rows, N), r = Eigen::MatrixXd::Zero(rows, N);
      for (Eigen::Index t = 0; t < N; ++t) {
        for (int i = 0; i < rows; ++i) eps(i, t) = normal(rng);
        r.col(t) = wf.colouring * eps.col(t);
        for (int l = 1; l <= p && t - l >= 0; ++l) r.col(t) += wf.Phi[static_cast<size_t>(l - 1)] * r.col(t - l);
      }
      const Eigen::MatrixXd back = wf.apply(r);
      Eigen::MatrixXd expect = eps.rightCols(N - p);
      // A row the filter gives no weight (no residual) comes back zero.
      for (int i = 0; i < rows; ++i)
        if (wf.colouring.row(i).isZero() && wf.colouring.col(i).isZero()) expect.row(i).setZero();
      INFO("rows " << rows << (joint ? " joint" : " per row"));
      CHECK((back - expect).cwiseAbs().maxCoeff() <= 1e-9 * eps.cwiseAbs().maxCoeff());
    }
}
