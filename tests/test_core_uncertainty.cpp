// The model uncertainty (core/okid/uncertainty.hpp): basis invariance,
// the two covariance forms, the order bootstrap, and the coverage of the 95 %
// intervals on seeded closed-loop families (tests/support/coverage.hpp).
//
// Default: a bounded sample of every family ("[uncertainty]"), pooled
// coverage of each quantity >= 85 %. Long mode ("[uncertainty-long]",
// hidden): LOOPID_COVERAGE_RUNS runs per family (default 200); prints the
// table with Wilson 95 % intervals and the worst runs, and passes when each
// quantity's pooled interval meets [92 %, 98 %] and no family's upper bound
// is below 88 %. LOOPID_COVERAGE_FAMILIES (a substring of the family names),
// LOOPID_COVERAGE_METHOD (recursive or frequency, "[uncertainty-methods-long]")
// and LOOPID_COVERAGE_VERBOSE=1 (every run as it ends) narrow a long run.

#include <catch2/catch.hpp>
#include <cmath>
#include <cstdlib>
#include <iomanip>
#include <iostream>
#include <map>
#include <sstream>

#include "core/okid/identify.hpp"
#include "support/closed_loop.hpp"
#include "support/coverage.hpp"

using namespace loopid;
using namespace loopid::testing;

