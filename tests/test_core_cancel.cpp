// Cancellation checkpoints (core/model/status.hpp): whole runs of every
// method, of validation with a large prior and of the diagnosis are counted
// with a CancelProbe. No timing is asserted: the work between two
// checkpoints is measured in the pollers' work units and must stay within
// CancelPoller::kBudget; then each run is cancelled at a spread of its
// checkpoints and must end cancelled at once (at most one more checkpoint).
// LOOPID_CANCEL_REPORT=1 prints the checkpoint counts and the largest
// intervals (units and milliseconds) of every run.

#include <catch2/catch.hpp>
#include <cstdlib>
#include <functional>
#include <iostream>
#include <random>
#include <string>
#include <tuple>
#include <vector>

#include "core/diagnosis/diagnose.hpp"
#include "core/methods/frequency.hpp"
#include "core/methods/recursive.hpp"
#include "core/model/pivoted_qr.hpp"
#include "core/model/simulate.hpp"
#include "core/okid/identify.hpp"
#include "support/closed_loop.hpp"
#include "support/hidden_effects.hpp"

using namespace loopid;
using namespace loopid::testing;

namespace {

/// A run under test: the final status, or kCancelled when it threw Cancelled
/// (the diagnosis' documented way of ending cancelled).
using Job = std::function<Status(const CancelToken*)>;

struct Probed {
  Status status = Status::kNotRun;
  bool threw_cancelled = false;
  long checkpoints = 0, after_cancel = 0;
  double max_units = 0.0, max_ms = 0.0;
  std::string units_sites, ms_sites, longest;
};

Probed probe_run(const Job& job, long cancel_at) {
  CancelToken token;
  CancelProbe probe(&token, cancel_at);
  Probed p;
  try {
    p.status = job(&token);
  } catch (const Cancelled&) {
    p.threw_cancelled = true;
    p.status = Status::kCancelled;
  }
  probe.finish();
  p.checkpoints = probe.checkpoints();
  p.after_cancel = probe.after_cancel();
  p.max_units = probe.max_gap_units();
  p.max_ms = probe.max_gap_ms();
  p.units_sites = probe.max_gap_units_sites();
  p.ms_sites = probe.max_gap_ms_sites();
  p.longest = probe.longest_intervals(4);
  return p;
}

void report(const std::string& name, const Probed& p) {
  if (std::getenv("LOOPID_CANCEL_REPORT") == nullptr) return;
  std::cout << name << ": " << p.checkpoints << " checkpoints, largest interval " << p.max_units << " units ("
            << p.units_sites << "), " << p.max_ms << " ms (" << p.ms_sites << ")\n  longest: " << p.longest
            << "\n";
}

/// 1, 2, 5, 10, 20, 50, … below `total`, and `total` itself.
std::vector<long> spread(long total) {
  std::vector<long> ks;
  for (long decade = 1; decade <= total; decade *= 10)
    for (long f : {1, 2, 5})
      if (f * decade < total) ks.push_back(f * decade);
  if (total > 0) ks.push_back(total);
  return ks;
}

/// The whole run within the budget between checkpoints, then cancelled at a
/// spread of its checkpoints. `expected` is the uncancelled run's status.
void check_job(const std::string& name, const Job& job, Status expected = Status::kSuccess) {
  const Probed full = probe_run(job, 0);
  report(name, full);
  INFO(name << ": " << full.checkpoints << " checkpoints, largest interval " << full.max_units << " units between "
            << full.units_sites);
  REQUIRE(full.status == expected);
  REQUIRE(full.checkpoints >= 1);
  CHECK(full.max_units <= CancelPoller::kBudget);
  for (long k : spread(full.checkpoints)) {
    const Probed cut = probe_run(job, k);
    INFO("cancelled at checkpoint " << k << " of " << full.checkpoints);
    CHECK(cut.status == Status::kCancelled);
    CHECK(cut.checkpoints == k + cut.after_cancel);
    CHECK(cut.after_cancel <= 1);
  }
}

/// A stable random model of `order` states (complex pairs of radius 0.3–0.95,
/// in a random orthogonal basis), one input and one output, dt = 1.
StateSpace large_prior(int order, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> radius(0.3, 0.95), angle(0.05, 3.0);
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(order, order);
  for (int i = 0; i + 1 < order; i += 2) {
    const double r = radius(rng), a = angle(rng);
    A(i, i) = A(i + 1, i + 1) = r * std::cos(a);
    A(i, i + 1) = r * std::sin(a);
    A(i + 1, i) = -r * std::sin(a);
  }
  if (order % 2 == 1) A(order - 1, order - 1) = radius(rng);
  const Eigen::MatrixXd Q = Eigen::HouseholderQR<Eigen::MatrixXd>(gaussian(order, order, rng)).householderQ();
  StateSpace s;
  s.dt = 1.0;
  s.A = Q * A * Q.transpose();
  s.B = gaussian(order, 1, rng, 1.0 / std::sqrt(static_cast<double>(order)));
  s.C = gaussian(1, order, rng);
  s.D = Eigen::MatrixXd::Zero(1, 1);
  return s;
}

struct Data {
  Dataset ident, valid;
};

Data siso_data(Eigen::Index samples, std::uint64_t seed) {
  ExperimentOptions eo;
  eo.samples = samples;
  Experiment ex = make_experiment(siso_stable(4), eo, seed);
  ex.data.fill_default_names();
  Data d;
  split(ex.data, 0.3, &d.ident, &d.valid);
  return d;
}

}  // namespace

