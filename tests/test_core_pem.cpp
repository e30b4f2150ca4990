// Prediction-error refinement (core/okid/pem.hpp): from a perturbed start it must
// return to the model that generated noise-free data, and it must never
// raise the cost it minimises.

#include <catch2/catch.hpp>

#include <cmath>
#include <complex>
#include <random>

#include "core/okid/pem.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::Status;

namespace {

loopid::StateSpace perturbed(const loopid::StateSpace& P, double size, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  auto jitter = [&](Eigen::MatrixXd M) {
    for (Eigen::Index i = 0; i < M.size(); ++i) M.data()[i] += size * g(rng);
    return M;
  };
  loopid::StateSpace S = P;
  S.A = jitter(P.A);
  S.B = jitter(P.B);
  S.C = jitter(P.C);
  S.K = jitter(P.K);
  return S;
}

/// Innovations-form noise of the given sizes on a record of `samples`.
lt::ExperimentOptions innovations(Eigen::Index samples, double process, double measurement) {
  lt::ExperimentOptions o;
  o.samples = samples;
  o.noise = lt::NoiseForm::kInnovations;
  o.process_noise = process;
  o.measurement_noise = measurement;
  return o;
}

}  // namespace

TEST_CASE("prediction-error refinement returns to the true model on noise-free closed-loop data", "[core][pem]") {
  // Without noise the truth predicts every sample exactly (for any K), so
  // the refinement from A, B, C 1e-2 off must drive the cost to round-off
  // and bring the system Markov parameters and poles back (1e-6 relative:
  // the iterations run until the cost stops falling, well past that).
  for (const auto& plant : {lt::siso_stable(4), lt::siso_unstable(4), lt::mimo_2x2(4)}) {
    lt::ExperimentOptions o;
    o.samples = 3000;
    o.noise_free = true;
    const lt::Experiment ex = lt::make_experiment(plant, o, 77);
    const auto& P = ex.truth.plant;
    loopid::StateSpace S = perturbed(P, 1e-2, 5);
    S.K = P.K;
    loopid::PemOptions po;
    po.max_iterations = 60;
    po.relative_tolerance = 0.0;
    const loopid::PemResult r = loopid::refine_prediction_error(ex.data, &S, po);
    INFO(r.message);
    REQUIRE(r.status == Status::kSuccess);
    CHECK(r.applied);
    CHECK(r.cost_after < 1e-12 * r.cost_before);
    const int count = 12;
    CHECK(lt::markov_relative_error(lt::markov_sequence(S.A, S.B, S.C, S.D, count),
                                    lt::markov_sequence(P.A, P.B, P.C, P.D, count), 0, count) < 1e-6);
    CHECK(lt::spectrum_distance(S.poles(), P.poles()) < 1e-6);
  }
}

TEST_CASE("prediction-error refinement on noisy closed-loop data reaches the truth's cost", "[core][pem]") {
  // Innovations-form data: the truth's one-step error is the innovation
  // itself, and the truth is one of the candidates, so a refinement started
  // near it must end at a cost no higher than the truth's on the same data
  // (1e-3 relative slack for the x̂(0) the refinement estimates and the
  // truth's cost below does not), and its Kalman Markov parameters
  // C A^{k-1} K within the statistical error 10/√N of the truth's.
  for (const auto& plant : {lt::siso_stable(4), lt::siso_unstable(4)}) {
    lt::ExperimentOptions o;
    o.samples = 8000;
    o.noise = lt::NoiseForm::kInnovations;
    o.process_noise = 0.06;
    o.measurement_noise = 0.004;
    const lt::Experiment ex = lt::make_experiment(plant, o, 79);
    const auto& P = ex.truth.plant;
    loopid::StateSpace S = perturbed(P, 2e-2, 6);
    const Eigen::VectorXd w = Eigen::VectorXd::Ones(1), x0 = Eigen::VectorXd::Zero(P.order());
    const double truth_cost = loopid::prediction_cost(P, x0, ex.data, w);
    const double start_cost = loopid::prediction_cost(S, x0, ex.data, w);
    loopid::PemOptions po;
    po.max_samples = o.samples;
    const loopid::PemResult r = loopid::refine_prediction_error(ex.data, &S, po);
    INFO(r.message << "; costs: start " << start_cost << ", truth " << truth_cost);
    REQUIRE(r.status == Status::kSuccess);
    REQUIRE(start_cost > 1.01 * truth_cost);  // the start is measurably off
    const double refined_cost = loopid::prediction_cost(S, x0, ex.data, w);
    CHECK(refined_cost <= truth_cost * (1.0 + 1e-3));
    const int count = 12;
    const Eigen::MatrixXd Z = Eigen::MatrixXd::Zero(1, 1);
    CHECK(lt::markov_relative_error(lt::markov_sequence(S.A, S.K, S.C, Z, count),
                                    lt::markov_sequence(P.A, P.K, P.C, Z, count), 1, count) < 10.0 / std::sqrt(8000.0));
  }
}

