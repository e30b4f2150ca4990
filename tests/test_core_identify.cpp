// Tests of core/identify: the whole chain (ARX → Markov → ERA → F →
// validation) on closed-loop data from tests/support. Models are compared
// through basis-invariant quantities only: eigenvalues, Markov parameters.

#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <iostream>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/model/simulate.hpp"
#include "core/okid/identify.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::Status;

namespace {

struct Case {
  const char* name;
  lt::PlantOptions plant;
  std::uint64_t seed;
};

struct Errors {
  double eig = 0, system = 0, kalman = 0, controller = 0;
};

/// Errors of an identified model against the truth over k = 1..count.
Errors model_errors(const loopid::StateSpace& M, const loopid::StateSpace& P, int count) {
  const int m = P.num_inputs(), q = P.num_outputs();
  Errors e;
  e.eig = lt::spectrum_distance(M.poles(), P.poles());
  e.system = lt::markov_relative_error(lt::markov_sequence(M.A, M.B, M.C, M.D, count),
                                       lt::markov_sequence(P.A, P.B, P.C, P.D, count), 0, count);
  if (M.has_kalman_gain())
    e.kalman = lt::markov_relative_error(lt::markov_sequence(M.A, M.K, M.C, Eigen::MatrixXd::Zero(q, q), count),
                                         lt::markov_sequence(P.A, P.K, P.C, Eigen::MatrixXd::Zero(q, q), count), 1,
                                         count);
  if (M.has_controller_gain())
    e.controller =
        lt::markov_relative_error(lt::markov_sequence(M.A, M.B, -M.F, Eigen::MatrixXd::Zero(m, m), count),
                                  lt::markov_sequence(P.A, P.B, -P.F, Eigen::MatrixXd::Zero(m, m), count), 1, count);
  else
    e.controller = std::numeric_limits<double>::infinity();
  return e;
}

std::vector<Case> plant_cases() {
  return {{"SISO stable", lt::siso_stable(4), 1},
          {"SISO unstable real pole", lt::siso_unstable(4), 2},
          {"2x2 stable", lt::mimo_2x2(4), 3},
          {"2x2 unstable real pole", lt::mimo_2x2(4, lt::PlantKind::kUnstableReal), 4}};
}

/// Innovations-form noise with Q/R = 225: a fast Kalman predictor (docs/math.md),
/// SNR of about 20 dB at the output for unit white excitation.
lt::ExperimentOptions noisy_options(Eigen::Index samples) {
  lt::ExperimentOptions o;
  o.samples = samples;
  o.noise = lt::NoiseForm::kInnovations;
  o.process_noise = 0.06;
  o.measurement_noise = 0.004;
  return o;
}

/// Observer order from the true predictor radius ρ: ρ^p ≤ 1e-4, within [20, 60]
/// (N = 8000 keeps ≥ 60 rows per regressor at p = 60 for SISO).
int markov_order_for(double radius) {
  return std::min(60, std::max(20, static_cast<int>(std::ceil(std::log(1e-4) / std::log(radius)))));
}

/// Smallest modal residue of the input path, ‖C v_i w_iᵀ B‖, relative to the
/// largest (v_i, w_iᵀ right and left eigenvectors of A). A mode with a small
/// ratio is nearly uncontrollable from u: its pole reaches the data through
/// the noise path only, and its estimate converges slowly (see the test
/// "a nearly uncontrollable unstable mode ..." below).
double weakest_input_residue_ratio(const loopid::StateSpace& P) {
  using Cx = Eigen::MatrixXcd;
  const Eigen::EigenSolver<Eigen::MatrixXd> es(P.A);
  const Cx V = es.eigenvectors(), W = V.inverse();
  const Cx C = P.C.cast<std::complex<double>>(), B = P.B.cast<std::complex<double>>();
  double lo = std::numeric_limits<double>::infinity(), hi = 0.0;
  for (Eigen::Index i = 0; i < V.cols(); ++i) {
    const double r = (C * V.col(i) * W.row(i) * B).norm();
    lo = std::min(lo, r);
    hi = std::max(hi, r);
  }
  return hi > 0 ? lo / hi : 0.0;
}

/// The noisy tests are about the fast-predictor regime of docs/math.md with every
/// mode excited by the input: draw the experiment again (seed + 1000 j) until
/// max |eig(A − K C)| < 0.86, so that p ≤ 60 makes the truncation negligible,
/// and every mode's input residue is at least 2 % of the largest. Unstable
/// plants with a slow predictor are covered by the exact-data test and
/// test_core_arx_markov; a nearly uncontrollable mode by its own test.
lt::Experiment fast_predictor_experiment(const lt::PlantOptions& po, const lt::ExperimentOptions& o,
                                         std::uint64_t seed) {
  for (int j = 0; j < 20; ++j) {
    lt::Experiment ex = lt::make_experiment(po, o, seed + 1000u * static_cast<std::uint64_t>(j));
    if (ex.truth.predictor_radius < 0.86 && weakest_input_residue_ratio(ex.truth.plant) >= 0.02) return ex;
  }
  throw std::runtime_error("no fast-predictor draw");
}

}  // namespace

