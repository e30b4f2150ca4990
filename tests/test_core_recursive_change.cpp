// Tracking a plant change on noisy closed-loop families (core/methods/recursive.hpp):
// the θ trajectory of the Kalman filter with memory T, and the change-point
// search of `detect_parameter_change`, on seeded random plants that change
// their input gain mid-record while the controller keeps its nominal design.
//
// Members (lt::closed_loop_family, shared with test_core_recursive.cpp): SISO
// and 2×2, stable, one unstable real pole, one unstable pair, and a 2×2 plant
// whose B has rank 1. A seed fixes the case: order
// 2 + seed mod 4, damping ratios log-uniform in [0.005, 0.3], process =
// measurement noise uniform in [0.005, 0.05], 8000 samples, the change at a
// sample uniform in [3000, 5000], B scaled by s log-uniform in [1.1, 2]
// or its inverse (a 9–50 % gain step), memory T = 400. A draw whose changed
// loop is unstable under the nominal controller (or that has no stabilising
// design) is skipped and counted; on the unstable plants that is up to half
// of the draws (a gain step down loses the loop).
//
// Criteria, per case:
//  - tracked: 4 T after the change the trajectory is within 35 % of the
//    step of the new parameters, d(θ(c + 4T), θ̄_after) ≤
//    max(0.35 d(θ̄_before, θ̄_after), 3 σ) (σ below), where θ̄_before is the trajectory's mean
//    over the T samples before the change, θ̄_after its mean over the last
//    T samples (≥ 3000 − T samples after the change), and d the RMS
//    difference of the one-step predictions φ_i(k)ᵀθ_i the two parameter
//    vectors make over the record (each output relative to its RMS). In that
//    metric θ is compared where the data determine it: a weakly excited
//    direction of θ (on an order-3 SISO plant it wanders by more than the
//    step itself) converges at its own rate, which no memory length bounds.
//    The forgetting leaves e^{-4} ≈ 2 % of the step after 4 T; the rest of
//    the bound is the filter's tracking noise. Where that noise itself is a
//    sizeable part of a small step (the barely visible changes at the
//    heaviest noise), the bound is 3 σ instead, σ the RMS of
//    d(θ(k), θ̄_before) over the T samples before the change:
//    the trajectory can only be required to have reached the new parameters
//    to within its own stationary fluctuation. With the stage-1 instruments
//    of the whole record in the filter (before tracking_instruments) 4 of
//    100 records were still 0.38–0.79 of the step away after 4 T, with
//    single-sample deviations before the change of 0.001–0.06 of it;
//  - found: `detect_parameter_change` reports a change (p below its 1e-3
//    level) within T samples of the true change sample.

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <cstdlib>
#include <iostream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "core/methods/recursive.hpp"
#include "core/methods/recursive/regressors.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::StateSpace;
using loopid::Status;

