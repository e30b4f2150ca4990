// Tests of core/state_space: discretisation, Riccati gains, Markov parameters,
// frequency response and modes, against analytic results and independent
// computations in tests/support.

#include <catch2/catch.hpp>

#include <cmath>
#include <complex>
#include <random>

#include "core/model/state_space.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

using loopid::StateSpace;
using loopid::testing::CompareType;
using loopid::testing::IsApprox;

namespace {
constexpr double kPi = 3.14159265358979323846;

StateSpace continuous(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B) {
  StateSpace s;
  s.A = A;
  s.B = B;
  s.C = Eigen::MatrixXd::Identity(A.rows(), A.rows());
  s.D = Eigen::MatrixXd::Zero(A.rows(), B.cols());
  return s;
}

/// DARE residual of the filter form: P − (A P Aᵀ + Q − M (C P Cᵀ + R)⁻¹ Mᵀ), M = A P Cᵀ + S.
Eigen::MatrixXd filter_dare_residual(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, const Eigen::MatrixXd& Q,
                                     const Eigen::MatrixXd& R, const Eigen::MatrixXd& S, const Eigen::MatrixXd& P) {
  const Eigen::MatrixXd M = A * P * C.transpose() + S;
  return P - (A * P * A.transpose() + Q - M * (C * P * C.transpose() + R).inverse() * M.transpose());
}
}  // namespace

TEST_CASE("c2d_zoh matches the analytic discretisation of a first-order system", "[core][state_space]") {
  // ẋ = a x + b u: Ad = e^{a dt}, Bd = (e^{a dt} − 1)/a · b. The matrix
  // exponential is accurate to a few ulps here, hence 1e-13 relative.
  const double a = -2.0, b = 3.0, dt = 0.1;
  StateSpace c = continuous(Eigen::MatrixXd::Constant(1, 1, a), Eigen::MatrixXd::Constant(1, 1, b));
  const StateSpace d = loopid::c2d_zoh(c, dt);
  CHECK(d.dt == dt);
  REQUIRE_THAT(d.A, IsApprox(Eigen::MatrixXd::Constant(1, 1, std::exp(a * dt)), 1e-13));
  REQUIRE_THAT(d.B, IsApprox(Eigen::MatrixXd::Constant(1, 1, (std::exp(a * dt) - 1.0) / a * b), 1e-13));
  REQUIRE_THAT(d.C, IsApprox(c.C, 0.0, CompareType::kAbsolute));
  REQUIRE_THAT(d.D, IsApprox(c.D, 0.0, CompareType::kAbsolute));
}

TEST_CASE("c2d_zoh matches the analytic double integrator and oscillator", "[core][state_space]") {
  const double dt = 0.05;
  SECTION("double integrator: Ad = [1 dt; 0 1], Bd = [dt²/2; dt]") {
    Eigen::MatrixXd A(2, 2), B(2, 1), Ad(2, 2), Bd(2, 1);
    A << 0, 1, 0, 0;
    B << 0, 1;
    Ad << 1, dt, 0, 1;
    Bd << dt * dt / 2, dt;
    const StateSpace d = loopid::c2d_zoh(continuous(A, B), dt);
    // Exact in exact arithmetic (nilpotent A): round-off only, 1e-14 absolute.
    REQUIRE_THAT(d.A, IsApprox(Ad, 1e-14, CompareType::kAbsolute));
    REQUIRE_THAT(d.B, IsApprox(Bd, 1e-14, CompareType::kAbsolute));
  }
  SECTION("undamped oscillator ẍ = −ω² x + u") {
    const double w = 2 * kPi * 2.0, c = std::cos(w * dt), s = std::sin(w * dt);
    Eigen::MatrixXd A(2, 2), B(2, 1), Ad(2, 2), Bd(2, 1);
    A << 0, 1, -w * w, 0;
    B << 0, 1;
    Ad << c, s / w, -w * s, c;
    Bd << (1 - c) / (w * w), s / w;
    const StateSpace d = loopid::c2d_zoh(continuous(A, B), dt);
    // Entries are O(ω) = 12.6 at most; the exponential is accurate to ~1e-14 relative.
    REQUIRE_THAT(d.A, IsApprox(Ad, 1e-12));
    REQUIRE_THAT(d.B, IsApprox(Bd, 1e-12, CompareType::kNormRelative));
  }
}

