// Tests of core/simulate and core/controller: free run, predictor, closed
// loop and initial-state estimation against analytic responses and against
// the closed-loop generator of tests/support.

#include <catch2/catch.hpp>

#include <cmath>
#include <random>

#include "core/okid/arx.hpp"
#include "core/model/controller.hpp"
#include "core/model/simulate.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::StateSpace;

namespace {

StateSpace first_order(double a, double b, double c, double d) {
  StateSpace s;
  s.A = Eigen::MatrixXd::Constant(1, 1, a);
  s.B = Eigen::MatrixXd::Constant(1, 1, b);
  s.C = Eigen::MatrixXd::Constant(1, 1, c);
  s.D = Eigen::MatrixXd::Constant(1, 1, d);
  return s;
}

lt::ExperimentOptions exact_from(const Eigen::VectorXd& x0, Eigen::Index samples) {
  lt::ExperimentOptions o;
  o.noise_free = true;
  o.burn_in = 0;
  o.samples = samples;
  o.x0 = x0;
  return o;
}

}  // namespace

TEST_CASE("free run reproduces the analytic step and free responses of a first-order system", "[core][simulate]") {
  // x+ = a x + b u, y = c x + d u. Step from rest: y_k = d + c b (1 − a^k)/(1 − a);
  // free response from x0: y_k = c a^k x0. Closed forms evaluated in double
  // precision agree with the recursion to ~1e-15 relative; 1e-12 allows for
  // the accumulation over 100 steps.
  const double a = 0.9, b = 0.5, c = 2.0, d = 0.3;
  const StateSpace s = first_order(a, b, c, d);
  const int N = 100;
  Eigen::MatrixXd step = Eigen::MatrixXd::Ones(1, N), expected(1, N), free_expected(1, N);
  for (int k = 0; k < N; ++k) {
    expected(0, k) = d + c * b * (1.0 - std::pow(a, k)) / (1.0 - a);
    free_expected(0, k) = c * std::pow(a, k) * 1.7;
  }
  REQUIRE_THAT(loopid::simulate(s, step), lt::IsApprox(expected, 1e-12));
  const auto sr = loopid::step_response(s, N);
  REQUIRE(sr.size() == 1);
  REQUIRE_THAT(sr[0], lt::IsApprox(expected, 1e-12));
  REQUIRE_THAT(loopid::simulate(s, Eigen::MatrixXd::Zero(1, N), Eigen::VectorXd::Constant(1, 1.7)),
               lt::IsApprox(free_expected, 1e-12));
}

TEST_CASE("free run of a MIMO model equals the convolution with its Markov parameters", "[core][simulate]") {
  // y(k) = Σ_{j=0..k} Y_j u(k−j) from rest, Y_j by powers of A in tests/support.
  // Both sum the same O(1) terms (|eig| ≤ 0.95); 1e-10 norm-relative.
  std::mt19937_64 rng(7);
  auto po = lt::mimo_2x2(5);
  po.feedthrough = true;
  const StateSpace p = lt::random_plant(po, rng);
  const int N = 200;
  const Eigen::MatrixXd u = lt::gaussian(2, N, rng);
  const auto Y = lt::markov_sequence(p.A, p.B, p.C, p.D, N);
  Eigen::MatrixXd expected = Eigen::MatrixXd::Zero(2, N);
  for (int k = 0; k < N; ++k)
    for (int j = 0; j <= k; ++j) expected.col(k) += Y[j] * u.col(k - j);
  REQUIRE_THAT(loopid::simulate(p, u), lt::IsApprox(expected, 1e-10, lt::CompareType::kNormRelative));
  // step_response: input j alone, ones from k = 0.
  const auto sr = loopid::step_response(p, 50);
  REQUIRE(sr.size() == 2);
  for (int j = 0; j < 2; ++j) {
    Eigen::MatrixXd e = Eigen::MatrixXd::Zero(2, 50);
    // Running sum of column j of Y_k (element by element: GCC 12 -O3 flags a
    // false stringop-overread on the vectorised column copy).
    double acc[2] = {0.0, 0.0};
    for (int k = 0; k < 50; ++k)
      for (int i = 0; i < 2; ++i) {
        acc[i] += Y[k](i, j);
        e(i, k) = acc[i];
      }
    INFO("input " << j);
    CHECK_THAT(sr[j], lt::IsApprox(e, 1e-10, lt::CompareType::kNormRelative));
  }
}

