// Tests of core/validate: fit, χ² tail, residual correlation tests and the
// validation of a known model on exact data.

#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "core/model/controller.hpp"
#include "core/okid/validate.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::Status;

TEST_CASE("model_fit gives the NRMSE fit of known cases", "[core][validate]") {
  // fit = 100 (1 − ‖y − ŷ‖/‖y − ȳ‖): ŷ = y → 100, ŷ = ȳ → 0,
  // ŷ = y + 0.5 (y − ȳ) → 50, ŷ = y − 2 (y − ȳ) → −100. Exact up to round-off (1e-10).
  std::mt19937_64 rng(1);
  Eigen::MatrixXd y = lt::gaussian(2, 500, rng);
  y.row(1).array() += 3.0;
  const Eigen::VectorXd mean = y.rowwise().mean();
  const Eigen::MatrixXd centred = y.colwise() - mean;
  const Eigen::MatrixXd at_mean = Eigen::MatrixXd(mean.replicate(1, 500));
  CHECK_THAT(loopid::model_fit(y, y), lt::IsApprox(Eigen::Vector2d(100, 100), 1e-10, lt::CompareType::kAbsolute));
  CHECK_THAT(loopid::model_fit(y, at_mean), lt::IsApprox(Eigen::Vector2d(0, 0), 1e-10, lt::CompareType::kAbsolute));
  CHECK_THAT(loopid::model_fit(y, y + 0.5 * centred), lt::IsApprox(Eigen::Vector2d(50, 50), 1e-10, lt::CompareType::kAbsolute));
  CHECK_THAT(loopid::model_fit(y, y - 2.0 * centred),
             lt::IsApprox(Eigen::Vector2d(-100, -100), 1e-10, lt::CompareType::kAbsolute));
  // A constant measured channel gives a finite value (documented: 0), never NaN/inf.
  Eigen::MatrixXd flat = Eigen::MatrixXd::Constant(1, 100, 2.0);
  const Eigen::VectorXd f = loopid::model_fit(flat, flat + lt::gaussian(1, 100, rng));
  REQUIRE(f.size() == 1);
  CHECK(std::isfinite(f[0]));
  CHECK(f[0] == 0.0);
}

TEST_CASE("chi_square_survival matches table values and closed forms", "[core][validate]") {
  // Table values (5 % critical values, 3–4 significant digits in the tables,
  // e.g. NIST/SEMATECH e-Handbook 1.3.6.7.4): 1e-4 absolute on the probability.
  CHECK(loopid::chi_square_survival(18.307, 10) == Approx(0.05).margin(1e-4));
  CHECK(loopid::chi_square_survival(3.841, 1) == Approx(0.05).margin(1e-4));
  CHECK(loopid::chi_square_survival(37.652, 25) == Approx(0.05).margin(1e-4));
  CHECK(loopid::chi_square_survival(124.342, 100) == Approx(0.05).margin(1e-4));
  CHECK(loopid::chi_square_survival(23.209, 10) == Approx(0.01).margin(1e-4));
  // Closed forms: Q(2, x) = e^{−x/2}, Q(4, x) = e^{−x/2}(1 + x/2); 1e-12 relative.
  for (double x : {0.1, 1.0, 5.0, 20.0, 60.0}) {
    INFO("x = " << x);
    CHECK(loopid::chi_square_survival(x, 2) == Approx(std::exp(-x / 2)).epsilon(1e-12));
    CHECK(loopid::chi_square_survival(x, 4) == Approx(std::exp(-x / 2) * (1 + x / 2)).epsilon(1e-12));
    // dof = 1: Q = erfc(√(x/2)).
    CHECK(loopid::chi_square_survival(x, 1) == Approx(std::erfc(std::sqrt(x / 2))).epsilon(1e-10));
  }
  CHECK(loopid::chi_square_survival(0.0, 7) == Approx(1.0).margin(1e-15));
  CHECK(loopid::chi_square_survival(1e4, 25) < 1e-100);
}

