// Tests of core/arx (OKID/OCID least squares) and core/markov (recursions
// (20), (21), (25), (26)) on closed-loop data from tests/support.

#include <catch2/catch.hpp>

#include <cmath>
#include <string>
#include <vector>

#include "core/okid/arx.hpp"
#include "core/okid/markov.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::Status;

namespace {

struct ExactCase {
  const char* name;
  lt::PlantOptions plant;
  std::uint64_t seed;
};

std::vector<ExactCase> exact_cases() {
  lt::PlantOptions with_d = lt::siso_stable(3);
  with_d.feedthrough = true;
  return {
      {"SISO stable n=4", lt::siso_stable(4), 101},
      {"SISO unstable real pole n=4", lt::siso_unstable(4), 102},
      {"SISO stable n=3, D != 0", with_d, 103},
      {"2x2 stable n=4", lt::mimo_2x2(4), 104},
      {"2x2 unstable pair n=4", lt::mimo_2x2(4, lt::PlantKind::kUnstablePair), 105},
      {"2x2 unstable real n=6", lt::mimo_2x2(6, lt::PlantKind::kUnstableReal), 106},
  };
}

lt::ExperimentOptions exact_options() {
  lt::ExperimentOptions o;
  o.noise_free = true;
  o.samples = 800;
  o.burn_in = 0;  // x = x̂ = 0 at the start: the controller estimate is exact throughout
  return o;
}

}  // namespace

TEST_CASE("OKID/OCID on exact closed-loop data recover system and controller Markov parameters",
          "[core][arx][markov]") {
  // Noise-free data satisfy the ARX model exactly for any deadbeat observer
  // once p ≥ the observability index (n/q here); with p equal to it the
  // regressor has full rank and the solution is unique. The Markov parameters
  // are then exact up to round-off amplified by the regressor's condition
  // (lightly damped, partly unstable plants): 1e-8 relative to the peak of each
  // sequence is the budget of docs/math.md (~1e-12 seen) with four decades of margin.
  for (const auto& c : exact_cases()) {
    const lt::Experiment ex = lt::make_experiment(c.plant, exact_options(), c.seed);
    const auto& P = ex.truth.plant;
    const int n = P.order(), m = P.num_inputs(), q = P.num_outputs();
    const int p = (n + q - 1) / q;
    loopid::ArxOptions opt;
    opt.markov_order = p;
    opt.feedback_regression = true;
    const loopid::ArxResult arx = loopid::fit_arx(ex.data, opt);
    INFO(c.name << " (seed " << c.seed << "): " << arx.message);
    REQUIRE(arx.status == Status::kSuccess);
    CHECK(arx.markov_order == p);
    CHECK(arx.regressors == m + (opt.estimate_offset ? 1 : 0) + p * (m + q));
    // One more lag is factored to probe for rank loss right above a given p.
    CHECK(arx.rows == ex.data.samples() - p - (arx.rank_probe ? 1 : 0));
    CHECK(arx.has_feedback);
    // The fit is exact: the residual covariance, formed from the Gram matrix as
    // YᵀY − YᵀΦθ, is then round-off of the mean square output (eps·‖y‖²/N; 1e-12 allows for the cancellation).
    CHECK(arx.residual_covariance.norm() <= 1e-12 * ex.data.y.squaredNorm() / ex.data.samples());

    const int count = 3 * n;
    const loopid::MarkovParameters mp = loopid::recover_markov(arx, count);
    REQUIRE(mp.count() == count);
    const auto Y = lt::markov_sequence(P.A, P.B, P.C, P.D, count);
    const auto W = lt::markov_sequence(P.A, P.B, -P.F, Eigen::MatrixXd::Zero(m, m), count);
    const double ey = lt::markov_relative_error(mp.system, Y, 0, count);
    REQUIRE(mp.controller.size() == static_cast<size_t>(count + 1));
    const double ew = lt::markov_relative_error(mp.controller, W, 1, count);
    INFO("system Markov error " << ey << ", controller Markov error " << ew << "\n"
                                << lt::describe_markov(mp.system, Y, 0, 4));
    CHECK(ey < 1e-8);
    CHECK(ew < 1e-8);
    CHECK_THAT(mp.system[0], lt::IsApprox(P.D, 1e-8, lt::CompareType::kAbsolute));
  }
}