TEST_CASE("initial-state least squares recovers a known x0 on noise-free data", "[core][simulate]") {
  // Noise-free outputs are exactly affine in x0 and (A, C) is observable: the
  // least-squares x0 is exact up to round-off times the conditioning of the
  // observability regressor (lightly damped poles): 1e-8 relative.
  std::mt19937_64 rng(17);
  for (bool mimo : {false, true}) {
    StateSpace p = lt::random_plant(mimo ? lt::mimo_2x2(4) : lt::siso_stable(4), rng);
    // A stabilising predictor gain (a Kalman gain), so the predictor's free
    // responses decay and x0 is identifiable from them.
    const int q = p.num_outputs();
    REQUIRE(loopid::kalman_gain(p.A, p.C, Eigen::MatrixXd::Identity(4, 4), Eigen::MatrixXd::Identity(q, q),
                                Eigen::MatrixXd::Zero(4, q), &p.K));
    const Eigen::VectorXd x0 = lt::gaussian(4, 1, rng, 2.0);
    const Eigen::MatrixXd u = lt::gaussian(p.num_inputs(), 300, rng);
    const Eigen::MatrixXd y = loopid::simulate(p, u, x0);
    INFO((mimo ? "2x2" : "SISO"));
    CHECK_THAT(loopid::estimate_initial_state(p, u, y), lt::IsApprox(x0, 1e-8, lt::CompareType::kNormRelative));
    // The predictor of noise-free data started at the true state tracks it
    // exactly, so its least-squares x0 is the true x0 too.
    CHECK_THAT(loopid::estimate_initial_state_predictor(p, u, y),
               lt::IsApprox(x0, 1e-8, lt::CompareType::kNormRelative));
    CHECK_THAT(loopid::predict(p, u, y, x0), lt::IsApprox(y, 1e-10, lt::CompareType::kNormRelative));
  }
}

TEST_CASE("the one-step predictor with the true K returns the innovations", "[core][simulate]") {
  // Innovations-form data: x+ = A x + B u + K e, y = C x + e. The predictor
  // x̂+ = A x̂ + B u + K (y − C x̂) started at the true state has x̂ = x for
  // all k, so y − ŷ = e exactly (round-off, 1e-9 relative to ‖e‖).
  lt::ExperimentOptions o;
  o.samples = 1000;
  o.noise = lt::NoiseForm::kInnovations;
  for (bool unstable : {false, true}) {
    const lt::Experiment ex = lt::make_experiment(unstable ? lt::siso_unstable(4) : lt::mimo_2x2(4), o, 23);
    const auto& P = ex.truth.plant;
    const Eigen::MatrixXd yhat = loopid::predict(P, ex.data.u, ex.data.y, ex.truth.x.col(0));
    const Eigen::MatrixXd e = ex.data.y - yhat;
    INFO((unstable ? "SISO unstable" : "2x2 stable"));
    CHECK_THAT(e, lt::IsApprox(ex.truth.e, 1e-9, lt::CompareType::kNormRelative));
  }
}