TEST_CASE("residual analysis: white noise passes, correlated signals fail", "[core][validate]") {
  const int N = 4000, L = 25;
  std::mt19937_64 rng(5);
  const Eigen::MatrixXd e = lt::gaussian(1, N, rng);
  const Eigen::MatrixXd u = lt::gaussian(1, N, rng);
  SECTION("white residual, independent input") {
    const auto ra = loopid::analyze_residuals(e, u, L);
    CHECK(ra.max_lag == L);
    CHECK(ra.confidence_95 == Approx(1.96 / std::sqrt(double(N))).epsilon(1e-12));
    CHECK(ra.autocorrelation(0, 0) == Approx(1.0).epsilon(1e-12));
    // For i.i.d. data the p-values are uniform; with this fixed seed they are
    // not in the 1 % tail (a failure would mean a wrong statistic or dof).
    INFO("whiteness p " << ra.whiteness_p_value[0] << ", independence p " << ra.independence_p_value[0]);
    CHECK(ra.whiteness_p_value[0] > 0.01);
    CHECK(ra.independence_p_value[0] > 0.01);
    // |ρ(k)| of white noise is within a few times 1/√N at every lag.
    CHECK(ra.autocorrelation.rightCols(L).cwiseAbs().maxCoeff() < 4.0 / std::sqrt(double(N)));
  }
  SECTION("AR(1) residual is not white") {
    Eigen::MatrixXd ar = e;
    for (int k = 1; k < N; ++k) ar(0, k) += 0.5 * ar(0, k - 1);
    const auto ra = loopid::analyze_residuals(ar, u, L);
    // ρ(1) = 0.5: Ljung–Box Q ≈ N·0.25·(4/3) ≈ 1300 on 25 dof.
    INFO("whiteness p " << ra.whiteness_p_value[0]);
    CHECK(ra.whiteness_p_value[0] < 1e-10);
    CHECK(ra.autocorrelation(0, 1) == Approx(0.5).margin(4.0 / std::sqrt(double(N))));
  }
  SECTION("residual that is the input delayed by 3 samples") {
    Eigen::MatrixXd d = Eigen::MatrixXd::Zero(1, N);
    d.rightCols(N - 3) = u.leftCols(N - 3);
    d += 0.1 * e;
    const auto ra = loopid::analyze_residuals(d, u, L);
    INFO("independence p " << ra.independence_p_value[0]);
    CHECK(ra.independence_p_value[0] < 1e-10);
    // R_eu(L) = Σ e(k) u(k − L): the peak is at lag +3, ≈ 1/√1.01.
    const Eigen::VectorXd& cc = ra.cross_correlation[0][0];
    REQUIRE(cc.size() == 2 * L + 1);
    Eigen::Index arg = 0;
    cc.cwiseAbs().maxCoeff(&arg);
    CHECK(arg - L == 3);
    CHECK(cc[L + 3] == Approx(1.0 / std::sqrt(1.01)).margin(0.01));
  }
}

TEST_CASE("validate: the true model on noise-free data fits 100 %", "[core][validate]") {
  // Exact data and the true model: the least-squares x0 is exact and the
  // simulation equals the data, fit = 100 up to round-off (≥ 100 − 1e-6).
  lt::ExperimentOptions o;
  o.noise_free = true;
  o.samples = 1500;
  o.burn_in = 300;  // the recorded part starts from a non-zero state
  SECTION("stable plant: open-loop free run") {
    const lt::Experiment ex = lt::make_experiment(lt::mimo_2x2(4), o, 3);
    loopid::StateSpace model = ex.truth.plant;
    const auto v = loopid::validate(model, ex.data, nullptr, loopid::ValidationOptions());
    REQUIRE(v.status == Status::kSuccess);
    CHECK(v.simulation == loopid::SimulationMode::kOpenLoop);
    INFO("fit " << v.fit_percent.transpose());
    CHECK(v.fit_percent.minCoeff() > 100.0 - 1e-6);
    CHECK(v.prediction_fit_percent.minCoeff() > 100.0 - 1e-6);
    CHECK_THAT(v.x0, lt::IsApprox(ex.truth.x.col(0), 1e-7, lt::CompareType::kNormRelative));
  }
  SECTION("unstable plant: the loop is closed with the given controller") {
    // From rest (the controller state of the simulation starts at zero).
    lt::ExperimentOptions oc = o;
    oc.burn_in = 0;
    const lt::Experiment ex = lt::make_experiment(lt::siso_unstable(4), oc, 4);
    const auto& P = ex.truth.plant;
    const loopid::Controller ctrl = loopid::observer_state_feedback(P, P.F, ex.truth.L);
    const auto v = loopid::validate(P, ex.data, &ctrl, loopid::ValidationOptions());
    REQUIRE(v.status == Status::kSuccess);
    CHECK(v.simulation == loopid::SimulationMode::kClosedLoop);
    CHECK_FALSE(v.simulation_reason.empty());
    INFO("fit " << v.fit_percent.transpose() << " input fit " << v.input_fit_percent.transpose());
    CHECK(v.fit_percent.minCoeff() > 100.0 - 1e-6);
    REQUIRE(v.input_fit_percent.size() == 1);
    CHECK(v.input_fit_percent[0] > 100.0 - 1e-6);
  }
  SECTION("closed loop requested without a controller: kInvalidInput") {
    const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), o, 5);
    loopid::ValidationOptions vo;
    vo.simulation = loopid::SimulationMode::kClosedLoop;
    CHECK(loopid::validate(ex.truth.plant, ex.data, nullptr, vo).status == Status::kInvalidInput);
  }
}

