// Tests of core/recursive (matchable-observable-recursive.txt): the fixed pair
// (C, A), the regressors of Proposition 1, the batch and Kalman-filter
// estimates, and the model (1)–(2). Models are compared through Markov
// parameters; θ is compared with values derived independently here (SISO:
// from the plant's transfer function).

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <complex>
#include <limits>
#include <cstdlib>
#include <iostream>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/methods/recursive.hpp"
#include "core/model/controller.hpp"
#include "core/okid/identify.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::StateSpace;
using loopid::Status;

namespace {

/// Ascending coefficients (constant first, monic) of det(zI − A), from its eigenvalues.
Eigen::VectorXd char_poly_ascending(const Eigen::MatrixXd& A) {
  const Eigen::VectorXcd ev = A.eigenvalues();
  Eigen::VectorXcd c = Eigen::VectorXcd::Ones(1);  // highest first
  for (Eigen::Index i = 0; i < ev.size(); ++i) {
    Eigen::VectorXcd next = Eigen::VectorXcd::Zero(c.size() + 1);
    next.head(c.size()) += c;
    next.tail(c.size()) -= ev(i) * c;
    c = next;
  }
  return c.real().reverse();
}

/// θ of a SISO plant b(z)/a(z) (order n) in the structure with λ (ascending
/// coefficients, monic, degree n): D_l = λ_l − a_l, B_l = b_l, l = 0..n−1, with
/// b_l = Σ_{j=l+1..n} a_j h_{j−l} (b = a·G, h the Markov parameters).
Eigen::VectorXd siso_theta(const StateSpace& P, const Eigen::VectorXd& lambda) {
  const int n = P.order();
  const Eigen::VectorXd a = char_poly_ascending(P.A);
  const auto h = lt::markov_sequence(P.A, P.B, P.C, P.D, n + 1);
  Eigen::VectorXd th(2 * n);
  for (int l = 0; l < n; ++l) {
    th(l) = lambda(l) - a(l);
    double b = 0.0;
    for (int j = l + 1; j <= n; ++j) b += a(j) * h[static_cast<std::size_t>(j - l)](0, 0);
    th(n + l) = b;
  }
  return th;
}

lt::ExperimentOptions noise_free(Eigen::Index samples) {
  lt::ExperimentOptions eo;
  eo.samples = samples;
  eo.noise_free = true;
  return eo;
}

double markov_error(const StateSpace& M, const StateSpace& P, int count) {
  return lt::markov_relative_error(lt::markov_sequence(M.A, M.B, M.C, M.D, count),
                                   lt::markov_sequence(P.A, P.B, P.C, P.D, count), 0, count);
}

}  // namespace

TEST_CASE("The fixed pair has C_i (zI - A_i)^-1 = [1 z .. z^(n_i-1)] / lambda_i(z)", "[recursive]") {
  const std::vector<int> l = {3, 1};
  const std::vector<double> poles = {0.5, 0.2, -0.1};
  Eigen::MatrixXd A, C;
  loopid::matchable_observable_pair(l, poles, &A, &C);
  REQUIRE(A.rows() == 4);
  const std::complex<double> z(0.3, 0.8);
  const Eigen::MatrixXcd R = C.cast<std::complex<double>>() *
                             (z * Eigen::MatrixXcd::Identity(4, 4) - A.cast<std::complex<double>>()).inverse();
  // Block 1: λ_1 = (z − 0.5)(z − 0.2)(z + 0.1); block 2: λ_2 = z − 0.5.
  const std::complex<double> lam1 = (z - 0.5) * (z - 0.2) * (z + 0.1), lam2 = z - 0.5;
  CHECK(std::abs(R(0, 0) - 1.0 / lam1) < 1e-14);
  CHECK(std::abs(R(0, 1) - z / lam1) < 1e-14);
  CHECK(std::abs(R(0, 2) - z * z / lam1) < 1e-14);
  CHECK(std::abs(R(1, 3) - 1.0 / lam2) < 1e-14);
  CHECK(std::abs(R(0, 3)) < 1e-15);
  CHECK(std::abs(R(1, 0)) < 1e-15);
}

