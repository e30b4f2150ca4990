// Prediction-error refinement (core/pem.hpp): from a perturbed start it must
// return to the model that generated noise-free data, and it must never
// raise the cost it minimises.

#include <catch2/catch.hpp>

#include <cmath>
#include <random>

#include "core/pem.hpp"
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
  lt::ExperimentOptions o;
  o.samples = 30000;
  o.noise = lt::NoiseForm::kInnovations;
  o.process_noise = 0.05;
  o.measurement_noise = 0.01;
  const lt::Experiment ex = lt::make_experiment(lt::mimo_2x2(4), o, 82);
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