namespace {

// Residual correlations by their definitions (whole-record dot products of the
// mean-removed rows), the reference for the blocked computation.
loopid::ResidualAnalysis direct_residual_analysis(const Eigen::MatrixXd& e_in, const Eigen::MatrixXd& u_in, int L) {
  loopid::ResidualAnalysis ra;
  const Eigen::Index q = e_in.rows(), m = u_in.rows(), N = e_in.cols();
  const Eigen::MatrixXd e = e_in.colwise() - e_in.rowwise().mean();
  const Eigen::MatrixXd u = u_in.colwise() - u_in.rowwise().mean();
  ra.max_lag = L;
  ra.autocorrelation.resize(q, L + 1);
  ra.cross_correlation.assign(q, std::vector<Eigen::VectorXd>(m, Eigen::VectorXd(2 * L + 1)));
  for (Eigen::Index i = 0; i < q; ++i) {
    const double c0 = e.row(i).squaredNorm();
    for (int l = 0; l <= L; ++l) ra.autocorrelation(i, l) = e.row(i).head(N - l).dot(e.row(i).tail(N - l)) / c0;
    for (Eigen::Index j = 0; j < m; ++j) {
      const double den = std::sqrt(c0 * u.row(j).squaredNorm());
      for (int l = -L; l <= L; ++l)
        ra.cross_correlation[i][j](l + L) = (l >= 0 ? e.row(i).tail(N - l).dot(u.row(j).head(N - l))
                                                    : e.row(i).head(N + l).dot(u.row(j).tail(N + l))) /
                                            den;
    }
  }
  return ra;
}

}  // namespace

TEST_CASE("blocked residual correlations equal the whole-record definitions", "[core][validate]") {
  // Correlated 2-output residuals against 2 inputs with a nonzero mean, over
  // several 4096-sample blocks, with the default 25 lags and with more lags
  // than a block. Both sum the same products in a different order: 1e-12
  // absolute on correlations bounded by 1.
  std::mt19937_64 rng(11);
  for (const auto& [N, L] : {std::pair<int, int>{10007, 25}, std::pair<int, int>{40000, 5000}}) {
    INFO("N = " << N << ", lags " << L);
    const Eigen::MatrixXd u = lt::gaussian(2, N, rng).array() + 0.7;
    Eigen::MatrixXd e = lt::gaussian(2, N, rng);
    for (int k = 3; k < N; ++k) {
      e(0, k) += 0.6 * e(0, k - 1) + 0.4 * u(1, k - 3);
      e(1, k) += 0.3 * u(0, k - 1) - 0.2 * e(0, k - 2);
    }
    e.array() += 2.0;
    const auto ra = loopid::analyze_residuals(e, u, L);
    const auto ref = direct_residual_analysis(e, u, L);
    REQUIRE(ra.max_lag == L);
    CHECK_THAT(ra.autocorrelation, lt::IsApprox(ref.autocorrelation, 1e-12, lt::CompareType::kAbsolute));
    for (int i = 0; i < 2; ++i)
      for (int j = 0; j < 2; ++j) {
        INFO("residual " << i << ", input " << j);
        CHECK_THAT(ra.cross_correlation[i][j], lt::IsApprox(ref.cross_correlation[i][j], 1e-12, lt::CompareType::kAbsolute));
      }
    // The planted dependences show: lag 1 of e1, lag +3 of e1 on u2, lag +1 of e2 on u1.
    CHECK(ra.autocorrelation(0, 1) > 0.3);
    CHECK(ra.cross_correlation[0][1](L + 3) > 0.1);
    CHECK(ra.cross_correlation[1][0](L + 1) > 0.1);
  }
}