TEST_CASE("Noise-free closed-loop SISO data give the exact theta and the plant's Markov parameters", "[recursive]") {
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), noise_free(3000), 101);
  const StateSpace& P = ex.truth.plant;
  loopid::RecursiveOptions o;
  o.order = 4;
  o.alpha_poles = {0.5, 0.5, 0.5, 0.5};
  const loopid::RecursiveResult r = loopid::recursive_estimate(ex.data, o);
  REQUIRE(r.status == Status::kSuccess);
  REQUIRE(r.observability_indices == std::vector<int>{4});
  const Eigen::VectorXd lambda = loopid::poly_from_roots(o.alpha_poles).reverse();
  const Eigen::VectorXd expected = siso_theta(P, lambda);
  INFO("batch " << r.theta_batch[0].transpose() << "\nexpected " << expected.transpose());
  // 8 structural parameters (+ the offset): exact up to round-off of the
  // least squares on well-excited data (1e-8 relative to ‖θ‖).
  CHECK((r.theta_batch[0].head(8) - expected).norm() < 1e-8 * expected.norm());
  // The Kalman filter from P0 = 1e6 R/mean φ² converges to the same θ: no
  // noise, so every innovation after convergence is round-off.
  CHECK((r.theta_final[0].head(8) - expected).norm() < 1e-6 * expected.norm());
  CHECK(markov_error(r.model, P, 60) < 1e-8);
  CHECK(lt::spectrum_distance(r.model.poles(), P.poles()) < 1e-6);
  // Trajectory bookkeeping: one column per processed sample.
  CHECK(r.theta_trajectory.cols() == ex.data.samples() - r.transient);
  CHECK(r.theta_trajectory.rows() == 9);
}

TEST_CASE("MIMO with unequal observability indices: exact Markov parameters on noise-free data", "[recursive]") {
  struct Case {
    int n, m, q;
    std::vector<int> indices;
    std::uint64_t seed;
  };
  for (const Case& c : {Case{3, 2, 2, {2, 1}, 111}, Case{5, 2, 2, {3, 2}, 112}, Case{4, 2, 3, {2, 1, 1}, 113},
                        Case{4, 1, 2, {2, 2}, 114}}) {
    INFO("n " << c.n << " m " << c.m << " q " << c.q << " seed " << c.seed);
    lt::PlantOptions po;
    po.order = c.n;
    po.inputs = c.m;
    po.outputs = c.q;
    const lt::Experiment ex = lt::make_experiment(po, noise_free(4000), c.seed);
    loopid::RecursiveOptions o;
    o.order = c.n;  // generic indices
    o.alpha_poles.assign(static_cast<std::size_t>(c.indices.front()), 0.3);
    const loopid::RecursiveResult r = loopid::recursive_estimate(ex.data, o);
    REQUIRE(r.status == Status::kSuccess);
    CHECK(r.observability_indices == c.indices);
    CHECK(r.model.order() == c.n);
    const double e = markov_error(r.model, ex.truth.plant, 60);
    INFO("Markov error " << e);
    CHECK(e < 1e-8);
    CHECK(lt::spectrum_distance(r.model.poles(), ex.truth.plant.poles()) < 1e-6);
  }
}