TEST_CASE("prediction-error refinement keeps the start when it cannot improve it, and refuses bad starts",
          "[core][pem]") {
  lt::ExperimentOptions o;
  o.samples = 2000;
  const lt::Experiment ex = lt::make_experiment(lt::siso_unstable(4), o, 78);
  const auto& P = ex.truth.plant;
  SECTION("no Kalman gain: an error") {
    loopid::StateSpace S = P;
    S.K.resize(0, 0);
    CHECK_THROWS(loopid::refine_prediction_error(ex.data, &S, loopid::PemOptions()));
  }
  SECTION("A and A - K C unstable: starts from a stabilising Kalman gain and reaches the truth's cost") {
    loopid::StateSpace S = P;
    S.K.setZero();
    const loopid::PemResult r = loopid::refine_prediction_error(ex.data, &S, loopid::PemOptions());
    INFO(r.message);
    CHECK(r.status == Status::kSuccess);
    CHECK(r.applied);
    CHECK(r.message.find("stabilising Kalman gain") != std::string::npos);
    const Eigen::VectorXd w = Eigen::VectorXd::Ones(1), x0 = Eigen::VectorXd::Zero(S.order());
    const double refined = loopid::prediction_cost(S, x0, ex.data, w), truth = loopid::prediction_cost(P, x0, ex.data, w);
    // The refined predictor is stable and fits about as well as the truth:
    // within 2 % (about the parameter count over the sample count, 33/2000,
    // which a fit to these samples can gain or the start can leave unmet).
    CHECK(std::isfinite(refined));
    CHECK(refined <= 1.02 * truth);
  }
  SECTION("A and A - K C unstable and (A, C) undetectable: kUnstable, model untouched") {
    loopid::StateSpace S = P;
    S.K.setZero();
    S.C.setZero();
    const loopid::PemResult r = loopid::refine_prediction_error(ex.data, &S, loopid::PemOptions());
    CHECK(r.status == Status::kUnstable);
    CHECK_FALSE(r.applied);
    CHECK(S.A == P.A);
    CHECK(S.K.isZero());
  }
  SECTION("more parameters than max_parameters: not run, with the reason") {
    loopid::StateSpace S = P;
    loopid::PemOptions po;
    po.max_parameters = 10;
    const loopid::PemResult r = loopid::refine_prediction_error(ex.data, &S, po);
    CHECK(r.status == Status::kNotRun);
    CHECK_FALSE(r.applied);
    CHECK(r.message.find("max_parameters") != std::string::npos);
    CHECK(S.A == P.A);
  }
  SECTION("cancelled: the token's exception") {
    loopid::StateSpace S = P;
    loopid::CancelToken token;
    token.cancel();
    CHECK_THROWS_AS(loopid::refine_prediction_error(ex.data, &S, loopid::PemOptions(), &token), loopid::Cancelled);
  }
  SECTION("zero iterations: cost reported, model kept") {
    loopid::StateSpace S = P;
    loopid::PemOptions po;
    po.max_iterations = 0;
    const loopid::PemResult r = loopid::refine_prediction_error(ex.data, &S, po);
    CHECK(r.status == Status::kSuccess);
    CHECK_FALSE(r.applied);
    CHECK(r.cost_after == r.cost_before);
    CHECK(S.A == P.A);
  }
}

