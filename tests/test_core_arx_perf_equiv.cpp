// The ARX normal equations from lagged correlations (core/okid/arx.hpp,
// arx_normal_equations) against the direct sums over an explicit regressor
// matrix built here from the documented layout, on seeded random data.
// Tolerance 1e-10 relative to the largest entry of each matrix: both are sums
// of the same N products in different orders (plus edge terms), so they agree
// to a few ulps times sqrt(N); 1e-10 leaves a wide margin and still catches any
// misplaced lag or edge row (those are O(1/N) of the entry, i.e. ≥ 1e-6 here).

#include <catch2/catch.hpp>

#include <random>

#include "core/okid/arx.hpp"

namespace {

struct Direct {
  Eigen::MatrixXd G, PY, PF, YY, FF;
};

Direct direct_sums(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, const Eigen::MatrixXd& uf, int P, bool feedthrough,
                   bool offset) {
  const Eigen::Index m = u.rows(), q = y.rows(), w = m + q, N = u.cols();
  const Eigen::Index md = feedthrough ? m : 0, hd = md + (offset ? 1 : 0), nreg = hd + P * w, M = N - P;
  Eigen::MatrixXd Phi(M, nreg);
  for (Eigen::Index r = 0; r < M; ++r) {
    const Eigen::Index k = P + r;
    if (md > 0) Phi.row(r).head(md) = u.col(k).transpose();
    if (offset) Phi(r, md) = 1.0;
    for (int i = 1; i <= P; ++i) {
      Phi.row(r).segment(hd + (i - 1) * w, m) = u.col(k - i).transpose();
      Phi.row(r).segment(hd + (i - 1) * w + m, q) = y.col(k - i).transpose();
    }
  }
  Direct d;
  d.G = Phi.transpose() * Phi;
  const Eigen::MatrixXd Yt = y.rightCols(M).transpose();
  d.PY = Phi.transpose() * Yt;
  d.YY = Yt.transpose() * Yt;
  if (uf.rows() > 0) {
    const Eigen::MatrixXd Ft = uf.rightCols(M).transpose();
    d.PF = Phi.transpose() * Ft;
    d.FF = Ft.transpose() * Ft;
  }
  return d;
}

double rel_diff(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  REQUIRE(a.rows() == b.rows());
  REQUIRE(a.cols() == b.cols());
  if (a.size() == 0) return 0.0;
  return (a - b).cwiseAbs().maxCoeff() / std::max(b.cwiseAbs().maxCoeff(), 1e-300);
}

Eigen::MatrixXd random_signals(Eigen::Index rows, Eigen::Index N, double mean, std::mt19937_64& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  Eigen::MatrixXd x(rows, N);
  // Coloured (first-order filtered) so lagged correlations are not ~0.
  Eigen::VectorXd state = Eigen::VectorXd::Zero(rows);
  for (Eigen::Index k = 0; k < N; ++k) {
    for (Eigen::Index c = 0; c < rows; ++c) state(c) = 0.8 * state(c) + g(rng);
    x.col(k) = state.array() + mean;
  }
  return x;
}

}  // namespace

TEST_CASE("ARX normal equations from lagged correlations equal the direct sums", "[arx][perf]") {
  std::mt19937_64 rng(20240613);
  struct Case {
    Eigen::Index N;
    int m, q, P;
    bool feedback, feedthrough, offset;
    double mean;
  };
  // Several chunks with a ragged last one (N − P not a multiple of 32768), a
  // single short chunk, with and without the head regressors and u_f, and
  // nonzero channel means (the constant regressor then correlates with all).
  const std::vector<Case> cases = {
      {100003, 2, 2, 7, true, true, true, 0.5},  {70001, 1, 3, 12, false, true, true, -2.0},
      {500, 2, 1, 20, true, false, true, 0.0},   {4000, 3, 2, 5, true, true, false, 1.0},
      {40000, 2, 2, 1, false, false, false, 0.0},
  };
  for (const auto& c : cases) {
    INFO("N = " << c.N << ", m = " << c.m << ", q = " << c.q << ", P = " << c.P << ", feedback " << c.feedback
                << ", feedthrough " << c.feedthrough << ", offset " << c.offset);
    const Eigen::MatrixXd u = random_signals(c.m, c.N, c.mean, rng);
    const Eigen::MatrixXd y = random_signals(c.q, c.N, -c.mean, rng);
    const Eigen::MatrixXd uf = c.feedback ? random_signals(c.m, c.N, 0.0, rng) : Eigen::MatrixXd(0, c.N);
    const Direct d = direct_sums(u, y, uf, c.P, c.feedthrough, c.offset);
    const loopid::ArxNormalEquations one = loopid::arx_normal_equations(u, y, uf, c.P, c.feedthrough, c.offset, 1);
    const loopid::ArxNormalEquations two = loopid::arx_normal_equations(u, y, uf, c.P, c.feedthrough, c.offset, 2);
    CHECK(one.rows == c.N - c.P);
    CHECK(rel_diff(one.G, d.G) <= 1e-10);
    CHECK(rel_diff(one.PY, d.PY) <= 1e-10);
    CHECK(rel_diff(one.YY, d.YY) <= 1e-10);
    if (c.feedback) {
      CHECK(rel_diff(one.PF, d.PF) <= 1e-10);
      CHECK(rel_diff(one.FF, d.FF) <= 1e-10);
    } else {
      CHECK(one.PF.cols() == 0);
    }
    // Fixed chunks reduced in a fixed order: bitwise the same for any thread count.
    CHECK((one.G.array() == two.G.array()).all());
    CHECK((one.PY.array() == two.PY.array()).all());
    CHECK((one.PF.array() == two.PF.array()).all());
    CHECK(one.G.isApprox(one.G.transpose(), 0.0));
  }
}

TEST_CASE("fit_arx gives the same model single-threaded and multi-threaded", "[arx][perf]") {
  std::mt19937_64 rng(77);
  loopid::Dataset data;
  data.u = random_signals(2, 80000, 0.0, rng);
  data.y = random_signals(2, 80000, 0.0, rng);
  data.r = random_signals(2, 80000, 0.0, rng);
  data.fill_default_names();
  loopid::ArxOptions opt;
  opt.markov_order = 10;
  opt.feedback_regression = true;
  opt.threads = 1;
  const loopid::ArxResult a = loopid::fit_arx(data, opt);
  opt.threads = 2;
  const loopid::ArxResult b = loopid::fit_arx(data, opt);
  REQUIRE(a.status == loopid::Status::kSuccess);
  REQUIRE(b.status == loopid::Status::kSuccess);
  CHECK(a.threads == 1);
  CHECK(b.threads == 2);
  REQUIRE(a.alpha.size() == b.alpha.size());
  for (std::size_t i = 0; i < a.alpha.size(); ++i) {
    CHECK((a.alpha[i].array() == b.alpha[i].array()).all());
    CHECK((a.beta[i].array() == b.beta[i].array()).all());
    CHECK((a.d[i].array() == b.d[i].array()).all());
    CHECK((a.c[i].array() == b.c[i].array()).all());
  }
  CHECK((a.residual_covariance.array() == b.residual_covariance.array()).all());
}