TEST_CASE("modes of a discretised lightly damped pair give its frequency and damping", "[core][state_space]") {
  // A continuous pair ωn = 2π·3 Hz, ζ = 0.05 and a real pole at s = −5, ZOH at
  // dt = 0.01: eig(Ad) = e^{s dt} exactly, so log(z)/dt recovers s (no aliasing,
  // |s| dt = 0.19 < π). Tolerance 1e-9: the log and the eigen-solver each
  // contribute ~1e-14 relative, divided by dt = 0.01.
  const double fn = 3.0, zeta = 0.05, wn = 2 * kPi * fn, dt = 0.01;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(3, 3), B(3, 1);
  A(0, 1) = 1;
  A(1, 0) = -wn * wn;
  A(1, 1) = -2 * zeta * wn;
  A(2, 2) = -5.0;
  B << 0, 1, 1;
  StateSpace c = continuous(A, B);
  const StateSpace d = loopid::c2d_zoh(c, dt);
  const auto md = loopid::modes(d);
  REQUIRE(md.size() == 3);
  // Sorted by frequency: the real pole (5/2π = 0.796 Hz) first, then the pair.
  CHECK(md[0].frequency_hz == Approx(5.0 / (2 * kPi)).epsilon(1e-9));
  CHECK(md[0].damping_ratio == Approx(1.0).epsilon(1e-9));
  CHECK(std::abs(md[0].eigenvalue - std::exp(-5.0 * dt)) < 1e-13);
  for (int i = 1; i <= 2; ++i) {
    CHECK(md[i].frequency_hz == Approx(fn).epsilon(1e-9));
    CHECK(md[i].damping_ratio == Approx(zeta).epsilon(1e-9));
    CHECK(md[i].stable);
  }
  CHECK(std::abs(md[1].eigenvalue - std::conj(md[2].eigenvalue)) < 1e-13);
  CHECK(md[0].stable);

  // An unstable continuous pole s = +1 gives damping −1 and stable = false.
  StateSpace u = continuous(Eigen::MatrixXd::Constant(1, 1, 1.0), Eigen::MatrixXd::Constant(1, 1, 1.0));
  const auto mu = loopid::modes(loopid::c2d_zoh(u, dt));
  REQUIRE(mu.size() == 1);
  CHECK(mu[0].damping_ratio == Approx(-1.0).epsilon(1e-9));
  CHECK(mu[0].frequency_hz == Approx(1.0 / (2 * kPi)).epsilon(1e-9));
  CHECK_FALSE(mu[0].stable);
}

TEST_CASE("kalman_gain agrees with an independent Riccati iteration", "[core][state_space]") {
  // The doubling iteration and the plain iteration converge to the same
  // stabilising DARE solution; both stop at ~1e-15 relative change, so the
  // gains agree to 1e-9 (norm-relative) with margin for the conditioning of
  // the lightly damped plants (|eig| up to 0.95).
  for (std::uint64_t seed : {11u, 12u, 13u}) {
    for (auto kind : {loopid::testing::PlantKind::kStable, loopid::testing::PlantKind::kUnstableReal}) {
      std::mt19937_64 rng(seed);
      auto po = loopid::testing::mimo_2x2(4, kind);
      const StateSpace p = loopid::testing::random_plant(po, rng);
      const int n = p.order(), q = p.num_outputs();
      const Eigen::MatrixXd G = loopid::testing::gaussian(n, n, rng);
      const Eigen::MatrixXd Q = 0.1 * G * G.transpose() + 0.01 * Eigen::MatrixXd::Identity(n, n);
      const Eigen::MatrixXd R = 0.2 * Eigen::MatrixXd::Identity(q, q);
      const Eigen::MatrixXd S = 0.02 * loopid::testing::gaussian(n, q, rng);
      for (bool with_s : {false, true}) {
        const Eigen::MatrixXd Sx = with_s ? S : Eigen::MatrixXd::Zero(n, q);
        INFO("seed " << seed << (kind == loopid::testing::PlantKind::kStable ? " stable" : " unstable")
                     << (with_s ? " with S" : " S=0"));
        Eigen::MatrixXd K, P, Kref, Pref;
        REQUIRE(loopid::kalman_gain(p.A, p.C, Q, R, Sx, &K, &P));
        REQUIRE(loopid::testing::riccati_iteration_kalman(p.A, p.C, Q, R, Sx, &Kref, &Pref));
        REQUIRE_THAT(K, IsApprox(Kref, 1e-9, CompareType::kNormRelative));
        REQUIRE_THAT(P, IsApprox(Pref, 1e-9, CompareType::kNormRelative));
        // P solves the DARE (residual relative to ‖P‖) and A − K C is stable.
        CHECK(filter_dare_residual(p.A, p.C, Q, R, Sx, P).norm() < 1e-10 * P.norm());
        CHECK(loopid::testing::spectral_radius(p.A - K * p.C) < 1.0);
      }
    }
  }
}

TEST_CASE("lqr_gain agrees with an independent Riccati iteration and stabilises", "[core][state_space]") {
  // Same reasoning as for kalman_gain: two converged DARE solvers, 1e-9.
  for (std::uint64_t seed : {21u, 22u}) {
    std::mt19937_64 rng(seed);
    const StateSpace p = loopid::testing::random_plant(loopid::testing::siso_unstable(5), rng);
    const int n = p.order();
    const Eigen::MatrixXd Q = p.C.transpose() * p.C + 0.1 * Eigen::MatrixXd::Identity(n, n);
    const Eigen::MatrixXd R = Eigen::MatrixXd::Identity(1, 1);
    Eigen::MatrixXd F, Fref;
    REQUIRE(loopid::lqr_gain(p.A, p.B, Q, R, &F));
    REQUIRE(loopid::testing::riccati_iteration_lqr(p.A, p.B, Q, R, &Fref));
    INFO("seed " << seed);
    REQUIRE_THAT(F, IsApprox(Fref, 1e-9, CompareType::kNormRelative));
    CHECK(loopid::testing::spectral_radius(p.A) > 1.0);
    CHECK(loopid::testing::spectral_radius(p.A - p.B * F) < 1.0);
  }
}