TEST_CASE("every identification method polls within the budget and ends cancelled at any checkpoint",
          "[cancel][identify]") {
  const Data d = siso_data(2000, 41);
  const StateSpace prior = large_prior(40, 7);
  for (Method method : {Method::kOcid, Method::kOkid})
    for (Refinement refine : {Refinement::kOn, Refinement::kOff}) {
      IdentifyOptions io;
      io.method = method;
      io.refine = refine;
      check_job(std::string(to_string(method)) + " refine " + to_string(refine) + " with validation and a prior",
                [&](const CancelToken* c) { return identify(d.ident, &d.valid, io, &prior, nullptr, c).status; });
    }
  IdentifyOptions io;
  check_job("ocid, step responses of the model and the prior",
            [&](const CancelToken* c) { return identify(d.ident, nullptr, io, &prior, nullptr, c).status; });
  check_job("frequency", [&](const CancelToken* c) {
    return identify_frequency_data(d.ident, &d.valid, io, FrequencyOptions(), WelchOptions(), &prior, nullptr, c)
        .result.status;
  });
  check_job("recursive", [&](const CancelToken* c) {
    return identify_recursive(d.ident, &d.valid, io, RecursiveOptions(), &prior, nullptr, c).result.status;
  });
}

TEST_CASE("validation with a large prior polls inside its simulations and fits", "[cancel][validate]") {
  const Data d = siso_data(3000, 43);
  const StateSpace prior = large_prior(300, 11);
  IdentifyOptions io;
  io.refine = Refinement::kOff;
  check_job("ocid with validation and a 300-state prior",
            [&](const CancelToken* c) { return identify(d.ident, &d.valid, io, &prior, nullptr, c).status; });
  check_job("ocid, step responses of a 300-state prior",
            [&](const CancelToken* c) { return identify(d.ident, nullptr, io, &prior, nullptr, c).status; });
}

TEST_CASE("diagnosis polls between and inside its candidate fits", "[cancel][diagnose]") {
  DiagnosisOptions options;
  SECTION("closed loop, the nominal prior") {
    const HiddenCase hc = hidden_case(Cause::kOutputOffset, HiddenPlant::kSisoStable, 5, 1500);
    Dataset ident, valid;
    split(hc.experiment.data, 0.3, &ident, &valid);
    check_job("diagnosis of the nominal prior in closed loop", [&](const CancelToken* c) {
      return diagnose(hc.nominal, "prior", ident, valid, ident.samples(), &hc.controller, nullptr, options, c).status;
    });
  }
  SECTION("open loop, a 40-state prior") {
    const Data d = siso_data(1500, 47);
    const StateSpace prior = large_prior(40, 13);
    check_job("diagnosis of a 40-state prior", [&](const CancelToken* c) {
      return diagnose(prior, "prior", d.ident, d.valid, d.ident.samples(), nullptr, nullptr, options, c).status;
    });
  }
  SECTION("open loop, a 300-state prior, cancelled during its candidates") {
    // The whole diagnosis of this prior takes minutes (every state basis is
    // N products of 300 × 300 matrices); the state basis, the baseline's
    // analyses and the first candidates show the intervals, then it is
    // cancelled.
    const Data d = siso_data(300, 53);
    const StateSpace prior = large_prior(300, 17);
    const Job job = [&](const CancelToken* c) {
      return diagnose(prior, "prior", d.ident, d.valid, d.ident.samples(), nullptr, nullptr, options, c).status;
    };
    const long k = 600;
    const Probed p = probe_run(job, k);
    report("diagnosis of a 300-state prior, cancelled at checkpoint 600", p);
    INFO("largest interval " << p.max_units << " units between " << p.units_sites);
    CHECK(p.threw_cancelled);
    CHECK(p.checkpoints == k + p.after_cancel);
    CHECK(p.after_cancel <= 1);
    CHECK(p.max_units <= CancelPoller::kBudget);
  }
}