TEST_CASE("noise-free closed-loop regressor has rank m(p+1)+n once pq > n", "[core][arx][markov]") {
  // y(k−1..k−p) = O_p x(k−p) + T u(...): beyond the m(p+1) freely excited input
  // samples (and the constant column), the past outputs add only n directions.
  // The ARX is then not unique (the observer gain is arbitrary), the fit must
  // say so, and every solution still gives the exact system Markov parameters.
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), exact_options(), 111);
  loopid::ArxOptions opt;
  opt.markov_order = 8;
  const loopid::ArxResult arx = loopid::fit_arx(ex.data, opt);
  INFO(arx.message << " solver " << arx.solver << " rcond " << arx.rcond);
  REQUIRE(arx.status == Status::kSuccess);
  CHECK(arx.rank == 1 * (8 + 1) + 4 + (opt.estimate_offset ? 1 : 0));
  CHECK(arx.rank < arx.regressors);
  CHECK(arx.message.find("rank") != std::string::npos);
  const auto& P = ex.truth.plant;
  const auto mp = loopid::recover_markov(arx, 12);
  const auto Y = lt::markov_sequence(P.A, P.B, P.C, P.D, 12);
  // Pivoted QR on the exact, rank-deficient regressor: 1e-8 as for p = n.
  CHECK(lt::markov_relative_error(mp.system, Y, 0, 12) < 1e-8);
}

TEST_CASE("OKID with a fast Kalman predictor recovers Y_k and Z_k = C A^(k-1) K", "[core][arx][markov]") {
  // Innovations-form data with Q ≫ R: the Kalman predictor A − K C is fast
  // (|eig| < 0.86 asserted below) and p is chosen from it so that the
  // truncation error C Ā^p x is below 1e-5: the estimates are limited by noise.
  // The errors then fall as c/√N: measured on these plants at N = 6000, 24000
  // and 96000, c ≈ 2–3 for Y_k and W_k and c ≈ 3–6 for Z_k (β is estimated
  // from the noisy outputs themselves and the recursion (25) accumulates it).
  // At N = 8000 (1/√N = 0.011) we allow 6/√N ≈ 0.067 for Y, W and 10/√N ≈ 0.11
  // for Z: about twice the largest error seen.
  for (std::uint64_t seed : {201u, 202u, 203u}) {
    for (bool mimo : {false, true}) {
      lt::ExperimentOptions o;
      o.samples = 8000;
      o.noise = lt::NoiseForm::kInnovations;
      o.process_noise = 0.3;
      o.measurement_noise = 0.05;
      const lt::Experiment ex = lt::make_experiment(mimo ? lt::mimo_2x2(4) : lt::siso_stable(4), o, seed);
      const auto& P = ex.truth.plant;
      const int n = P.order(), m = P.num_inputs(), q = P.num_outputs();
      loopid::ArxOptions opt;
      // p from the true predictor radius ρ so that ρ^p ≤ 1e-5 (capped for N).
      opt.markov_order = std::min(80, std::max(10, static_cast<int>(std::ceil(std::log(1e-5) / std::log(ex.truth.predictor_radius)))));
      opt.feedback_regression = true;
      const loopid::ArxResult arx = loopid::fit_arx(ex.data, opt, nullptr, nullptr, /*estimate_feedthrough=*/false);
      INFO((mimo ? "2x2" : "SISO") << " seed " << seed << " predictor radius " << ex.truth.predictor_radius << " "
                                   << arx.message);
      REQUIRE(arx.status == Status::kSuccess);
      REQUIRE(ex.truth.predictor_radius < 0.86);  // 0.86^80 ≈ 6e-6
      const int count = 2 * n + 4;
      const auto mp = loopid::recover_markov(arx, count);
      const auto Y = lt::markov_sequence(P.A, P.B, P.C, P.D, count);
      const auto Z = lt::markov_sequence(P.A, P.K, P.C, Eigen::MatrixXd::Zero(q, q), count);
      const auto W = lt::markov_sequence(P.A, P.B, -P.F, Eigen::MatrixXd::Zero(m, m), count);
      const double ey = lt::markov_relative_error(mp.system, Y, 1, count);
      const double ez = lt::markov_relative_error(mp.kalman, Z, 1, count);
      const double ew = lt::markov_relative_error(mp.controller, W, 1, count);
      // The residual covariance estimates the innovation covariance Re.
      const double ere = (arx.residual_covariance - ex.truth.Re).norm() / ex.truth.Re.norm();
      WARN((mimo ? "2x2" : "SISO") << " seed " << seed << ": |dY| " << ey << ", |dZ| " << ez << ", |dW| " << ew
                                   << ", |dRe| " << ere);
      INFO(lt::describe_markov(mp.kalman, Z, 1, 5));
      const double scale = 1.0 / std::sqrt(static_cast<double>(o.samples));
      // Z also grows with the number of estimated coefficients per output:
      // 1.5·√(regressors/N) (0.13 for SISO p ≈ 30, 0.22 for 2×2 p ≈ 45).
      const double z_tol = std::max(10 * scale, 1.5 * std::sqrt(double(arx.regressors) / double(o.samples)));
      CHECK(ey < 6 * scale);
      CHECK(ez < z_tol);
      CHECK(ew < 6 * scale);
      // Sample covariance of N i.i.d. Gaussians: relative error ~√(2/N) ≈ 0.02.
      CHECK(ere < 0.08);
    }
  }
}