namespace {

struct Table {
  std::map<std::string, std::map<std::string, CoverageCount>> by_family;  // family → quantity
  std::map<std::string, CoverageCount> pooled;
  std::map<std::string, std::pair<int, int>> order;  // family → (right, identified)
  std::vector<std::pair<double, std::string>> worst;
  int runs = 0;
  std::vector<std::string> failed;  ///< identification failed (not an interval's fault; counted, printed)
};

// One run into the table: a failed identification is listed; the intervals
// are those of the model structure found, judged where the order is the true
// one (the order's own confidence is uncertainty.order, tested below).
void add_run(Table* t, const std::string& family, const CoverageRun& r) {
  ++t->runs;
  if (!r.identified) {
    t->failed.push_back(r.note);
    return;
  }
  auto& o = t->order[family];
  ++o.second;
  o.first += r.order_right;
  if (!r.order_right) return;
  for (const auto& [q, c] : r.counts)
    for (CoverageCount* into : {&t->by_family[family][q], &t->pooled[q]}) {
      into->judged += c.judged;
      into->covered += c.covered;
      into->undetermined += c.undetermined;
    }
  t->worst.push_back({r.worst_z, r.note + ": " + r.worst});
}

// Long-mode filters: LOOPID_COVERAGE_FAMILIES (a substring of the family
// names, e.g. "SISO unstable"; all when unset) and LOOPID_COVERAGE_VERBOSE=1
// (each run's description and worst |z| as it finishes).
bool family_selected(const std::string& name) {
  const char* env = std::getenv("LOOPID_COVERAGE_FAMILIES");
  return env == nullptr || name.find(env) != std::string::npos;
}

void run_families(int runs, Table* t, Refinement refine = Refinement::kAuto, Method method = Method::kAuto) {
  const bool verbose = std::getenv("LOOPID_COVERAGE_VERBOSE") != nullptr;
  for (const CoverageFamily& f : coverage_families()) {
    if (!family_selected(f.name)) continue;
    for (int s = 1; s <= runs; ++s) {
      const CoverageRun r = coverage_run(f, static_cast<std::uint64_t>(s), refine, method);
      if (verbose) std::cout << r.note << "  worst z " << r.worst_z << " " << r.worst << std::endl;
      add_run(t, f.name, r);
    }
  }
}

void print(const Table& t) {
  std::cout << std::fixed << std::setprecision(1);
  for (const auto& [family, qs] : t.by_family) {
    const auto& o = t.order.at(family);
    std::cout << family << " (order right " << o.first << "/" << o.second << "):";
    for (const auto& [q, c] : qs) {
      const auto [lo, hi] = wilson(c.covered, c.judged);
      std::cout << "  " << q << " " << c.covered << "/" << c.judged << " = " << 100.0 * c.covered / c.judged << " % ["
                << 100 * lo << ", " << 100 * hi << "]";
    }
    std::cout << "\n";
  }
  std::cout << "pooled:";
  for (const auto& [q, c] : t.pooled) {
    const auto [lo, hi] = wilson(c.covered, c.judged);
    std::cout << "  " << q << " " << c.covered << "/" << c.judged << " = " << 100.0 * c.covered / c.judged << " % ["
              << 100 * lo << ", " << 100 * hi << "]";
  }
  std::cout << "\n";
  for (const auto& [q, c] : t.pooled)
    if (c.undetermined > 0) std::cout << "  " << q << ": " << c.undetermined << " not determined (infinite std), not judged\n";
  std::cout << "identification failed in " << t.failed.size() << " of " << t.runs << " runs\n";
  for (const std::string& f : t.failed) std::cout << "  failed: " << f << "\n";
  std::vector<std::pair<double, std::string>> w = t.worst;
  std::sort(w.rbegin(), w.rend());
  for (size_t i = 0; i < std::min<size_t>(8, w.size()); ++i)
    std::cout << "  worst z " << std::setprecision(2) << w[i].first << ": " << w[i].second << "\n";
}

// Bounded sample: every quantity judged at least `min_judged` times and
// covered in at least `min_rate` of them, pooled over the families.
void check_pooled_rate(const Table& t, int min_judged, double min_rate) {
  for (const auto& [q, c] : t.pooled) {
    INFO(q << ": " << c.covered << "/" << c.judged);
    CHECK(c.judged >= min_judged);
    CHECK(static_cast<double>(c.covered) / c.judged >= min_rate);
  }
  CHECK(t.pooled.size() == 4);
}

// Long mode: each quantity's pooled Wilson 95 % interval meets [92 %, 98 %].
void check_pooled_wilson(const Table& t) {
  for (const auto& [q, c] : t.pooled) {
    const auto [lo, hi] = wilson(c.covered, c.judged);
    INFO(q << " pooled " << c.covered << "/" << c.judged);
    CHECK(hi >= 0.92);
    CHECK(lo <= 0.98);
  }
}

// Runs per family of a long mode: LOOPID_COVERAGE_RUNS, else `fallback`.
int coverage_runs(int fallback) {
  const char* env = std::getenv("LOOPID_COVERAGE_RUNS");
  return env != nullptr ? std::max(1, std::atoi(env)) : fallback;
}

IdentifyResult identify_member(int outputs, std::uint64_t seed, Eigen::Index samples, CovarianceForm form,
                               Experiment* ex_out = nullptr) {
  FamilyMember member{"x", outputs, PlantKind::kStable, 0};
  ExperimentOptions eo;
  eo.samples = samples;
  eo.noise = NoiseForm::kInnovations;
  const Experiment ex = make_experiment(family_plant(member, 4), eo, seed);
  if (ex_out != nullptr) *ex_out = ex;
  IdentifyOptions io;
  io.uncertainty.form = form;
  return identify(ex.data, nullptr, io);
}

}  // namespace