TEST_CASE("prediction cost over blocks matches the sample-by-sample innovations recursion", "[core][pem]") {
  // cost_pass runs the predictor form x̂⁺ = (A − K C) x̂ + (B − K D) u + K y
  // over blocks; the definition is e = y − C x̂ − D u, x̂⁺ = A x̂ + B u + K e.
  // Same number up to rounding (1e-12 relative: ~10⁴ samples of sums of
  // O(1) terms), on a record that is not a whole number of blocks.
  lt::ExperimentOptions o;
  o.samples = 9001;
  o.noise = lt::NoiseForm::kInnovations;
  const lt::Experiment ex = lt::make_experiment(lt::mimo_2x2(4), o, 81);
  loopid::StateSpace S = ex.truth.plant;
  S.D.setConstant(0.01);
  const Eigen::VectorXd w = (Eigen::VectorXd(2) << 1.0, 0.5).finished();
  const Eigen::VectorXd x0 = Eigen::VectorXd::LinSpaced(S.order(), -1.0, 1.0);
  Eigen::VectorXd x = x0;
  double sum = 0.0;
  for (Eigen::Index k = 0; k < ex.data.samples(); ++k) {
    const Eigen::VectorXd e = ex.data.y.col(k) - S.C * x - S.D * ex.data.u.col(k);
    sum += e.cwiseProduct(w).squaredNorm();
    x = S.A * x + S.B * ex.data.u.col(k) + S.K * e;
  }
  const double expected = sum / static_cast<double>(ex.data.samples() * 2);
  const double cost = loopid::prediction_cost(S, x0, ex.data, w);
  CHECK(std::abs(cost - expected) <= 1e-12 * expected);
}

TEST_CASE("prediction-error refinement gives the same model on one thread and on two", "[core][pem]") {
  // A 2x2 record longer than the refinement's window: the whole-record
  // judgement and the background JᵀJ sums run on a second thread with
  // threads = 0; the sums are taken over the same chunks in the same order,
  // so the result must be identical, not just close.
  const lt::Experiment ex = lt::make_experiment(lt::mimo_2x2(4), innovations(30000, 0.05, 0.01), 82);
  const loopid::StateSpace start = perturbed(ex.truth.plant, 1e-2, 9);
  loopid::StateSpace one = start, two = start;
  loopid::PemOptions po;
  po.threads = 1;
  const loopid::PemResult r1 = loopid::refine_prediction_error(ex.data, &one, po);
  po.threads = 0;
  const loopid::PemResult r2 = loopid::refine_prediction_error(ex.data, &two, po);
  INFO(r1.message << " | " << r2.message);
  REQUIRE(r1.status == Status::kSuccess);
  CHECK(r1.samples < ex.data.samples());
  CHECK(r1.applied);
  CHECK(r1.message == r2.message);
  CHECK(r1.cost_after == r2.cost_after);
  CHECK(one.A == two.A);
  CHECK(one.B == two.B);
  CHECK(one.C == two.C);
  CHECK(one.K == two.K);
  CHECK(one.D == two.D);
}