TEST_CASE("free responses split into column blocks give the whole products' numbers", "[cancel][simulate]") {
  // 300 states: one product A·A^k is 2.7e7 units, above the budget, so
  // free_responses computes it in two column blocks.
  const StateSpace s = large_prior(300, 19);
  const Eigen::Index samples = 4;
  const std::vector<Eigen::MatrixXd> split_blocks = free_responses(s.A, s.C, samples);
  Eigen::MatrixXd X = Eigen::MatrixXd::Identity(300, 300), next(300, 300);
  for (Eigen::Index k = 0; k < samples; ++k) {
    const Eigen::MatrixXd CX = s.C * X;
    for (Eigen::Index j = 0; j < 300; ++j)
      for (Eigen::Index i = 0; i < CX.rows(); ++i) REQUIRE(split_blocks[j](i, k) == CX(i, j));
    next.noalias() = s.A * X;
    X.swap(next);
  }
}

TEST_CASE("the cancellable pivoted QR gives Eigen's factors and solutions bit for bit", "[cancel]") {
  std::mt19937_64 rng(23);
  for (const auto& [rows, cols, rank] : std::vector<std::tuple<int, int, int>>{
           {40, 7, 7}, {300, 60, 60}, {900, 300, 300}, {500, 80, 55}, {30, 30, 30}, {12, 20, 12}}) {
    // A matrix of the given rank (rank-deficient ones exercise the pivot
    // count and the norm downdates), its columns scaled over decades.
    Eigen::MatrixXd M = gaussian(rows, rank, rng) * gaussian(rank, cols, rng);
    for (int j = 0; j < cols; ++j) M.col(j) *= std::pow(10.0, (j % 7) - 3);
    const Eigen::VectorXd b = gaussian(rows, 1, rng);
    Eigen::ColPivHouseholderQR<Eigen::MatrixXd> eigen_qr(M);
    CancelToken token;
    CancellableQR ours(M, &token);
    eigen_qr.setThreshold(1e-10);
    ours.setThreshold(1e-10);
    INFO(rows << " x " << cols << ", rank " << rank);
    CHECK((ours.matrixQR().array() == eigen_qr.matrixQR().array()).all());
    CHECK((ours.hCoeffs().array() == eigen_qr.hCoeffs().array()).all());
    CHECK((ours.colsPermutation().indices().array() == eigen_qr.colsPermutation().indices().array()).all());
    CHECK(ours.nonzeroPivots() == eigen_qr.nonzeroPivots());
    CHECK(ours.rank() == eigen_qr.rank());
    const Eigen::VectorXd x_ours = ours.solve(b), x_eigen = eigen_qr.solve(b);
    CHECK((x_ours.array() == x_eigen.array()).all());
  }
}

TEST_CASE("a poller checkpoints before the work that would exceed its budget", "[cancel]") {
  CancelToken token;
  CancelProbe probe(&token);
  CancelPoller poller(&token, "test");
  for (int i = 0; i < 10; ++i) poller.work(0.3 * CancelPoller::kBudget);
  probe.finish();
  // 3 steps fit (0.9 of the budget), the 4th starts a new interval: 3 checkpoints for 10 steps.
  CHECK(probe.checkpoints() == 3);
  CHECK(probe.max_gap_units() == Approx(0.9 * CancelPoller::kBudget));
  CHECK(probe.after_cancel() == 0);
}