TEST_CASE("uncertainty: the propagated std does not depend on the state basis", "[uncertainty]") {
  // The covariance is computed in the model's own coordinates; a similarity
  // transform of the same model must give the same std of every basis-free
  // quantity (the orbit is projected out). Tolerance 1e-5 relative: finite
  // differences at 1e-3 sigma and the least-squares x0.
  for (std::uint64_t seed : {3u, 11u}) {
    Experiment ex;
    const IdentifyResult res = identify_member(seed == 3 ? 1 : 2, seed, 6000, CovarianceForm::kSandwich, &ex);
    REQUIRE(res.status == Status::kSuccess);
    REQUIRE(res.uncertainty.status == Status::kSuccess);
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> g;
    const Eigen::Index n = res.model.order();
    Eigen::MatrixXd T = Eigen::MatrixXd::Identity(n, n);
    for (Eigen::Index i = 0; i < T.size(); ++i) T.data()[i] += 0.4 * g(rng);
    const Eigen::MatrixXd Ti = T.inverse();
    StateSpace other = res.model;
    other.A = T * res.model.A * Ti;
    other.B = T * res.model.B;
    other.C = res.model.C * Ti;
    other.K = T * res.model.K;
    UncertaintyOptions uo;
    const Eigen::Index window = std::min<Eigen::Index>(ex.data.samples(), 10000);
    const ParameterCovariance a =
        prediction_error_covariance(ex.data, res.model, window, uo, true, &res.operating_point);
    const ParameterCovariance b = prediction_error_covariance(ex.data, other, window, uo, true, &res.operating_point);
    REQUIRE(a.status == Status::kSuccess);
    REQUIRE(b.status == Status::kSuccess);
    CHECK(a.free_parameters == a.parameters - n * n);
    const std::vector<Mode> modes_a = modes(res.model);
    const auto ma = mode_uncertainty(a, modes_a), mb = mode_uncertainty(b, modes_a);
    for (size_t i = 0; i < ma.size(); ++i) {
      CHECK(mb[i].frequency_hz.std == Approx(ma[i].frequency_hz.std).epsilon(1e-5));
      CHECK(mb[i].damping_ratio.std == Approx(ma[i].damping_ratio.std).epsilon(1e-5));
    }
    const Eigen::VectorXd f = bode_grid(res.model.dt, 7);
    const ResponseBand ba = frequency_response_band(a, f), bb = frequency_response_band(b, f);
    CHECK((ba.magnitude_db_std - bb.magnitude_db_std).cwiseAbs().maxCoeff() <=
          1e-5 * ba.magnitude_db_std.cwiseAbs().maxCoeff());
  }
}