TEST_CASE("identify on exact closed-loop data returns the true order, poles and Markov parameters",
          "[core][identify]") {
  // Noise-free, x = x̂ = 0 at the start, p = n/q (unique deadbeat ARX). Every
  // step is exact up to round-off, amplified by the conditioning of the
  // lightly damped (and unstable) plants: 1e-8 relative (docs/math.md reports ~1e-12).
  for (const auto& c : plant_cases()) {
    lt::ExperimentOptions o;
    o.noise_free = true;
    o.samples = 1000;
    o.burn_in = 0;
    const lt::Experiment ex = lt::make_experiment(c.plant, o, 700 + c.seed);
    const auto& P = ex.truth.plant;
    const int n = P.order(), q = P.num_outputs();
    loopid::IdentifyOptions opt;
    opt.arx.markov_order = (n + q - 1) / q;
    opt.detrend = false;  // removing sample means breaks exactness at O(1/N)
    const loopid::IdentifyResult res = loopid::identify(ex.data, nullptr, opt);
    INFO(c.name << ": " << res.message);
    REQUIRE(res.status == Status::kSuccess);
    CHECK(res.method == loopid::Method::kOcid);  // r present: OCID chosen automatically
    INFO("order rule: " << res.era.order_rule);
    CHECK(res.model.order() == n);
    // The order is chosen from the Hankel singular values of the system Markov parameters.
    const auto& hsv = res.era_system.hankel_singular_values;
    REQUIRE(hsv.size() > n);
    INFO("HSV " << hsv.head(n + 1).transpose());
    CHECK(hsv[n] < 1e-8 * hsv[n - 1]);
    REQUIRE(res.model.order() == n);
    REQUIRE(res.model.has_controller_gain());
    const Errors e = model_errors(res.model, P, 3 * n);
    INFO("eig " << lt::format_spectrum(res.model.poles()) << " vs " << lt::format_spectrum(P.poles()));
    INFO("errors: eig " << e.eig << " Y " << e.system << " W " << e.controller);
    CHECK(e.eig < 1e-8);
    CHECK(e.system < 1e-8);
    CHECK(e.controller < 1e-8);
    CHECK(res.controller_fit_residual < 1e-8);
    CHECK_FALSE(res.controller_route.empty());
    CHECK(res.modes.size() == static_cast<size_t>(n));
  }
}