namespace {

constexpr double kMemory = 400.0;
constexpr double kTrackTolerance = 0.35;
constexpr double kNoiseMultiple = 3.0;

struct ChangeOutcome {
  bool ran = false;
  bool tracked = false, found = false;
  double track_ratio = 0.0;       ///< d(θ(c + 4T), θ̄_after) / d(θ̄_before, θ̄_after)
  double noise_ratio = 0.0;       ///< the tracking noise before the change over the same step
  Eigen::Index found_error = -1;  ///< |ĉ − c| (−1: none reported)
  std::string line;
};

ChangeOutcome run_change_case(const lt::FamilyMember& f, std::uint64_t seed) {
  std::seed_seq seq{seed, std::uint64_t{0xc4a6e}};
  std::mt19937_64 rng(seq);
  const lt::PlantOptions po = lt::family_plant(f, 2 + static_cast<int>(seed % 4));
  lt::ExperimentOptions eo;
  eo.samples = 8000;
  eo.process_noise = eo.measurement_noise = std::uniform_real_distribution<double>(0.005, 0.05)(rng);
  const Eigen::Index c = std::uniform_int_distribution<Eigen::Index>(3000, 5000)(rng);
  double s = std::exp(std::uniform_real_distribution<double>(std::log(1.1), std::log(2.0))(rng));
  if (std::bernoulli_distribution(0.5)(rng)) s = 1.0 / s;
  ChangeOutcome out;
  lt::Experiment ex;
  try {
    const StateSpace P = lt::random_plant(po, rng);
    StateSpace P2 = P;
    P2.B *= s;
    eo.change_sample = c;
    eo.changed_plant = P2;
    ex = lt::run_closed_loop(P, eo, seed);
    // The nominal controller on the changed plant: the loop [[A, −B₂F], [LC, A − BF − LC]].
    const Eigen::Index n = P.order();
    Eigen::MatrixXd M(2 * n, 2 * n);
    M << P.A, -P2.B * ex.truth.plant.F, ex.truth.L * P.C, P.A - P.B * ex.truth.plant.F - ex.truth.L * P.C;
    if (lt::spectral_radius(M) >= 0.999 || !ex.data.y.allFinite()) return out;
  } catch (const std::runtime_error&) {
    return out;  // no stabilising design for this draw
  }
  out.ran = true;
  loopid::RecursiveOptions o;
  o.order = po.order;
  o.memory = kMemory;
  const loopid::RecursiveResult r = loopid::recursive_estimate(ex.data, o);
  std::ostringstream line;
  line << f.name << " seed " << seed << ": n " << po.order << ", noise " << eo.process_noise << ", B x " << s
       << " at " << c;
  if (r.status != Status::kSuccess) {
    line << " | recursive_estimate failed: " << r.message;
    out.line = line.str();
    return out;
  }
  const Eigen::MatrixXd& th = r.theta_trajectory;
  const auto col = [&](Eigen::Index sample) { return sample - r.first_sample; };
  const Eigen::Index T = static_cast<Eigen::Index>(kMemory), last = r.first_sample + th.cols();
  const Eigen::VectorXd before = th.middleCols(col(c - T), T).rowwise().mean();
  const Eigen::VectorXd after = th.middleCols(col(last - T), T).rowwise().mean();
  const Eigen::VectorXd at = th.col(col(c + 4 * T));
  // The estimator's own free regressors (detrended data, with the offset row).
  const Eigen::MatrixXd u = ex.data.u.colwise() - ex.data.u.rowwise().mean();
  const Eigen::MatrixXd y = ex.data.y.colwise() - ex.data.y.rowwise().mean();
  const auto full = loopid::matchable_observable_regressors(u, y, r.observability_indices, r.alpha_poles, true);
  const auto reg = loopid::recursive_detail::free_regressors(full, r.observability_indices, f.outputs);
  REQUIRE(reg.parameters() == th.rows());
  const auto distance = [&](const Eigen::VectorXd& a, const Eigen::VectorXd& b) {
    double s2 = 0.0;
    Eigen::Index at_row = 0;
    for (int i = 0; i < f.outputs; ++i) {
      const Eigen::MatrixXd& phi = reg.phi[static_cast<std::size_t>(i)];
      const Eigen::VectorXd d = a.segment(at_row, phi.rows()) - b.segment(at_row, phi.rows());
      at_row += phi.rows();
      const Eigen::MatrixXd seg = phi.rightCols(phi.cols() - r.first_sample);
      s2 += (seg.transpose() * d).squaredNorm() / y.row(i).tail(seg.cols()).squaredNorm();
    }
    return std::sqrt(s2 / f.outputs);
  };
  const double step = distance(before, after);
  // The filter's stationary tracking noise: RMS distance from θ̄_before over
  // the memory before the change (every 10th sample).
  double s2 = 0.0;
  int count = 0;
  for (Eigen::Index k = c - T; k < c; k += 10, ++count) s2 += std::pow(distance(th.col(col(k)), before), 2);
  const double noise_floor = std::sqrt(s2 / std::max(1, count));
  out.track_ratio = step > 0 ? distance(at, after) / step : std::numeric_limits<double>::infinity();
  out.noise_ratio = step > 0 ? noise_floor / step : std::numeric_limits<double>::infinity();
  out.tracked = out.track_ratio <= std::max(kTrackTolerance, kNoiseMultiple * out.noise_ratio);
  const loopid::ParameterChange pc = loopid::detect_parameter_change(ex.data, o, r);
  if (pc.detected) out.found_error = std::abs(pc.change_sample - c);
  out.found = pc.detected && out.found_error <= T;
  line << " | tracking ratio " << out.track_ratio << " (step " << step << ", tracking noise " << out.noise_ratio
       << " of it; at c + T, 2T, min(8T, end): "
       << distance(th.col(col(c + T)), after) / step << ", " << distance(th.col(col(c + 2 * T)), after) / step
       << ", " << distance(th.col(col(std::min(c + 8 * T, last - 1))), after) / step << "; before the change "
       << distance(th.col(col(c - T / 2)), before) / step << "), change "
       << (pc.detected ? "found at " + std::to_string(pc.change_sample) : std::string("not found")) << " (p "
       << pc.p_value << ")";
  out.line = line.str();
  return out;
}

}  // namespace