namespace {

/// Noisy closed-loop data from the 2x2 test plant.
lt::Experiment noisy_mimo(int samples, std::uint64_t seed) {
  lt::ExperimentOptions o;
  o.samples = samples;
  return lt::make_experiment(lt::mimo_2x2(4), o, seed);
}

/// The plant with the Kalman gain of 0.05 process and measurement noise.
loopid::StateSpace with_kalman_gain(loopid::StateSpace model) {
  const Eigen::Index n = model.order(), q = model.num_outputs();
  REQUIRE(loopid::kalman_gain(model.A, model.C, 0.05 * 0.05 * Eigen::MatrixXd::Identity(n, n),
                              0.05 * 0.05 * Eigen::MatrixXd::Identity(q, q), Eigen::MatrixXd::Zero(n, q), &model.K));
  return model;
}

}  // namespace

TEST_CASE("validate analyses the residuals of the predictor it reports", "[core][validate]") {
  // validate() forms no residual matrix; its residual analysis must be that
  // of y − predicted_y (1e-12 absolute), on noisy data with a stable model.
  const lt::Experiment ex = noisy_mimo(9000, 13);
  const loopid::StateSpace model = with_kalman_gain(ex.truth.plant);
  const auto v = loopid::validate(model, ex.data, nullptr, loopid::ValidationOptions());
  REQUIRE(v.status == Status::kSuccess);
  REQUIRE(v.predicted_y.cols() == ex.data.samples());
  const auto ref = loopid::analyze_residuals(ex.data.y - v.predicted_y, ex.data.u, 25);
  CHECK_THAT(v.residuals.autocorrelation, lt::IsApprox(ref.autocorrelation, 1e-12, lt::CompareType::kAbsolute));
  CHECK_THAT(v.residuals.whiteness_p_value, lt::IsApprox(ref.whiteness_p_value, 1e-12, lt::CompareType::kAbsolute));
  CHECK_THAT(v.residuals.independence_p_value,
             lt::IsApprox(ref.independence_p_value, 1e-12, lt::CompareType::kAbsolute));
}

TEST_CASE("validation on a long record: the two-thread passes give the single-thread result", "[core][validate]") {
  // From 65 536 samples the correlation sums are cut into two fixed halves
  // and the predictor runs beside the simulation (ValidationOptions::threads
  // = 0). Against the whole-record definitions (1e-12 absolute, the same
  // products summed in another order) and against threads = 1 (identical:
  // the same sums in the same order, on another thread).
  const lt::Experiment ex = noisy_mimo(70001, 17);
  const loopid::StateSpace model = with_kalman_gain(ex.truth.plant);
  const int q = model.num_outputs();
  loopid::ValidationOptions two, one;
  one.threads = 1;
  const auto a = loopid::validate(model, ex.data, nullptr, two);
  const auto b = loopid::validate(model, ex.data, nullptr, one);
  REQUIRE(a.status == Status::kSuccess);
  REQUIRE(b.status == Status::kSuccess);
  CHECK(a.fit_percent == b.fit_percent);
  CHECK(a.prediction_fit_percent == b.prediction_fit_percent);
  CHECK(a.predicted_y == b.predicted_y);
  CHECK(a.residuals.autocorrelation == b.residuals.autocorrelation);
  CHECK(a.residuals.independence_p_value == b.residuals.independence_p_value);
  const Eigen::MatrixXd e = ex.data.y - a.predicted_y;
  const auto ref = direct_residual_analysis(e, ex.data.u, 25);
  CHECK_THAT(a.residuals.autocorrelation, lt::IsApprox(ref.autocorrelation, 1e-12, lt::CompareType::kAbsolute));
  for (int i = 0; i < q; ++i)
    for (int j = 0; j < model.num_inputs(); ++j)
      CHECK_THAT(a.residuals.cross_correlation[i][j],
                 lt::IsApprox(ref.cross_correlation[i][j], 1e-12, lt::CompareType::kAbsolute));
}