namespace {
void check_noisy_accuracy(const std::vector<Case>& cases) {
  // Fast-predictor innovations data (|eig(A − KC)| < 0.86), p from the true
  // predictor radius so that the truncation is below 1e-4 (and the order
  // given, to test accuracy apart from the order choice). The parameter errors fall as c/√N (test_core_arx_markov measures
  // c); with N = 8000: Y and W within 6/√N ≈ 0.067, Z within 10/√N ≈ 0.11.
  // The poles move by the Markov error divided by the modal separation and
  // the mode's weight. ERA alone left a fast, weakly excited pole 0.4 off
  // (SISO unstable seed 603: |z| = 0.48 with 18 % of the largest modal
  // weight) and a 2x2 one 0.09 off; the prediction-error refinement
  // (core/okid/pem.hpp) brings every pole within 0.01 here, so 0.06 is the bound.
  for (const auto& c : cases) {
    for (std::uint64_t seed : {601u, 602u, 603u}) {
      const lt::Experiment ex = fast_predictor_experiment(c.plant, noisy_options(8000), seed + 10 * c.seed);
      const auto& P = ex.truth.plant;
      loopid::IdentifyOptions opt;
      opt.arx.markov_order = markov_order_for(ex.truth.predictor_radius);
      opt.era.order = P.order();
      const auto res = loopid::identify(ex.data, nullptr, opt);
      INFO(c.name << " seed " << seed << ": " << res.message << " predictor radius " << ex.truth.predictor_radius);
      REQUIRE(res.status == Status::kSuccess);
      REQUIRE(res.model.order() == P.order());
      REQUIRE(ex.truth.predictor_radius < 0.86);  // 0.86^60 ≈ 1e-4
      const Errors e = model_errors(res.model, P, 12);
      WARN(c.name << " seed " << seed << ": max|dlambda| " << e.eig << ", |dY| " << e.system << ", |dZ| " << e.kalman
                  << ", |dW| " << e.controller << "; " << res.refinement.message);
      const double s = 1.0 / std::sqrt(8000.0);
      CHECK(res.refinement.applied);
      CHECK(e.eig < 0.06);
      CHECK(e.system < 6 * s);
      CHECK(e.kalman < 10 * s);
      CHECK(e.controller < 6 * s);
    }
  }
}
}  // namespace

TEST_CASE("identify on noisy closed-loop data: poles, system, Kalman and controller Markov parameters",
          "[core][identify]") {
  check_noisy_accuracy({plant_cases()[0], plant_cases()[2]});
}

// Open-loop-unstable plants: the unstable pole is dominant (infinite modal
// weight), so it is held to 0.06 like the dominant stable ones.
TEST_CASE("identify on noisy closed-loop data from open-loop-unstable plants", "[core][identify]") {
  check_noisy_accuracy({plant_cases()[1], plant_cases()[3]});
}

TEST_CASE("on records longer than the refinement's window the whole-record step lowers the pole errors",
          "[core][identify]") {
  // The refinement iterates on the first 10 000 samples of a 60 000-sample
  // record; the whole-record Gauss–Newton step takes the estimate towards
  // the record's. Over the 12 noisy closed-loop cases (4 plants, stable,
  // open-loop unstable, SISO and 2x2, × 3 seeds) the geometric mean of the
  // largest pole error must fall by at least 1.5× (measured: 1.45e-3 →
  // 5.7e-4, 2.5×; 1/√6 of the window's statistical error would be 2.4×), and
  // the step must be taken in every case.
  double log_without = 0.0, log_with = 0.0;
  int cases = 0;
  for (const auto& c : plant_cases()) {
    for (std::uint64_t seed : {601u, 602u, 603u}) {
      const lt::Experiment ex = fast_predictor_experiment(c.plant, noisy_options(60000), seed + 10 * c.seed);
      const auto& P = ex.truth.plant;
      double err[2] = {0.0, 0.0};
      for (int steps : {0, 1}) {
        loopid::IdentifyOptions opt;
        opt.arx.markov_order = markov_order_for(ex.truth.predictor_radius);
        opt.era.order = P.order();
        opt.pem.whole_record_steps = steps;
        const auto res = loopid::identify(ex.data, nullptr, opt);
        INFO(c.name << " seed " << seed << ": " << res.refinement.message);
        REQUIRE(res.status == Status::kSuccess);
        if (steps == 1) CHECK(res.refinement.message.find("after 1 Gauss-Newton step") != std::string::npos);
        err[steps] = lt::spectrum_distance(res.model.poles(), P.poles());
      }
      WARN(c.name << " seed " << seed << ": max|dlambda| " << err[0] << " -> " << err[1]);
      log_without += std::log(err[0]);
      log_with += std::log(err[1]);
      ++cases;
    }
  }
  const double without = std::exp(log_without / cases), with = std::exp(log_with / cases);
  INFO("geometric mean of the largest pole error: " << without << " -> " << with);
  CHECK(with * 1.5 < without);
}