TEST_CASE("Markov parameters, frequency response and DC gain match direct formulas", "[core][state_space]") {
  std::mt19937_64 rng(31);
  auto po = loopid::testing::mimo_2x2(5);
  po.feedthrough = true;
  StateSpace p = loopid::testing::random_plant(po, rng);
  p.dt = 0.02;
  p.K = loopid::testing::gaussian(5, 2, rng);
  p.F = loopid::testing::gaussian(2, 5, rng);
  const int count = 30;
  // Powers of A computed in tests/support; both are the same products up to
  // round-off (|eig| ≤ 0.95, entries O(1)): 1e-12 norm-relative per block.
  const auto Y = loopid::testing::markov_sequence(p.A, p.B, p.C, p.D, count);
  const auto Z = loopid::testing::markov_sequence(p.A, p.K, p.C, Eigen::MatrixXd::Zero(2, 2), count);
  const auto W = loopid::testing::markov_sequence(p.A, p.B, -p.F, Eigen::MatrixXd::Zero(2, 2), count);
  const auto y = p.markov_parameters(count + 1);  // Y_0..Y_count
  const auto z = p.kalman_markov_parameters(count);  // Z_1..Z_count at index 0..
  const auto w = p.controller_markov_parameters(count);
  REQUIRE(y.size() == static_cast<size_t>(count + 1));
  REQUIRE(z.size() == static_cast<size_t>(count));
  REQUIRE(w.size() == static_cast<size_t>(count));
  CHECK_THAT(y[0], IsApprox(p.D, 0.0, CompareType::kAbsolute));
  for (int k = 1; k <= count; ++k) {
    INFO("k = " << k);
    CHECK_THAT(y[k], IsApprox(Y[k], 1e-12, CompareType::kNormRelative));
    CHECK_THAT(z[k - 1], IsApprox(Z[k], 1e-12, CompareType::kNormRelative));
    CHECK_THAT(w[k - 1], IsApprox(W[k], 1e-12, CompareType::kNormRelative));
  }
  // G(e^{jωdt}) = C (zI − A)⁻¹ B + D at a few frequencies below Nyquist (25 Hz).
  for (double f : {0.0, 0.7, 3.1, 12.0, 24.0}) {
    const std::complex<double> z1 = std::exp(std::complex<double>(0.0, 2 * kPi * f * p.dt));
    const Eigen::MatrixXcd Ac = p.A.cast<std::complex<double>>();
    const Eigen::MatrixXcd G = p.C.cast<std::complex<double>>() *
                                   (z1 * Eigen::MatrixXcd::Identity(5, 5) - Ac).partialPivLu().solve(
                                       p.B.cast<std::complex<double>>()) +
                               p.D.cast<std::complex<double>>();
    const Eigen::MatrixXcd H = p.frequency_response(f);
    INFO("f = " << f);
    // Solving a 5×5 system at distance ≥ 0.05 from the poles: 1e-10 relative to ‖G‖.
    CHECK((H - G).norm() <= 1e-10 * G.norm());
  }
  const Eigen::MatrixXd dc = p.D + p.C * (Eigen::MatrixXd::Identity(5, 5) - p.A).partialPivLu().solve(p.B);
  REQUIRE_THAT(p.dc_gain(), IsApprox(dc, 1e-10, CompareType::kNormRelative));
  CHECK((p.frequency_response(0.0).real() - dc).norm() <= 1e-10 * dc.norm());
}

TEST_CASE("poles, is_stable and check_consistent", "[core][state_space]") {
  std::mt19937_64 rng(41);
  StateSpace s = loopid::testing::random_plant(loopid::testing::siso_unstable(4), rng);
  const Eigen::VectorXcd ref = Eigen::EigenSolver<Eigen::MatrixXd>(s.A).eigenvalues();
  // Same eigen-solver on the same matrix: identical to round-off.
  CHECK(loopid::testing::spectrum_distance(s.poles(), ref) < 1e-12);
  CHECK_FALSE(s.is_stable());
  std::mt19937_64 rng2(42);
  const StateSpace st = loopid::testing::random_plant(loopid::testing::siso_stable(4), rng2);
  CHECK(st.is_stable());
  CHECK_NOTHROW(st.check_consistent());
  StateSpace bad = st;
  bad.B = Eigen::MatrixXd::Zero(3, 1);
  CHECK_THROWS_AS(bad.check_consistent(), std::invalid_argument);
  bad = st;
  bad.D = Eigen::MatrixXd::Zero(2, 1);
  CHECK_THROWS_AS(bad.check_consistent(), std::invalid_argument);
}