TEST_CASE("OKID/OCID on standard-form noisy closed-loop data", "[core][arx][markov]") {
  // Process and measurement noise of equal size: the Kalman predictor is slow
  // (|eig(A − KC)| close to the plant's 0.95), so Z_k is not compared; the system
  // and controller Markov parameters are far less sensitive to the truncation
  // (docs/math.md) and must be within a few percent with p = 40 and N = 8000.
  for (std::uint64_t seed : {301u, 302u}) {
    lt::ExperimentOptions o;
    o.samples = 8000;
    o.process_noise = 0.05;
    o.measurement_noise = 0.05;
    const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), o, seed);
    const auto& P = ex.truth.plant;
    loopid::ArxOptions opt;
    opt.markov_order = 40;
    opt.feedback_regression = true;
    const loopid::ArxResult arx = loopid::fit_arx(ex.data, opt);
    INFO("seed " << seed << " predictor radius " << ex.truth.predictor_radius << " " << arx.message);
    REQUIRE(arx.status == Status::kSuccess);
    const int count = 12;
    const auto mp = loopid::recover_markov(arx, count);
    const auto Y = lt::markov_sequence(P.A, P.B, P.C, P.D, count);
    const auto W = lt::markov_sequence(P.A, P.B, -P.F, Eigen::MatrixXd::Zero(1, 1), count);
    const double ey = lt::markov_relative_error(mp.system, Y, 1, count);
    const double ew = lt::markov_relative_error(mp.controller, W, 1, count);
    WARN("standard form seed " << seed << ": |dY| " << ey << ", |dW| " << ew << ", predictor radius "
                               << ex.truth.predictor_radius);
    CHECK(ey < 0.03);
    CHECK(ew < 0.03);
  }
}

TEST_CASE("automatic Markov order by AIC (the default) and BIC is reported and consistent", "[core][arx]") {
  lt::ExperimentOptions o;
  o.samples = 4000;
  o.noise = lt::NoiseForm::kInnovations;
  o.process_noise = 0.3;
  o.measurement_noise = 0.05;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), o, 401);
  CHECK(loopid::ArxOptions().criterion == loopid::InformationCriterion::kAic);
  int p_of[2] = {0, 0};
  for (const auto criterion : {loopid::InformationCriterion::kAic, loopid::InformationCriterion::kBic}) {
    loopid::ArxOptions opt;  // markov_order = 0: the criterion over [10, 60]
    opt.criterion = criterion;
    const loopid::ArxResult arx = loopid::fit_arx(ex.data, opt);
    REQUIRE(arx.status == Status::kSuccess);
    INFO(loopid::to_string(criterion) << ": chosen p = " << arx.markov_order << ": " << arx.markov_order_rule);
    REQUIRE_FALSE(arx.markov_order_candidates.empty());
    CHECK(arx.markov_order >= opt.min_markov_order);
    CHECK(arx.markov_order <= opt.max_markov_order);
    // The chosen p is the minimiser of the reported criterion.
    double best = arx.markov_order_candidates.front().second;
    int best_p = arx.markov_order_candidates.front().first;
    for (const auto& cand : arx.markov_order_candidates)
      if (cand.second < best) {
        best = cand.second;
        best_p = cand.first;
      }
    CHECK(best_p == arx.markov_order);
    // A 4th-order plant with a predictor of radius ≤ 0.6 needs p ≥ n = 4 to
    // whiten the residual, and either penalty keeps it far below the cap.
    CHECK(arx.markov_order >= 4);
    CHECK(arx.markov_order <= 30);
    CHECK(arx.markov_order_rule.find(criterion == loopid::InformationCriterion::kAic ? "AIC" : "BIC") !=
          std::string::npos);
    p_of[criterion == loopid::InformationCriterion::kBic] = arx.markov_order;
  }
  // BIC's log N penalty is the larger one (log 4000 > 2): it never picks a larger p.
  CHECK(p_of[1] <= p_of[0]);
}