TEST_CASE("a nearly uncontrollable unstable mode converges as the record grows", "[core][identify]") {
  // The first draw of the SISO unstable seed 603, which the accuracy test
  // rejects: its unstable pole's input residue is 0.3 % of the largest, so
  // the pole reaches the data through the noise path only and is 0.2 off at
  // N = 8000. The estimate is consistent: with the refinement on the whole
  // record the error falls at least 3× from N = 8000 to 128000 (1/√N
  // predicts 4×) and ends below 0.03.
  const Case c = plant_cases()[1];
  std::uint64_t s = 0;
  for (int j = 0; j < 20 && s == 0; ++j) {
    const std::uint64_t cand = 603u + 10 * c.seed + 1000u * static_cast<std::uint64_t>(j);
    const lt::Experiment ex = lt::make_experiment(c.plant, noisy_options(1000), cand);
    if (ex.truth.predictor_radius < 0.86 && weakest_input_residue_ratio(ex.truth.plant) < 0.02) s = cand;
  }
  REQUIRE(s != 0);
  double first = 0.0, last = 0.0;
  for (Eigen::Index N : {8000, 128000}) {
    const lt::Experiment ex = lt::make_experiment(c.plant, noisy_options(N), s);
    loopid::IdentifyOptions opt;
    opt.arx.markov_order = markov_order_for(ex.truth.predictor_radius);
    opt.era.order = ex.truth.plant.order();
    opt.pem.max_samples = N;  // the whole record (the default caps the refinement's cost)
    const auto res = loopid::identify(ex.data, nullptr, opt);
    REQUIRE(res.status == Status::kSuccess);
    const double err = lt::spectrum_distance(res.model.poles(), ex.truth.plant.poles());
    WARN("draw " << s << ", N = " << N << ": max|dlambda| " << err << ", weakest input residue "
                 << weakest_input_residue_ratio(ex.truth.plant));
    (N == 8000 ? first : last) = err;
  }
  CHECK(last < 0.03);
  CHECK(last < first / 3.0);
}

TEST_CASE("identify chooses the true order automatically on noisy closed-loop data", "[core][identify][order]") {
  // The Hankel singular values of these experiments show a clear gap after the
  // true order (σ_n/σ_{n+1} ≈ 20–60 at this SNR), while the ARX-derived
  // sequence is exactly realisable at order p·q, so an order rule that looks
  // at the round-off floor instead of the noise floor picks p·q.
  for (const auto& c : plant_cases()) {
    for (std::uint64_t seed : {611u, 612u}) {
      const lt::Experiment ex = lt::make_experiment(c.plant, noisy_options(8000), seed + 10 * c.seed);
      const auto res = loopid::identify(ex.data, nullptr, loopid::IdentifyOptions());
      REQUIRE(res.status == Status::kSuccess);
      const auto& hsv = res.era_system.hankel_singular_values;
      INFO(c.name << " seed " << seed << ": p = " << res.arx.markov_order << "; " << res.era.order_rule << "\nHSV "
                  << hsv.head(std::min<Eigen::Index>(hsv.size(), 10)).transpose());
      CHECK(res.model.order() == ex.truth.plant.order());
    }
  }
}