TEST_CASE("uncertainty: a mode the data do not determine has an infinite std, the rest are unaffected",
          "[uncertainty]") {
  // The identified model with one more state, neither controllable (B, K
  // rows 0) nor observable (C column 0): the predictions do not depend on
  // its pole, its couplings or its B, C, K entries to first order, so the
  // information matrix is singular there. That mode must come out not
  // determined (infinite std); the model's own modes, DC gain and FRF must
  // keep the std of the minimal model (1e-3 relative: the same
  // information restricted to the determined directions, the finite
  // differences and the extra x0 entry aside).
  for (int outputs : {1, 2}) {
    Experiment ex;
    const IdentifyResult res = identify_member(outputs, 5, 6000, CovarianceForm::kSandwich, &ex);
    REQUIRE(res.status == Status::kSuccess);
    const StateSpace& m = res.model;
    const Eigen::Index n = m.order(), q = m.num_outputs(), p = m.num_inputs();
    StateSpace big = m;
    big.A = Eigen::MatrixXd::Zero(n + 1, n + 1);
    big.A.topLeftCorner(n, n) = m.A;
    big.A(n, n) = 0.5;
    big.B = Eigen::MatrixXd::Zero(n + 1, p);
    big.B.topRows(n) = m.B;
    big.K = Eigen::MatrixXd::Zero(n + 1, q);
    big.K.topRows(n) = m.K;
    big.C = Eigen::MatrixXd::Zero(q, n + 1);
    big.C.leftCols(n) = m.C;
    if (big.F.size() > 0) {
      big.F = Eigen::MatrixXd::Zero(p, n + 1);
      big.F.leftCols(n) = m.F;
    }
    UncertaintyOptions uo;
    const Eigen::Index window = std::min<Eigen::Index>(ex.data.samples(), 10000);
    const ParameterCovariance small = prediction_error_covariance(ex.data, m, window, uo, true, &res.operating_point);
    const ParameterCovariance c = prediction_error_covariance(ex.data, big, window, uo, true, &res.operating_point);
    REQUIRE(small.status == Status::kSuccess);
    REQUIRE(c.status == Status::kSuccess);
    INFO(c.message);
    CHECK(small.undetermined.cols() == 0);
    CHECK(c.undetermined.cols() >= 1);
    CHECK(c.message.find("not determined by the data") != std::string::npos);
    const std::vector<Mode> mb = modes(big);
    const auto ub = mode_uncertainty(c, mb), us = mode_uncertainty(small, modes(m));
    int infinite = 0;
    for (size_t i = 0; i < mb.size(); ++i) {
      if (std::abs(mb[i].eigenvalue - std::complex<double>(0.5, 0.0)) < 1e-9) {
        CHECK(std::isinf(ub[i].frequency_hz.std));
        ++infinite;
        continue;
      }
      // The same mode of the minimal model.
      size_t j = 0;
      for (size_t k = 1; k < us.size(); ++k)
        if (std::abs(modes(m)[k].eigenvalue - mb[i].eigenvalue) < std::abs(modes(m)[j].eigenvalue - mb[i].eigenvalue))
          j = k;
      CHECK(ub[i].frequency_hz.std == Approx(us[j].frequency_hz.std).epsilon(1e-3));
    }
    CHECK(infinite == 1);
    const Eigen::VectorXd f = bode_grid(m.dt, 9);
    const ResponseBand bb = frequency_response_band(c, f), bs = frequency_response_band(small, f);
    CHECK(bb.magnitude_db_std.allFinite());
    CHECK((bb.magnitude_db_std - bs.magnitude_db_std).cwiseAbs().maxCoeff() <=
          1e-3 * bs.magnitude_db_std.cwiseAbs().maxCoeff());
    auto dc = [](const StateSpace& s) { return Eigen::VectorXd(s.dc_gain().reshaped()); };
    const Eigen::MatrixXd gb = propagate(c, dc), gs = propagate(small, dc);
    CHECK(gb.diagonal().allFinite());
    CHECK((gb.diagonal() - gs.diagonal()).cwiseAbs().maxCoeff() <= 1e-3 * gs.diagonal().cwiseAbs().maxCoeff());
  }
}

TEST_CASE("uncertainty: sandwich and gaussian agree on white innovations", "[uncertainty]") {
  // In the model class with white innovations both forms estimate the same
  // covariance; on 20 000 samples their std of each mode frequency agree
  // within 25 % (the sandwich's own sampling error at this length).
  const IdentifyResult s = identify_member(1, 5, 20000, CovarianceForm::kSandwich);
  const IdentifyResult g = identify_member(1, 5, 20000, CovarianceForm::kGaussian);
  REQUIRE(s.uncertainty.status == Status::kSuccess);
  REQUIRE(g.uncertainty.status == Status::kSuccess);
  CHECK(s.uncertainty.method == "sandwich");
  CHECK(g.uncertainty.method == "gaussian");
  REQUIRE(s.uncertainty.modes.size() == g.uncertainty.modes.size());
  for (size_t i = 0; i < s.uncertainty.modes.size(); ++i) {
    const double r = s.uncertainty.modes[i].frequency_hz.std / g.uncertainty.modes[i].frequency_hz.std;
    CHECK(r > 0.75);
    CHECK(r < 1.33);
  }
  // Every mode and the DC gain carry a finite std.
  for (const ModeUncertainty& m : s.uncertainty.modes) CHECK(std::isfinite(m.frequency_hz.std));
  REQUIRE(s.uncertainty.has_dc_gain);
  CHECK(s.uncertainty.dc_gain_std.allFinite());
}