TEST_CASE("information criterion names", "[core][arx]") {
  loopid::InformationCriterion c = loopid::InformationCriterion::kAic;
  REQUIRE(loopid::parse_information_criterion("bic", &c));
  CHECK(c == loopid::InformationCriterion::kBic);
  CHECK(std::string(loopid::to_string(c)) == "bic");
  REQUIRE(loopid::parse_information_criterion("aic", &c));
  CHECK(c == loopid::InformationCriterion::kAic);
  CHECK_FALSE(loopid::parse_information_criterion("mdl", &c));
  CHECK(c == loopid::InformationCriterion::kAic);
}

TEST_CASE("fit_arx reports bad inputs with statuses", "[core][arx]") {
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), exact_options(), 501);
  SECTION("too few samples for the requested p: kNotEnoughData with the numbers") {
    loopid::Dataset d = ex.data.segment(0, 60);
    loopid::ArxOptions opt;
    opt.markov_order = 20;  // 41 regressors per output, 40 rows
    const auto arx = loopid::fit_arx(d, opt);
    INFO(arx.message);
    CHECK(arx.status == Status::kNotEnoughData);
    CHECK(arx.message.find("60") != std::string::npos);
  }
  SECTION("too few samples for any automatic p") {
    loopid::Dataset d = ex.data.segment(0, 8);
    const auto arx = loopid::fit_arx(d, loopid::ArxOptions());
    INFO(arx.message);
    CHECK(arx.status == Status::kNotEnoughData);
  }
  SECTION("a constant input: kNoExcitation naming the channel") {
    loopid::Dataset d = ex.data;
    d.u.setConstant(0.7);
    const auto arx = loopid::fit_arx(d, loopid::ArxOptions());
    INFO(arx.message);
    CHECK(arx.status == Status::kNoExcitation);
    CHECK(arx.message.find("u1") != std::string::npos);
  }
  SECTION("a constant output: kNoExcitation") {
    loopid::Dataset d = ex.data;
    d.y.setZero();
    const auto arx = loopid::fit_arx(d, loopid::ArxOptions());
    CHECK(arx.status == Status::kNoExcitation);
  }
  SECTION("OCID without r or u_f: kInvalidInput") {
    loopid::Dataset d = ex.data;
    d.r.resize(0, d.u.cols());
    loopid::ArxOptions opt;
    opt.feedback_regression = true;
    CHECK(loopid::fit_arx(d, opt).status == Status::kInvalidInput);
  }
  SECTION("invalid options: kInvalidInput naming the field and its value") {
    loopid::ArxOptions opt;
    opt.markov_order = -3;
    std::string why;
    CHECK_FALSE(opt.is_valid(&why));
    CHECK(why == "markov_order = -3, must be >= 0");
    const auto arx = loopid::fit_arx(ex.data, opt);
    CHECK(arx.status == Status::kInvalidInput);
    CHECK(arx.message == why);
    opt = loopid::ArxOptions();
    opt.criterion = static_cast<loopid::InformationCriterion>(7);
    opt.ridge = -0.5;
    CHECK_FALSE(opt.is_valid(&why));
    CHECK(why == "ridge = -0.5, must be finite and >= 0; criterion = 7, must be aic or bic");
    CHECK(loopid::fit_arx(ex.data, opt).status == Status::kInvalidInput);
  }
  SECTION("mismatched channel lengths throw std::invalid_argument") {
    loopid::Dataset d = ex.data;
    d.y.conservativeResize(1, d.y.cols() - 1);
    CHECK_THROWS_AS(loopid::fit_arx(d, loopid::ArxOptions()), std::invalid_argument);
  }
}