TEST_CASE("closed-loop simulation with observer_state_feedback equals the generator's loop", "[core][simulate]") {
  // Noise-free experiment from a known plant state x0 with the controller
  // estimate at zero: simulate_closed_loop with the same controller and x0
  // performs the same arithmetic (up to association), so u and y agree to
  // 1e-10 relative; the unstable plants check that nothing assumes stability.
  std::mt19937_64 rng(29);
  const std::vector<lt::PlantOptions> plants = {lt::siso_stable(4), lt::siso_unstable(4), lt::mimo_2x2(4),
                                                lt::mimo_2x2(4, lt::PlantKind::kUnstablePair)};
  int i = 0;
  for (const auto& po : plants) {
    const StateSpace p = lt::random_plant(po, rng);
    const Eigen::VectorXd x0 = lt::gaussian(4, 1, rng);
    const lt::Experiment ex = lt::run_closed_loop(p, exact_from(x0, 400), 30 + i++);
    const auto& P = ex.truth.plant;
    const loopid::Controller ctrl = loopid::observer_state_feedback(P, P.F, ex.truth.L);
    CHECK(ctrl.order() == 4);
    const loopid::ClosedLoopSignals s = loopid::simulate_closed_loop(P, ctrl, ex.data.r, x0);
    INFO("plant " << i);
    CHECK_FALSE(s.diverged);
    CHECK_THAT(s.y, lt::IsApprox(ex.data.y, 1e-10, lt::CompareType::kNormRelative));
    CHECK_THAT(s.u, lt::IsApprox(ex.data.u, 1e-10, lt::CompareType::kNormRelative));
    // [x0; xc0] of the loop by least squares, from y alone and from y and u:
    // the plant part is x0, the controller part zero (1e-8 of ‖x0‖).
    for (double weight : {0.0, 1.0}) {
      const Eigen::VectorXd z = loopid::estimate_initial_state_closed_loop(P, ctrl, ex.data.r, ex.data.y, ex.data.u, weight);
      INFO("input weight " << weight);
      REQUIRE(z.size() == 8);
      CHECK_THAT(z.head(4), lt::IsApprox(x0, 1e-8, lt::CompareType::kNormRelative));
      CHECK(z.tail(4).norm() < 1e-8 * x0.norm());
    }
  }
}

TEST_CASE("closed-loop step response equals the generator driven by a unit step", "[core][simulate]") {
  std::mt19937_64 rng(37);
  const StateSpace p = lt::random_plant(lt::mimo_2x2(4, lt::PlantKind::kUnstableReal), rng);
  const int steps = 150;
  lt::ExperimentOptions o = exact_from(Eigen::VectorXd(), steps);
  const lt::Experiment probe = lt::run_closed_loop(p, o, 38);
  const loopid::Controller ctrl = loopid::observer_state_feedback(probe.truth.plant, probe.truth.plant.F, probe.truth.L);
  const auto sr = loopid::closed_loop_step_response(probe.truth.plant, ctrl, steps);
  REQUIRE(sr.size() == 2);
  for (int j = 0; j < 2; ++j) {
    o.reference = Eigen::MatrixXd::Zero(2, steps);
    o.reference.row(j).setOnes();
    const lt::Experiment ex = lt::run_closed_loop(p, o, 39);
    INFO("reference " << j);
    // Same recursion, 1e-10 relative (the closed loop is stable, responses O(1)).
    CHECK_THAT(sr[j], lt::IsApprox(ex.data.y, 1e-10, lt::CompareType::kNormRelative));
  }
}

TEST_CASE("the OCID feedback regression as a controller reproduces the loop on exact data", "[core][simulate][controller]") {
  // On noise-free data from rest the controller is exactly
  // u(k) = r(k) + Σ d_i u(k−i) + c_i y(k−i) with p = n (deadbeat estimate of
  // x̂ = x), and zero initial history is consistent with the rest state, so the
  // closed loop of the true plant with arx_controller(d, c) is the experiment.
  std::mt19937_64 rng(41);
  const StateSpace p = lt::random_plant(lt::siso_unstable(4), rng);
  const lt::Experiment ex = lt::run_closed_loop(p, exact_from(Eigen::VectorXd(), 600), 42);
  loopid::ArxOptions ao;
  ao.markov_order = 4;
  ao.feedback_regression = true;
  const auto arx = loopid::fit_arx(ex.data, ao);
  REQUIRE(arx.status == loopid::Status::kSuccess);
  const loopid::Controller ctrl = loopid::arx_controller(arx.d, arx.c);
  CHECK(ctrl.form == loopid::Controller::Form::kArx);
  CHECK(ctrl.order() == 4 * 2);
  const auto s = loopid::simulate_closed_loop(ex.truth.plant, ctrl, ex.data.r);
  CHECK_FALSE(s.diverged);
  // LS coefficients exact to ~1e-12; the loop is stable: 1e-8 relative.
  CHECK_THAT(s.u, lt::IsApprox(ex.data.u, 1e-8, lt::CompareType::kNormRelative));
  CHECK_THAT(s.y, lt::IsApprox(ex.data.y, 1e-8, lt::CompareType::kNormRelative));
}