TEST_CASE("Plant changes in noisy closed loop: tracked within 4 memory lengths and found within one",
          "[recursive][change]") {
  int ran = 0, skipped = 0;
  for (const lt::FamilyMember& f : lt::closed_loop_family())
    for (std::uint64_t seed = 0; seed < 3; ++seed) {
      const ChangeOutcome o = run_change_case(f, seed);
      if (!o.ran) {
        ++skipped;
        continue;
      }
      ++ran;
      INFO(o.line);
      CHECK(o.tracked);
      CHECK(o.found);
    }
  INFO(skipped << " draws skipped (changed loop unstable or no design)");
  // Most draws run (a design failure must not silently empty the family).
  CHECK(ran >= 14);
}

TEST_CASE("Plant changes, long mode (LOOPID_LONG=1): pass rates and worst cases per member",
          "[recursive][change][long]") {
  const char* env = std::getenv("LOOPID_LONG");
  if (env == nullptr || std::string(env) != "1") return;
  int seeds = 50;
  if (const char* s = std::getenv("LOOPID_LONG_SEEDS")) seeds = std::max(1, std::atoi(s));
  std::ostringstream report;
  report << "recursive change families, seeds 0.." << seeds - 1 << " per member (T = " << kMemory << "):";
  for (const lt::FamilyMember& f : lt::closed_loop_family()) {
    int ran = 0, tracked = 0, found = 0, skipped = 0, noise_limited = 0;
    double worst_ratio = 0.0, worst_noise = 0.0;
    Eigen::Index worst_found = 0;
    std::string misses;
    for (std::uint64_t seed = 0; seed < static_cast<std::uint64_t>(seeds); ++seed) {
      const ChangeOutcome o = run_change_case(f, seed);
      if (!o.ran) {
        ++skipped;
        continue;
      }
      ++ran;
      tracked += o.tracked;
      noise_limited += kNoiseMultiple * o.noise_ratio > kTrackTolerance;
      found += o.found;
      worst_ratio = std::max(worst_ratio, o.track_ratio);
      worst_noise = std::max(worst_noise, o.noise_ratio);
      worst_found = std::max(worst_found, o.found_error < 0 ? Eigen::Index{999999} : o.found_error);
      if (!o.tracked || !o.found) misses += "\n    miss: " + o.line;
    }
    // Every record was tracked and found in the measured run (docs/methods.md);
    // at least 95 % must be, and at least a third of the draws must run.
    CHECK(tracked >= 0.95 * ran);
    CHECK(found >= 0.95 * ran);
    CHECK(ran >= seeds / 3);
    report << "\n  " << f.name << ": tracked " << tracked << "/" << ran << " (" << noise_limited
           << " judged by the noise bound), found " << found << "/" << ran
           << " (" << skipped << " skipped); worst tracking ratio " << worst_ratio << " (largest tracking noise "
           << worst_noise << " of the step), worst |c^ - c| "
           << worst_found << misses;
  }
  std::cout << report.str() << std::endl;
}