namespace {
void check_white_residuals(const std::vector<Case>& cases) {
  // A consistent model leaves the innovations: under that hypothesis the
  // Ljung–Box p-value is uniform on [0, 1], and p > 0.01 is expected in 99 % of
  // draws. Fixed seeds make the outcome reproducible. SISO plants, p as above,
  // order given, validation on an independent experiment of the same plant.
  for (const auto& c : cases) {
    for (std::uint64_t seed : {601u, 602u, 603u}) {
      const lt::Experiment ex = fast_predictor_experiment(c.plant, noisy_options(8000), seed + 10 * c.seed);
      const lt::Experiment val = lt::run_closed_loop(ex.truth.plant, noisy_options(3000), seed + 5000);
      loopid::IdentifyOptions opt;
      REQUIRE(ex.truth.predictor_radius < 0.86);
      opt.arx.markov_order = markov_order_for(ex.truth.predictor_radius);
      opt.era.order = ex.truth.plant.order();
      const auto res = loopid::identify(ex.data, &val.data, opt);
      INFO(c.name << " seed " << seed << ": " << res.message);
      REQUIRE(res.status == Status::kSuccess);
      REQUIRE(res.has_validation);
      const auto& v = res.validation;
      REQUIRE(v.status == Status::kSuccess);
      REQUIRE(v.residuals.whiteness_p_value.size() == 1);
      WARN(c.name << " seed " << seed << ": whiteness p " << v.residuals.whiteness_p_value[0] << ", independence p "
                  << v.residuals.independence_p_value[0] << ", fit " << v.fit_percent[0] << " %, prediction fit "
                  << v.prediction_fit_percent[0] << " %, " << loopid::to_string(v.simulation));
      CHECK(v.residuals.whiteness_p_value[0] > 0.01);
      // Prediction is at least as good as simulation (K uses the measured output).
      CHECK(v.prediction_fit_percent[0] >= v.fit_percent[0] - 1.0);
      // Unstable plants are validated in closed loop with the identified controller.
      const bool unstable = !ex.truth.plant.is_stable();
      CHECK((v.simulation == loopid::SimulationMode::kClosedLoop) == unstable);
      // The simulation explains most of the output: the noise is ~20 dB below the signal.
      CHECK(v.fit_percent[0] > 70.0);
    }
  }
}
}  // namespace

TEST_CASE("identified model's one-step residuals on fresh data are white", "[core][identify][validate]") {
  check_white_residuals({plant_cases()[0]});
}

TEST_CASE("one-step residuals are white for an open-loop-unstable plant", "[core][identify][validate]") {
  check_white_residuals({plant_cases()[1]});
}

TEST_CASE("identify reports bad inputs with statuses", "[core][identify]") {
  lt::ExperimentOptions o;
  o.noise_free = true;
  o.samples = 400;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), o, 901);
  SECTION("too few samples for the requested Markov order: kNotEnoughData") {
    loopid::IdentifyOptions opt;
    opt.arx.markov_order = 150;
    const auto res = loopid::identify(ex.data, nullptr, opt);
    INFO(res.message);
    CHECK(res.status == Status::kNotEnoughData);
    CHECK_FALSE(res.message.empty());
  }
  SECTION("a constant input: kNoExcitation") {
    loopid::Dataset d = ex.data;
    d.u.setConstant(1.5);
    d.r.setConstant(1.5);
    const auto res = loopid::identify(d, nullptr, loopid::IdentifyOptions());
    INFO(res.message);
    CHECK(res.status == Status::kNoExcitation);
  }
  SECTION("OCID requested without r or u_f: kInvalidInput") {
    loopid::Dataset d = ex.data;
    d.r.resize(0, d.u.cols());
    loopid::IdentifyOptions opt;
    opt.method = loopid::Method::kOcid;
    CHECK(loopid::identify(d, nullptr, opt).status == Status::kInvalidInput);
  }
  SECTION("without r, auto picks OKID and gives no F") {
    loopid::Dataset d = ex.data;
    d.r.resize(0, d.u.cols());
    loopid::IdentifyOptions opt;
    opt.arx.markov_order = 4;
    opt.detrend = false;
    const auto res = loopid::identify(d, nullptr, opt);
    REQUIRE(res.status == Status::kSuccess);
    CHECK(res.method == loopid::Method::kOkid);
    CHECK_FALSE(res.model.has_controller_gain());
    INFO(res.refinement.message << " poles " << lt::format_spectrum(res.model.poles()));
    CHECK(lt::spectrum_distance(res.model.poles(), ex.truth.plant.poles()) < 1e-8);
  }
}



namespace {
/// Open-loop data of a plant with D ≠ 0: white input, output noise.
loopid::Dataset open_loop_data(const loopid::StateSpace& P, Eigen::Index N, std::mt19937_64& rng) {
  loopid::Dataset d;
  d.dt = P.dt;
  d.u = lt::gaussian(P.num_inputs(), N, rng);
  d.y = loopid::simulate(P, d.u) + lt::gaussian(P.num_outputs(), N, rng, 0.02);
  return d;
}
}  // namespace