TEST_CASE("a diverging closed loop is flagged", "[core][simulate]") {
  // u = r (no feedback) on a plant with a pole at 1.02..1.1: after 2000 samples
  // the state is ~1.02^2000 ≈ 1e17 > 1e12.
  std::mt19937_64 rng(43);
  const StateSpace p = lt::random_plant(lt::siso_unstable(3), rng);
  Eigen::MatrixXd D(1, 2);
  D << 1.0, 0.0;
  const loopid::Controller pass = loopid::state_space_controller(Eigen::MatrixXd::Zero(0, 0), Eigen::MatrixXd::Zero(0, 2),
                                                                 Eigen::MatrixXd::Zero(1, 0), D, {0, 1}, 1, 1);
  const Eigen::MatrixXd r = lt::gaussian(1, 2000, rng);
  const auto s = loopid::simulate_closed_loop(p, pass, r);
  CHECK(s.diverged);
}

namespace {

// The x0 least squares over every sample, as a reference: the regressor from
// free_responses (N samples), columns scaled to unit norm, rank-revealing QR.
Eigen::VectorXd full_least_squares_x0(const std::vector<Eigen::MatrixXd>& free, const Eigen::MatrixXd& target,
                                      const Eigen::MatrixXd& base) {
  const Eigen::Index n = static_cast<Eigen::Index>(free.size());
  Eigen::MatrixXd Phi(target.size(), n);
  for (Eigen::Index j = 0; j < n; ++j) Phi.col(j) = free[static_cast<std::size_t>(j)].reshaped();
  const Eigen::VectorXd s = Phi.colwise().norm().transpose();
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(Phi * s.cwiseInverse().asDiagonal());
  qr.setThreshold(1e-10);
  return s.cwiseInverse().asDiagonal() * qr.solve(Eigen::VectorXd((target - base).reshaped()));
}

}  // namespace

TEST_CASE("x0 least squares over the decayed prefix equals the full least squares on noisy data", "[core][simulate]") {
  // Noisy outputs: the least-squares x0 is not the true state, so this checks
  // the estimate itself. The free responses C A^k (and C (A − KC)^k) of the
  // stable plant fall below 1e-13 of their peak long before N = 20000, so the
  // fit uses a short prefix; the omitted rows are below 1e-13 relative, and
  // both solutions agree to 1e-9 relative (QR round-off times the
  // conditioning of the lightly damped observability regressor).
  std::mt19937_64 rng(71);
  for (bool mimo : {false, true}) {
    StateSpace p = lt::random_plant(mimo ? lt::mimo_2x2(4) : lt::siso_stable(4), rng);
    const int q = p.num_outputs(), m = p.num_inputs();
    REQUIRE(loopid::kalman_gain(p.A, p.C, Eigen::MatrixXd::Identity(4, 4), Eigen::MatrixXd::Identity(q, q),
                                Eigen::MatrixXd::Zero(4, q), &p.K));
    const Eigen::Index N = 20000;
    const Eigen::VectorXd x0 = lt::gaussian(4, 1, rng, 2.0);
    const Eigen::MatrixXd u = lt::gaussian(m, N, rng);
    const Eigen::MatrixXd y = loopid::simulate(p, u, x0) + lt::gaussian(q, N, rng, 0.3);
    INFO((mimo ? "2x2" : "SISO"));
    const Eigen::Index K = loopid::initial_state_samples(p.A, p.C, N);
    CHECK(K < N / 4);
    CHECK(K >= 4);
    const Eigen::VectorXd ref = full_least_squares_x0(loopid::free_responses(p.A, p.C, N), y, loopid::simulate(p, u));
    const Eigen::VectorXd x = loopid::estimate_initial_state(p, u, y);
    CHECK_THAT(x, lt::IsApprox(ref, 1e-9, lt::CompareType::kNormRelative));
    // The noise moves the estimate away from the true x0 (this is not the exact case).
    CHECK((x - x0).norm() > 1e-6 * x0.norm());

    const Eigen::MatrixXd Acl = p.A - p.K * p.C;
    CHECK(loopid::initial_state_samples(Acl, p.C, N) < N / 4);
    const Eigen::VectorXd ref_p =
        full_least_squares_x0(loopid::free_responses(Acl, p.C, N), y, loopid::predict(p, u, y));
    CHECK_THAT(loopid::estimate_initial_state_predictor(p, u, y),
               lt::IsApprox(ref_p, 1e-9, lt::CompareType::kNormRelative));
  }
}