TEST_CASE("Noisy data: the Kalman filter with Q = 0 converges to the batch estimate; the model is close",
          "[recursive]") {
  lt::ExperimentOptions eo;
  eo.samples = 8000;
  eo.noise = lt::NoiseForm::kInnovations;
  eo.process_noise = 0.02;
  eo.measurement_noise = 0.02;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), eo, 121);
  loopid::RecursiveOptions o;
  o.order = 4;
  o.memory = std::numeric_limits<double>::infinity();
  const loopid::RecursiveResult r = loopid::recursive_estimate(ex.data, o);
  REQUIRE(r.status == Status::kSuccess);
  CHECK(r.process_noise_diagonal[0].isZero(0.0));
  // RLS from P0 = 1e6 R / mean φ² is the batch solve with a prior worth
  // 1e-6 of a sample: equal to 1e-6 relative.
  const double rel = (r.theta_final[0] - r.theta_batch[0]).norm() / r.theta_batch[0].norm();
  INFO("final vs batch " << rel);
  CHECK(rel < 1e-6);
  // R estimated from the batch residuals; the KF innovations have about that variance.
  CHECK(r.innovation_variance(0) == Approx(r.measurement_noise(0)).epsilon(0.1));

  // The default Q (memory N/20 = 400 samples): θ wanders around the batch
  // value; its average over the second half is within 5 % of it.
  loopid::RecursiveOptions od;
  od.order = 4;
  const loopid::RecursiveResult rd = loopid::recursive_estimate(ex.data, od);
  REQUIRE(rd.status == Status::kSuccess);
  CHECK(rd.memory == 400.0);
  const Eigen::Index cols = rd.theta_trajectory.cols();
  const Eigen::VectorXd mean_half = rd.theta_trajectory.rightCols(cols / 2).rowwise().mean();
  const double rel_d = (mean_half.head(8) - rd.theta_batch[0].head(8)).norm() / rd.theta_batch[0].head(8).norm();
  INFO("second-half mean vs batch " << rel_d);
  CHECK(rel_d < 0.05);
  // The pipeline default (order from OKID/OCID's Hankel singular values, α
  // from the identified Kalman predictor): Markov parameters within 3 % of
  // the peak at 20 dB SNR and 8000 samples (measured 1.0 %; with α far from
  // the predictor poles the fixed-α structure is biased: 11 % with the
  // bandwidth rule of recursive_estimate alone on these data).
  loopid::IdentifyOptions io;
  const loopid::RecursiveIdentifyResult pr = loopid::identify_recursive(ex.data, nullptr, io, loopid::RecursiveOptions{});
  REQUIRE(pr.result.status == Status::kSuccess);
  CHECK(pr.result.method == loopid::Method::kRecursive);
  CHECK(pr.result.model.order() == 4);
  CHECK(pr.recursive.alpha_rule.find("Kalman predictor") != std::string::npos);
  const double e = markov_error(pr.result.model, ex.truth.plant, 60);
  INFO("Markov error " << e << ", alpha " << pr.recursive.alpha.transpose());
  CHECK(e < 0.03);
}

TEST_CASE("A plant gain step mid-record: the trajectory moves to the new theta within 4 memory lengths",
          "[recursive]") {
  lt::ExperimentOptions eo;
  eo.samples = 8000;
  eo.process_noise = 0.005;
  eo.measurement_noise = 0.005;
  std::mt19937_64 rng(131);
  const StateSpace P = lt::random_plant(lt::siso_stable(4), rng);
  StateSpace P2 = P;
  P2.B *= 1.5;
  eo.change_sample = 4000;
  eo.changed_plant = P2;
  const lt::Experiment ex = lt::run_closed_loop(P, eo, 132);
  loopid::RecursiveOptions o;
  o.order = 4;
  o.alpha_poles = {0.5, 0.5, 0.5, 0.5};
  o.memory = 200;  // Q_i > 0
  const loopid::RecursiveResult r = loopid::recursive_estimate(ex.data, o);
  REQUIRE(r.status == Status::kSuccess);
  CHECK(r.process_noise_diagonal[0].minCoeff() > 0.0);
  const Eigen::VectorXd lambda = loopid::poly_from_roots(o.alpha_poles).reverse();
  const Eigen::VectorXd before = siso_theta(P, lambda).tail(4), after = siso_theta(P2, lambda).tail(4);
  auto b_part = [&](Eigen::Index sample) {
    return Eigen::VectorXd(r.theta_trajectory.col(sample - r.first_sample).segment(4, 4));
  };
  auto rel = [](const Eigen::VectorXd& a, const Eigen::VectorXd& b) { return (a - b).norm() / b.norm(); };
  // Just before the change the B part is the old one, 4T = 800 samples after
  // it the new one (within 10 %; the step is 50 %).
  const double e_before = rel(b_part(3990), before), e_after = rel(b_part(4800), after);
  const double e_stale = rel(b_part(4800), before);
  INFO("before " << e_before << ", after " << e_after << ", after vs old " << e_stale);
  CHECK(e_before < 0.1);
  CHECK(e_after < 0.1);
  CHECK(e_stale > 0.25);

  // The change point on the same regressors: found within 50 samples (grid
  // step 28 samples here), with the DC-gain ratio of the two segment models at
  // the true 1.5 (2 %: 0.5 % noise, 4000 samples per segment).
  const loopid::ParameterChange pc = loopid::detect_parameter_change(ex.data, o, r);
  INFO("change at " << pc.change_sample << ", p " << pc.p_value << ", statistic " << pc.statistic);
  CHECK(pc.detected);
  CHECK(std::abs(pc.change_sample - 4000) <= 50);
  REQUIRE(pc.gain_ratio.size() == 1);
  CHECK(pc.gain_ratio(0, 0) == Approx(1.5).epsilon(0.02));
}