TEST_CASE("uncertainty: the order bootstrap is sure of a clear gap and says why not otherwise", "[uncertainty]") {
  // A 4th-order plant with every mode visible, 20 000 samples, low noise:
  // the chosen order should come back in at least 90 % of the draws.
  const IdentifyResult r = identify_member(1, 7, 20000, CovarianceForm::kSandwich);
  REQUIRE(r.uncertainty.order.status == Status::kSuccess);
  CHECK(r.uncertainty.order.chosen == r.model.order());
  CHECK(r.uncertainty.order.draws >= 18);  // of the default 20
  CHECK(r.uncertainty.order.frequency >= 0.9);
  CHECK(r.uncertainty.order.hsv_std.size() > 0);
  // A given order: no bootstrap, a reason.
  FamilyMember member{"x", 1, PlantKind::kStable, 0};
  ExperimentOptions eo;
  const Experiment ex = make_experiment(family_plant(member, 4), eo, 7);
  IdentifyOptions io;
  io.era.order = 4;
  const IdentifyResult given = identify(ex.data, nullptr, io);
  CHECK(given.uncertainty.order.status == Status::kNotRun);
  CHECK(given.uncertainty.order.reason == "the order was given");
  // refine off: the ERA model's bootstrap covariance, said so; none when
  // its draws are switched off.
  io.refine = Refinement::kOff;
  const IdentifyResult off = identify(ex.data, nullptr, io);
  CHECK(off.uncertainty.status == Status::kSuccess);
  CHECK(off.uncertainty.method == "bootstrap");
  CHECK(off.uncertainty.reason.find("refine off: bootstrap covariance") == 0);
  CHECK(off.uncertainty.covariance.factor.cols() >= io.uncertainty.model_draws * 9 / 10);  // draws whose ERA succeeded
  io.uncertainty.model_draws = 0;
  const IdentifyResult none = identify(ex.data, nullptr, io);
  CHECK(none.uncertainty.status == Status::kNotRun);
  CHECK(none.uncertainty.reason.find("refine off") == 0);
}

TEST_CASE("uncertainty: the validation band contains the simulation and widens with the noise", "[uncertainty]") {
  FamilyMember member{"x", 1, PlantKind::kStable, 0};
  double width[2];
  for (int k = 0; k < 2; ++k) {
    ExperimentOptions eo;
    eo.samples = 8000;
    eo.noise = NoiseForm::kInnovations;
    eo.process_noise = eo.measurement_noise = k == 0 ? 0.02 : 0.2;
    const Experiment ex = make_experiment(family_plant(member, 4), eo, 21);
    Dataset id = ex.data, val = ex.data;
    id.u = ex.data.u.leftCols(5000);
    id.y = ex.data.y.leftCols(5000);
    id.r = ex.data.r.leftCols(5000);
    val.u = ex.data.u.rightCols(3000);
    val.y = ex.data.y.rightCols(3000);
    val.r = ex.data.r.rightCols(3000);
    const IdentifyResult res = identify(id, &val, IdentifyOptions());
    REQUIRE(res.uncertainty.status == Status::kSuccess);
    const Eigen::MatrixXd& lo = res.uncertainty.band_low;
    const Eigen::MatrixXd& hi = res.uncertainty.band_high;
    REQUIRE(lo.cols() == 3000);
    const Eigen::MatrixXd& sim = res.validation.simulated_y;
    CHECK(((lo.array() <= sim.leftCols(3000).array()) && (sim.leftCols(3000).array() <= hi.array())).all());
    width[k] = (hi - lo).mean();
  }
  // Ten times the noise: the band at least three times wider (√ of the
  // information ratio is 10; 3 leaves room for the plants' draws).
  CHECK(width[1] > 3 * width[0]);
}

TEST_CASE("uncertainty: coverage of the 95 % intervals, bounded sample", "[uncertainty]") {
  // 12 runs per family (96 runs): pooled coverage of each quantity >= 85 %.
  Table t;
  run_families(12, &t);
  print(t);
  check_pooled_rate(t, 30, 0.85);
  // Identification itself fails on a few unstable members (ERA rank); at
  // most 10 % of the runs.
  CHECK(t.failed.size() * 10 <= static_cast<size_t>(t.runs));
}