TEST_CASE("x0 least squares of an unstable or marginal model uses every sample", "[core][simulate]") {
  // Free responses that do not decay carry information to the end of the
  // record: the prefix is the whole record, and on noise-free data the
  // estimate is exact (1e-8 relative; 150 samples keep 1.05^k moderate).
  std::mt19937_64 rng(73);
  const StateSpace p = lt::random_plant(lt::siso_unstable(3), rng);
  REQUIRE(lt::spectral_radius(p.A) > 1.0);
  const Eigen::Index N = 150;
  CHECK(loopid::initial_state_samples(p.A, p.C, N) == N);
  const Eigen::VectorXd x0 = lt::gaussian(3, 1, rng);
  const Eigen::MatrixXd u = lt::gaussian(1, N, rng);
  const Eigen::MatrixXd y = loopid::simulate(p, u, x0);
  CHECK_THAT(loopid::estimate_initial_state(p, u, y), lt::IsApprox(x0, 1e-8, lt::CompareType::kNormRelative));
  // An integrator (eigenvalue 1): marginal, every sample too.
  const StateSpace integ = first_order(1.0, 1.0, 1.0, 0.0);
  CHECK(loopid::initial_state_samples(integ.A, integ.C, 500) == 500);
}

TEST_CASE("closed-loop x0 over the decayed prefix equals the full least squares on noisy data", "[core][simulate]") {
  // The loop of the plant with its observer-based controller is stable, so
  // the free responses of [x0; xc0] decay; the fit over the simulated prefix
  // must equal the least squares over all N samples (full-length free
  // responses of the loop, same scaling) to 1e-9 relative.
  std::mt19937_64 rng(79);
  const StateSpace p0 = lt::random_plant(lt::mimo_2x2(4, lt::PlantKind::kUnstablePair), rng);
  lt::ExperimentOptions o;
  o.samples = 12000;
  const lt::Experiment ex = lt::run_closed_loop(p0, o, 80);
  const auto& P = ex.truth.plant;
  const loopid::Controller ctrl = loopid::observer_state_feedback(P, P.F, ex.truth.L);
  const Eigen::Index N = ex.data.samples(), n = 4, nc = ctrl.order();
  const int q = 2, m = 2;
  for (double weight : {0.0, 1.0}) {
    INFO("input weight " << weight);
    const Eigen::VectorXd z =
        loopid::estimate_initial_state_closed_loop(P, ctrl, ex.data.r, ex.data.y, ex.data.u, weight);
    // Reference: the same scaled least squares with every sample.
    const bool use_u = weight > 0;
    Eigen::VectorXd sy(q), su(m);
    for (int i = 0; i < q; ++i)
      sy(i) = 1.0 / std::sqrt((ex.data.y.row(i).array() - ex.data.y.row(i).mean()).square().mean());
    for (int i = 0; i < m; ++i)
      su(i) = use_u ? weight / std::sqrt((ex.data.u.row(i).array() - ex.data.u.row(i).mean()).square().mean()) : 1.0;
    auto stack = [&](const Eigen::MatrixXd& ys, const Eigen::MatrixXd& us) {
      Eigen::MatrixXd s(use_u ? q + m : q, N);
      s.topRows(q) = sy.asDiagonal() * ys;
      if (use_u) s.bottomRows(m) = su.asDiagonal() * us;
      return s;
    };
    std::vector<Eigen::MatrixXd> free;
    const Eigen::MatrixXd zero_r = Eigen::MatrixXd::Zero(m, N);
    for (Eigen::Index j = 0; j < n + nc; ++j) {
      const Eigen::VectorXd e = Eigen::VectorXd::Unit(n + nc, j);
      const auto s = loopid::simulate_closed_loop(P, ctrl, zero_r, e.head(n), e.tail(nc));
      free.push_back(stack(s.y, s.u));
    }
    const auto b = loopid::simulate_closed_loop(P, ctrl, ex.data.r);
    const Eigen::VectorXd ref = full_least_squares_x0(free, stack(ex.data.y, ex.data.u), stack(b.y, b.u));
    REQUIRE(z.size() == n + nc);
    CHECK_THAT(z, lt::IsApprox(ref, 1e-9, lt::CompareType::kNormRelative));
  }
}