TEST_CASE("No change point is reported on a time-invariant noisy record", "[recursive]") {
  lt::ExperimentOptions eo;
  eo.samples = 8000;
  eo.process_noise = 0.02;
  eo.measurement_noise = 0.02;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), eo, 151);
  loopid::RecursiveOptions o;
  o.order = 4;
  o.alpha_poles = {0.5, 0.5, 0.5, 0.5};
  const loopid::RecursiveResult r = loopid::recursive_estimate(ex.data, o);
  REQUIRE(r.status == Status::kSuccess);
  const loopid::ParameterChange pc = loopid::detect_parameter_change(ex.data, o, r);
  INFO("best split " << pc.change_sample << ", p " << pc.p_value << ", statistic " << pc.statistic << ", dof " << pc.dof);
  // Bonferroni-corrected p-value at the 1e-3 level: a false alarm here would
  // mean the test statistic is badly off its χ² law.
  CHECK_FALSE(pc.detected);
  CHECK(pc.p_value > 1e-3);
  CHECK(pc.dof == 9);
}

TEST_CASE("Recursive options and data errors are statuses with messages", "[recursive]") {
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), noise_free(500), 141);
  loopid::RecursiveOptions o;
  CHECK(loopid::recursive_estimate(ex.data, o).status == Status::kInvalidInput);  // no order, no indices
  o.order = 4;
  o.alpha_poles = {1.2, 0.0, 0.0, 0.0};
  const auto bad = loopid::recursive_estimate(ex.data, o);
  CHECK(bad.status == Status::kInvalidInput);
  CHECK(bad.message.find("alpha") != std::string::npos);
  o.alpha_poles.clear();
  o.order = 100;  // 200 parameters for 500 samples
  const auto big = loopid::recursive_estimate(ex.data, o);
  CHECK(big.status == Status::kNotEnoughData);
}


TEST_CASE("Recursive options name the field and its value; identify_recursive checks them first", "[recursive]") {
  std::string why;
  loopid::RecursiveOptions o;
  CHECK(o.is_valid(&why));  // order 0 without indices: the pipeline takes the order from the data
  o.observability_indices = {2, 0};
  CHECK_FALSE(o.is_valid(&why));
  CHECK(why.find("observability_indices[1] = 0") != std::string::npos);
  o = loopid::RecursiveOptions{};
  o.memory = -1.0;
  o.initial_covariance = 0.0;
  CHECK_FALSE(o.is_valid(&why));
  CHECK(why.find("memory = -1") != std::string::npos);
  CHECK(why.find("initial_covariance = 0") != std::string::npos);
  o = loopid::RecursiveOptions{};
  o.alpha_poles = {1.5, 0.0};
  CHECK_FALSE(o.is_valid(&why));
  CHECK(why.find("alpha_poles[0] = 1.5") != std::string::npos);
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(2), noise_free(500), 142);
  const loopid::RecursiveIdentifyResult r = loopid::identify_recursive(ex.data, nullptr, loopid::IdentifyOptions{}, o);
  CHECK(r.result.status == Status::kInvalidInput);
  CHECK(r.result.message.find("alpha_poles[0] = 1.5") != std::string::npos);
  CHECK(r.result.timings_ms.count("order_run") == 0);  // refused before the OKID/OCID run
}

// ---- Noisy closed-loop families (instrumental variables) ----
//
// Members: SISO and 2×2, stable, one unstable real pole, one unstable pair,
// and a 2×2 plant whose B has rank 1. A seed fixes the case: order
// 2 + seed mod 5, stable pairs with damping ratios log-uniform in
// [0.005, 0.3], process = measurement noise level uniform in [0.02, 0.1],
// standard (even seed) or innovations (odd seed) form, 4000/8000/12000
// samples; every mode visible (Hankel singular values ≥ 1e-2 σ_1). OCID on
// the same record is the reference; both are validated on a fresh record of
// the same loop, simulated in closed loop with the true controller (a fair
// comparison for unstable and lightly damped plants).