TEST_CASE("uncertainty: coverage of the refine-off bootstrap intervals, bounded sample", "[uncertainty]") {
  // 6 runs per family (48 runs) of the ERA model with its bootstrap
  // covariance: pooled coverage of each quantity >= 80 % (50 draws estimate
  // a variance to about ±20 %, and the ERA's own bias is inside).
  Table t;
  run_families(6, &t, Refinement::kOff);
  print(t);
  check_pooled_rate(t, 15, 0.80);
}

TEST_CASE("uncertainty: coverage of the refine-off bootstrap intervals, long mode", "[.][uncertainty-bootstrap-long]") {
  Table t;
  run_families(coverage_runs(100), &t, Refinement::kOff);
  print(t);
  check_pooled_wilson(t);
}

TEST_CASE("uncertainty: coverage of the 95 % intervals, long mode", "[.][uncertainty-long]") {
  Table t;
  run_families(coverage_runs(200), &t);
  print(t);
  check_pooled_wilson(t);
  for (const auto& [family, qs] : t.by_family)
    for (const auto& [q, c] : qs) {
      INFO(family << " " << q << " " << c.covered << "/" << c.judged);
      CHECK(wilson(c.covered, c.judged).second >= 0.88);
    }
  CHECK(t.failed.size() * 10 <= static_cast<size_t>(t.runs));
}

TEST_CASE("uncertainty: coverage of the recursive and frequency methods' intervals in a bounded sample", "[uncertainty]") {
  // 4 runs per family and method (64 runs): their refined models carry the
  // prediction-error covariance; pooled coverage of each quantity >= 80 %
  // (judged >= 8 times: the frequency method's order is right in about half
  // of the 2x2 runs, and only those are judged).
  for (Method m : {Method::kRecursive, Method::kFrequency}) {
    Table t;
    run_families(4, &t, Refinement::kAuto, m);
    INFO(to_string(m));
    print(t);
    check_pooled_rate(t, 8, 0.80);
  }
}

// FRF data alone (frequency_fit_covariance): SISO and 2x2, `runs` each.
Table frf_table(int runs) {
  Table t;
  for (int outputs : {1, 2})
    for (int s = 1; s <= runs; ++s)
      add_run(&t, outputs == 1 ? "FRF SISO" : "FRF 2x2", frf_coverage_run(outputs, static_cast<std::uint64_t>(s)));
  return t;
}

TEST_CASE("uncertainty: coverage of the FRF fit's intervals on FRF data in a bounded sample", "[uncertainty]") {
  // 15 runs of each (30): pooled coverage of each quantity >= 85 % (the
  // issue's smoke-test level; the long mode measures 94-96 %,
  // docs/uncertainty.md).
  const Table t = frf_table(15);
  print(t);
  check_pooled_rate(t, 15, 0.85);
  CHECK(t.failed.size() * 10 <= static_cast<size_t>(t.runs));
}

TEST_CASE("uncertainty: coverage of the FRF fit's intervals on FRF data in long mode", "[.][uncertainty-frf-long]") {
  const Table t = frf_table(coverage_runs(200));
  print(t);
  check_pooled_wilson(t);
}

TEST_CASE("uncertainty: coverage of the recursive and frequency methods' intervals in long mode",
          "[.][uncertainty-methods-long]") {
  // LOOPID_COVERAGE_METHOD=recursive or frequency: that method alone.
  const char* only = std::getenv("LOOPID_COVERAGE_METHOD");
  for (Method m : {Method::kRecursive, Method::kFrequency}) {
    if (only != nullptr && std::string(to_string(m)) != only) continue;
    Table t;
    run_families(coverage_runs(100), &t, Refinement::kAuto, m);
    std::cout << to_string(m) << ":\n";
    print(t);
    check_pooled_wilson(t);
  }
}