TEST_CASE("validation options: defaults valid, each bad field named with its value", "[core][validate]") {
  std::string why = "unset";
  CHECK(loopid::ValidationOptions().is_valid(&why));
  CHECK(why.empty());
  struct Bad {
    const char* text;  // expected in the message
    void (*set)(loopid::ValidationOptions&);
  };
  const std::vector<Bad> bad = {
      {"simulation = 9", [](loopid::ValidationOptions& o) { o.simulation = static_cast<loopid::SimulationMode>(9); }},
      {"max_lag = 0, must be >= 1", [](loopid::ValidationOptions& o) { o.max_lag = 0; }},
      {"closed_loop_input_weight = -1, must be finite and >= 0",
       [](loopid::ValidationOptions& o) { o.closed_loop_input_weight = -1.0; }},
      {"closed_loop_input_weight = inf", [](loopid::ValidationOptions& o) { o.closed_loop_input_weight = HUGE_VAL; }},
      {"closed_loop_input_weight = nan",
       [](loopid::ValidationOptions& o) { o.closed_loop_input_weight = std::nan(""); }},
      {"threads = -1, must be >= 0", [](loopid::ValidationOptions& o) { o.threads = -1; }},
  };
  lt::ExperimentOptions eo;
  eo.samples = 400;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), eo, 5);
  for (const Bad& b : bad) {
    loopid::ValidationOptions o;
    b.set(o);
    INFO(b.text);
    CHECK_FALSE(o.is_valid(&why));
    CHECK(why.find(b.text) != std::string::npos);
    const auto v = loopid::validate(ex.truth.plant, ex.data, nullptr, o);
    CHECK(v.status == Status::kInvalidInput);
    CHECK(v.message == why);
  }
  loopid::ValidationOptions edge;
  edge.max_lag = 1;
  edge.closed_loop_input_weight = 0.0;
  edge.threads = 1;
  CHECK(edge.is_valid(&why));
}

TEST_CASE("choose_simulation: the mode and the caller's wording of the reason", "[core][validate]") {
  using loopid::SimulationMode;
  const loopid::Controller none;
  loopid::Controller ctrl;  // only its presence and origin matter here
  ctrl.form = loopid::Controller::Form::kStateSpace;
  ctrl.origin = "given";
  const loopid::SimulationWording model;  // validation's
  loopid::SimulationWording baseline;
  baseline.noun = "baseline";
  baseline.closing = " in open loop: loop closed with the ";
  baseline.missing = "closed-loop diagnosis needs a controller and the reference r";
  auto choice = loopid::choose_simulation(SimulationMode::kAuto, true, &ctrl, true, model);
  CHECK(choice.mode == SimulationMode::kOpenLoop);
  CHECK(choice.reason == "the model is stable: free run driven by the measured input u");
  choice = loopid::choose_simulation(SimulationMode::kAuto, true, &ctrl, true, baseline);
  CHECK(choice.reason == "the baseline is stable: free run driven by the measured input u");
  choice = loopid::choose_simulation(SimulationMode::kAuto, false, &ctrl, true, model);
  CHECK(choice.mode == SimulationMode::kClosedLoop);
  CHECK(choice.reason ==
        "the model is unstable (or integrating) in open loop: the loop is closed with the given controller, driven "
        "by the measured reference r");
  choice = loopid::choose_simulation(SimulationMode::kAuto, false, &ctrl, true, baseline);
  CHECK(choice.reason ==
        "the baseline is unstable in open loop: loop closed with the given controller, driven by the measured "
        "reference r");
  for (const loopid::Controller* c : {static_cast<const loopid::Controller*>(nullptr), &none}) {
    choice = loopid::choose_simulation(SimulationMode::kAuto, false, c, true, model);
    CHECK(choice.mode == SimulationMode::kOpenLoop);
    CHECK(choice.reason ==
          "the model is unstable in open loop but no controller and reference are available: free run (expect "
          "divergence)");
  }
  choice = loopid::choose_simulation(SimulationMode::kAuto, false, &ctrl, false, model);
  CHECK(choice.mode == SimulationMode::kOpenLoop);
  choice = loopid::choose_simulation(SimulationMode::kClosedLoop, true, &ctrl, true, model);
  CHECK(choice.status == Status::kSuccess);
  CHECK(choice.mode == SimulationMode::kClosedLoop);
  CHECK(choice.reason == "closed loop requested: given controller driven by r");
  choice = loopid::choose_simulation(SimulationMode::kClosedLoop, true, &ctrl, false, baseline);
  CHECK(choice.status == Status::kInvalidInput);
  CHECK(choice.message == "closed-loop diagnosis needs a controller and the reference r");
  choice = loopid::choose_simulation(SimulationMode::kClosedLoop, true, nullptr, true, model);
  CHECK(choice.status == Status::kInvalidInput);
  CHECK(choice.message == "closed-loop simulation needs a controller (given or identified by OCID) and the reference r");
  choice = loopid::choose_simulation(SimulationMode::kOpenLoop, false, &ctrl, true, model);
  CHECK(choice.mode == SimulationMode::kOpenLoop);
  CHECK(choice.reason == "open loop requested: free run driven by u");
}