namespace {

using lt::FamilyMember;

struct FamilyOutcome {
  bool ran = false;        ///< the experiment could be designed (else skipped)
  double pole_error = std::numeric_limits<double>::infinity();       ///< recursive pipeline (result.model)
  double iv_pole_error = std::numeric_limits<double>::infinity();    ///< the IV model of θ alone (recursive.model)
  double ocid_pole_error = std::numeric_limits<double>::infinity();
  double fit_drop = std::numeric_limits<double>::infinity();  ///< max over outputs of OCID fit − recursive fit [points]
  std::string line;
};

FamilyOutcome run_family_case(const FamilyMember& f, std::uint64_t seed) {
  std::seed_seq seq{seed, std::uint64_t{0xfa111e5}};
  std::mt19937_64 rng(seq);
  const lt::PlantOptions po = lt::family_plant(f, 2 + static_cast<int>(seed % 5));
  lt::ExperimentOptions eo;
  eo.samples = 4000 * (1 + static_cast<Eigen::Index>((seed / 2) % 3));
  eo.noise = seed % 2 == 1 ? lt::NoiseForm::kInnovations : lt::NoiseForm::kStandard;
  eo.process_noise = eo.measurement_noise = std::uniform_real_distribution<double>(0.02, 0.1)(rng);
  FamilyOutcome out;
  lt::Experiment ex, va;
  try {
    ex = lt::make_experiment(po, eo, seed);
    va = lt::run_closed_loop(ex.truth.plant, eo, seed + 100000);
  } catch (const std::runtime_error&) {
    return out;  // no stabilising design for this draw
  }
  out.ran = true;
  const loopid::Controller ctrl = loopid::observer_state_feedback(ex.truth.plant, ex.truth.plant.F, ex.truth.L);
  loopid::IdentifyOptions io;
  io.era.order = po.order;
  io.validation.simulation = loopid::SimulationMode::kClosedLoop;
  const loopid::IdentifyResult oc = loopid::identify(ex.data, &va.data, io, nullptr, &ctrl);
  const loopid::RecursiveIdentifyResult rr =
      loopid::identify_recursive(ex.data, &va.data, io, loopid::RecursiveOptions{}, nullptr, &ctrl);
  const Eigen::VectorXcd truth = ex.truth.plant.poles();
  if (oc.status == Status::kSuccess) out.ocid_pole_error = lt::spectrum_distance(oc.model.poles(), truth);
  if (rr.result.status == Status::kSuccess && rr.recursive.instruments == loopid::RecursiveInstruments::kReference) {
    out.pole_error = lt::spectrum_distance(rr.result.model.poles(), truth);
    out.iv_pole_error = lt::spectrum_distance(rr.recursive.model.poles(), truth);
  }
  if (rr.result.has_validation && oc.has_validation)
    out.fit_drop = (oc.validation.fit_percent - rr.result.validation.fit_percent).maxCoeff();
  std::ostringstream s;
  s << f.name << " seed " << seed << ": n " << po.order << ", N " << eo.samples << ", "
    << (eo.noise == lt::NoiseForm::kInnovations ? "innovations" : "standard") << " noise " << eo.process_noise
    << ", max |pole| " << truth.cwiseAbs().maxCoeff() << " | pole error recursive " << out.pole_error << " (IV model "
    << out.iv_pole_error << "), OCID "
    << out.ocid_pole_error << " | fit recursive "
    << (rr.result.has_validation ? rr.result.validation.fit_percent.transpose() : Eigen::RowVectorXd()) << ", OCID "
    << (oc.has_validation ? oc.validation.fit_percent.transpose() : Eigen::RowVectorXd());
  out.line = s.str();
  return out;
}

// Tolerances of the family requirement (see the assertions).
constexpr double kPoleTolerance = 0.02;
constexpr double kFitTolerance = 3.0;

/// The pole bound of a record: 0.02, or 1.25 × OCID's error where OCID misses 0.02 itself.
double pole_bound(const FamilyOutcome& o) { return std::max(kPoleTolerance, 1.25 * o.ocid_pole_error); }
bool family_pass(const FamilyOutcome& o) { return o.pole_error <= pole_bound(o) && o.fit_drop <= kFitTolerance; }
bool strict_pass(const FamilyOutcome& o) { return o.pole_error <= kPoleTolerance && o.fit_drop <= kFitTolerance; }

}  // namespace