TEST_CASE("estimate_feedthrough is the one switch of D for every stage", "[core][identify]") {
  lt::PlantOptions po = lt::siso_stable(4);
  po.feedthrough = true;
  std::mt19937_64 rng(4242);
  const loopid::StateSpace P = lt::random_plant(po, rng);
  REQUIRE(P.D.norm() > 0.05);
  const loopid::Dataset open_loop = open_loop_data(P, 4000, rng);
  lt::ExperimentOptions o = noisy_options(4000);
  const lt::Experiment closed = lt::run_closed_loop(P, o, 4243);
  struct Run {
    const char* name;
    const loopid::Dataset* data;
    loopid::Method method;
  };
  for (const Run& run : {Run{"open loop, OKID", &open_loop, loopid::Method::kOkid},
                         Run{"closed loop, OCID", &closed.data, loopid::Method::kOcid}}) {
    for (const bool estimate : {false, true}) {
      loopid::IdentifyOptions opt;
      opt.method = run.method;
      opt.era.order = P.order();
      opt.refit_input_matrices = true;
      opt.refine = loopid::Refinement::kOn;
      opt.estimate_feedthrough = estimate;
      const auto res = loopid::identify(*run.data, nullptr, opt);
      INFO(run.name << ", estimate_feedthrough = " << estimate << ": " << res.message << "; "
                    << res.refinement.message);
      REQUIRE(res.status == Status::kSuccess);
      REQUIRE(res.method == run.method);
      CHECK(res.refinement.status == Status::kSuccess);
      // The B/D refit ran on the ERA model or on the refined one (an ERA pole
      // outside the unit circle can leave the first one out).
      if (run.method == loopid::Method::kOkid)
        CHECK((res.input_matrices_refit ||
               res.refinement.message.find("B, D then refitted") != std::string::npos));
      const loopid::StateSpace& M = res.model;
      INFO("D true " << P.D << ", ARX " << res.arx.D << ", model " << M.D);
      if (!estimate) {
        // ARX, Markov (Y_0), ERA model, B/D refit, refinement: D = 0 exactly.
        CHECK(res.arx.D.isZero(0.0));
        CHECK(res.markov.system[0].isZero(0.0));
        CHECK(M.D.isZero(0.0));
      } else {
        CHECK((res.arx.D - P.D).norm() < 0.1 * P.D.norm());
        CHECK((M.D - P.D).norm() < 0.1 * P.D.norm());
      }
    }
  }
}

TEST_CASE("option checks print the field and its value and nested ones under their prefix", "[core][identify]") {
  std::string why;
  loopid::IdentifyOptions opt;
  CHECK(opt.is_valid(&why));
  CHECK(why.empty());
  opt.arx.markov_order = -3;
  opt.era.rank_tolerance = 2.0;
  opt.pem.max_samples = 0;
  opt.controller_horizon = -1;
  opt.validation.max_lag = 0;
  CHECK_FALSE(opt.is_valid(&why));
  CHECK(why ==
        "arx.markov_order = -3, must be >= 0; era.rank_tolerance = 2, must be in (0, 1); controller_horizon = -1, "
        "must be >= 0; pem.max_samples = 0, must be >= 1; validation.max_lag = 0, must be >= 1");
  const auto res = loopid::identify(loopid::Dataset(), nullptr, opt);
  CHECK(res.status == Status::kInvalidInput);
  CHECK(res.message == why);
  loopid::EraOptions eo;
  eo.discount = 0.5;
  CHECK_FALSE(eo.is_valid(&why));
  CHECK(why == "discount = 0.5, must be 0 (automatic) or finite and >= 1");
  loopid::PemOptions pe;
  pe.relative_tolerance = -1e-3;
  pe.threads = -2;
  CHECK_FALSE(pe.is_valid(&why));
  CHECK(why == "relative_tolerance = -0.001, must be >= 0; threads = -2, must be >= 0");
}