TEST_CASE("prediction cost gradient by the adjoint recursion matches central differences", "[core][pem]") {
  // Every entry of ∂cost/∂(A, B, C, D, K) against (c(θ + h) − c(θ − h)) / 2h
  // with h = 1e-6: the difference quotient's error is O(h²) ≈ 1e-12 plus
  // rounding of the cost (1e-16 / h ≈ 1e-10 relative), so 1e-6 of the
  // largest gradient entry leaves room and still fails on a wrong sign,
  // transpose or missing term. 2x2 models with D ≠ 0, on a record with a
  // removed operating point (the on-the-fly mean path) and unequal weights;
  // order 4 runs the fixed-order kernels, order 9 the general ones.
  const int order = GENERATE(4, 9);
  INFO("order " << order);
  const lt::Experiment ex = lt::make_experiment(lt::mimo_2x2(order), innovations(5000, 0.05, 0.02), 83);
  loopid::StateSpace S = perturbed(ex.truth.plant, 3e-3, 11);
  S.D = (Eigen::MatrixXd(2, 2) << 0.02, -0.01, 0.015, 0.03).finished();
  loopid::Dataset physical = ex.data;
  loopid::DetrendInfo op;
  op.u_mean = (Eigen::VectorXd(2) << 0.3, -0.2).finished();
  op.y_mean = (Eigen::VectorXd(2) << 1.5, 0.7).finished();
  physical.u.colwise() += op.u_mean;
  physical.y.colwise() += op.y_mean;
  const Eigen::VectorXd w = (Eigen::VectorXd(2) << 1.0, 0.6).finished();
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(S.order());
  loopid::PredictionGradient g;
  const double cost = loopid::prediction_cost_gradient(S, physical, w, &g, &op);
  REQUIRE(std::isfinite(cost));
  CHECK(std::abs(cost - loopid::prediction_cost(S, zero, ex.data, w)) <= 1e-12 * cost);
  auto check_block = [&](Eigen::MatrixXd loopid::StateSpace::*field, const Eigen::MatrixXd& analytic, const char* name) {
    REQUIRE(analytic.rows() == (S.*field).rows());
    REQUIRE(analytic.cols() == (S.*field).cols());
    double scale = 0.0, worst = 0.0;
    for (Eigen::Index i = 0; i < analytic.size(); ++i) {
      const double h = 1e-6;
      loopid::StateSpace plus = S, minus = S;
      (plus.*field).data()[i] += h;
      (minus.*field).data()[i] -= h;
      const double fd = (loopid::prediction_cost(plus, zero, ex.data, w) - loopid::prediction_cost(minus, zero, ex.data, w)) / (2 * h);
      worst = std::max(worst, std::abs(fd - analytic.data()[i]));
      scale = std::max(scale, std::abs(fd));
    }
    INFO(name << ": largest entry " << scale << ", largest difference " << worst);
    CHECK(scale > 0.0);
    CHECK(worst <= 1e-6 * scale);
  };
  check_block(&loopid::StateSpace::A, g.A, "A");
  check_block(&loopid::StateSpace::B, g.B, "B");
  check_block(&loopid::StateSpace::C, g.C, "C");
  check_block(&loopid::StateSpace::D, g.D, "D");
  check_block(&loopid::StateSpace::K, g.K, "K");
}

TEST_CASE("prediction-error refinement on a long record takes whole-record Gauss-Newton steps", "[core][pem]") {
  // Iterations on a 4000-sample window of a 60000-sample noisy 2x2 record
  // leave the window's statistical error; the whole-record steps must lower
  // the whole-record cost below the window result's, and move the model
  // towards the truth: its frequency response error over the record's
  // band must shrink (seeded data; both runs see the same window result).
  const lt::Experiment ex = lt::make_experiment(lt::mimo_2x2(4), innovations(60000, 0.1, 0.05), 84);
  const loopid::StateSpace start = perturbed(ex.truth.plant, 2e-2, 12);
  loopid::PemOptions po;
  po.max_samples = 4000;
  po.whole_record_steps = 0;
  loopid::StateSpace window = start, whole = start;
  const loopid::PemResult r0 = loopid::refine_prediction_error(ex.data, &window, po);
  po.whole_record_steps = 2;
  const loopid::PemResult r2 = loopid::refine_prediction_error(ex.data, &whole, po);
  INFO(r0.message << " | " << r2.message);
  REQUIRE(r0.applied);
  REQUIRE(r2.applied);
  CHECK(r2.message.find("Gauss-Newton step") != std::string::npos);
  const Eigen::VectorXd w = Eigen::VectorXd::Ones(2), zero = Eigen::VectorXd::Zero(start.order());
  const double c_window = loopid::prediction_cost(window, zero, ex.data, w);
  const double c_whole = loopid::prediction_cost(whole, zero, ex.data, w);
  CHECK(c_whole < c_window);
  // The plant's frequency response against the truth's on 64 frequencies.
  auto response_error = [&](const loopid::StateSpace& s) {
    double err = 0.0;
    for (int i = 1; i <= 64; ++i) {
      const std::complex<double> z = std::polar(1.0, M_PI * i / 65.0);
      auto G = [&](const loopid::StateSpace& p) {
        const Eigen::MatrixXcd I = Eigen::MatrixXcd::Identity(p.order(), p.order());
        return Eigen::MatrixXcd(p.C.cast<std::complex<double>>() * (z * I - p.A.cast<std::complex<double>>()).inverse() *
                                    p.B.cast<std::complex<double>>() +
                                p.D.cast<std::complex<double>>());
      };
      err += (G(s) - G(ex.truth.plant)).squaredNorm();
    }
    return std::sqrt(err / 64.0);
  };
  const double e_window = response_error(window), e_whole = response_error(whole);
  INFO("frequency response error: window " << e_window << ", with whole-record steps " << e_whole);
  CHECK(e_whole < e_window);
}