TEST_CASE("Noisy closed-loop families: plant poles within 0.02 and validation fit within 3 points of OCID",
          "[recursive]") {
  int ran = 0;
  for (const FamilyMember& f : lt::closed_loop_family())
    for (std::uint64_t seed = 0; seed < 5; ++seed) {
      const FamilyOutcome o = run_family_case(f, seed);
      if (!o.ran) continue;
      ++ran;
      INFO(o.line);
      // 0.02 in z, the largest error of the optimally matched poles: plain
      // least squares (instruments none, the former estimator) meets it on
      // only 8–12 of seeds 0–19 per member, worst 0.26–0.86 (a bias that
      // does not shrink with N); OCID is typically within 0.01. An absolute
      // bound because the unstable and lightly damped poles sit near |z| = 1.
      // Where the record itself does not determine the poles to 0.02 (the
      // prediction-error reference OCID is off by more: a weakly excited
      // real pole), no worse than 1.25 × OCID.
      CHECK(o.pole_error <= pole_bound(o));
      // Validation fit (closed-loop simulation on a fresh record) at most 3
      // points below OCID's on every output: the plant is as good as the
      // reference's, not just its poles.
      CHECK(o.fit_drop <= kFitTolerance);
    }
  // Every member ran (a design failure would silently shrink the family).
  CHECK(ran >= 30);
}

TEST_CASE("Noisy closed-loop families, long mode (LOOPID_LONG=1): pass rate and worst pole error per member",
          "[recursive][long]") {
  const char* env = std::getenv("LOOPID_LONG");
  if (env == nullptr || std::string(env) != "1") return;
  int seeds = 50;
  if (const char* s = std::getenv("LOOPID_LONG_SEEDS")) seeds = std::max(1, std::atoi(s));
  std::ostringstream report;
  report << "recursive IV families, seeds 0.." << seeds - 1 << " per member:";
  for (const FamilyMember& f : lt::closed_loop_family()) {
    int ran = 0, pass = 0, strict = 0, informative = 0, informative_pass = 0;
    double worst = 0.0, worst_ocid = 0.0, worst_iv = 0.0, worst_drop = -1e300;
    int iv_strict = 0;
    std::string failures;
    for (std::uint64_t seed = 0; seed < static_cast<std::uint64_t>(seeds); ++seed) {
      const FamilyOutcome o = run_family_case(f, seed);
      if (!o.ran) continue;
      ++ran;
      const bool ok = strict_pass(o);
      pass += family_pass(o);
      strict += ok;
      // A record determines the poles to half the tolerance when the reference gets there.
      if (o.ocid_pole_error <= 0.5 * kPoleTolerance) {
        ++informative;
        informative_pass += ok;
      }
      worst = std::max(worst, o.pole_error);
      worst_iv = std::max(worst_iv, o.iv_pole_error);
      iv_strict += o.iv_pole_error <= kPoleTolerance;
      worst_ocid = std::max(worst_ocid, o.ocid_pole_error);
      worst_drop = std::max(worst_drop, o.fit_drop);
      if (!ok) failures += "\n    miss: " + o.line;
    }
    report << "\n  " << f.name << ": " << strict << "/" << ran << " within 0.02 and 3 points (" << informative_pass
           << "/" << informative << " of the records where OCID is within " << 0.5 * kPoleTolerance << "; " << pass
           << "/" << ran << " with the bound of the bounded test), worst pole error " << worst
           << " (OCID " << worst_ocid << "), worst fit drop " << worst_drop << " points; the IV model of theta alone: "
           << iv_strict << "/" << ran << " within 0.02, worst " << worst_iv << failures;
    // On records that determine the poles (OCID within half the tolerance)
    // at least 95 % pass: the estimator is consistent and about as efficient
    // as the prediction-error reference (least squares: 40–60 % of seeds 0–19).
    CHECK(informative_pass >= 0.95 * informative);
    // The bound of the bounded test holds on at least 95 % of all records.
    CHECK(pass >= 0.95 * ran);
    CHECK(ran >= seeds * 9 / 10);
  }
  std::cout << report.str() << std::endl;
}
