// Diagnosis intervals on broad hidden cases where each of two mechanisms
// was once wrong (the coverage over the family is the broad board's,
// test_core_diagnose_broad.cpp; these keep the two causes found there):
//
// 1. Delay sets from the profile: per input, the cost minimised over the
//    other inputs' delays. Held at their best, the 3×2 plant of seed 10 got
//    the sets {9} × {1} for the truth (8, 2).
// 2. The change search scans the whole record on the whitened excess: on a
//    weak change (strength 0.07) of a 2×2 record with a rank-1 B, seed 3,
//    the plain grids chose sample 1696, 191 from the truth 1887; the whitened
//    excess is 38 noise variances lower near 1875. The estimate must lie in
//    the truth's basin: within 100 samples (the two basins' minima are 180
//    apart; the whitened optimum was found at 1835, its set reaching 1881).
// 3. A missing mode the process noise excites (it rings with the noise): on
//    the 2×2 plants of seeds 97 and 98 the plain simulation-error estimate
//    is biased under feedback (damping 0.052 for 0.012, 0.070 for 0.028),
//    the fixed-filter whitened refit creeps toward the consistent estimate
//    and was rejected anyway (it simulates the data worse than the
//    baseline, as the true model does). The final estimate minimises the
//    prediction-error criterion: the damping within 30 % of the truth, and
//    the frequency and damping inside their intervals.
// 4. The same mode with fresh noise: the plain cost's best seed sat in the
//    wrong basin, and the final estimate now starts from every seed's
//    distinct optimum.
// (The difference steps of the continuous parameters, core/diagnosis/
// intervals.hpp linear_step, have their own families in
// test_core_difference_step.cpp.)

#include <catch2/catch.hpp>
#include <cmath>
#include <cstdint>

#include "support/diagnosis_runs.hpp"

using namespace loopid;
using namespace loopid::testing;

TEST_CASE("diagnosis intervals: a delay set is the profile over the other inputs' delays", "[diagnose][broad]") {
  const DiagnosisRun r = run_diagnosis_case(broad_hidden_case({Cause::kInputDelay}, HiddenPlant::kMimo3x2, 10));
  INFO(summary(r));
  REQUIRE_FALSE(r.dx.findings.empty());
  const Finding& top = r.dx.findings.front();
  REQUIRE(top.cause == Cause::kInputDelay);
  const std::vector<double>& truth = r.hc.parameters.at("samples");
  const ParameterInterval& in = top.parameter_intervals.at("samples");
  REQUIRE(in.low.size() == truth.size());
  for (size_t j = 0; j < truth.size(); ++j) {
    INFO("input " << j << ": truth " << truth[j] << ", set [" << in.low[j] << ", " << in.high[j] << "]");
    CHECK(in.low[j] <= truth[j]);
    CHECK(truth[j] <= in.high[j]);
  }
}

TEST_CASE("diagnosis intervals: a weak change is found in the whitened cost's basin", "[diagnose][broad]") {
  const DiagnosisRun r = run_diagnosis_case(broad_hidden_case({Cause::kTimeVariation}, HiddenPlant::kMimoDeficient, 3));
  INFO(summary(r));
  REQUIRE_FALSE(r.dx.findings.empty());
  const Finding& top = r.dx.findings.front();
  REQUIRE(top.cause == Cause::kTimeVariation);
  const double truth = r.hc.parameters.at("change_sample").at(0);
  const double est = top.parameters.at("change_sample").at(0);
  INFO("change sample " << est << ", truth " << truth);
  CHECK(std::abs(est - truth) <= 100);
}

TEST_CASE("diagnosis intervals: a missing mode the noise excites has its prediction-error estimate",
          "[diagnose][broad]") {
  for (std::uint64_t seed : {97u, 98u}) {
    const DiagnosisRun r = run_diagnosis_case(broad_hidden_case({Cause::kMissingMode}, HiddenPlant::kMimo, seed));
    INFO(summary(r));
    REQUIRE_FALSE(r.dx.findings.empty());
    const Finding& top = r.dx.findings.front();
    REQUIRE(top.cause == Cause::kMissingMode);
    for (const char* key : {"frequency_hz", "damping_ratio"}) {
      const double truth = r.hc.parameters.at(key).at(0), est = top.parameters.at(key).at(0);
      const ParameterInterval& in = top.parameter_intervals.at(key);
      INFO(key << ": truth " << truth << ", estimate " << est << ", interval [" << in.low[0] << ", " << in.high[0]
                << "]");
      CHECK(std::abs(est - truth) <= 0.3 * truth);
      CHECK(in.low[0] <= truth);
      CHECK(truth <= in.high[0]);
    }
  }
}

TEST_CASE("diagnosis intervals: a missing mode's final estimate is the least criterion over its seeds' optima",
          "[diagnose][broad]") {
  // Seed 98 with fresh noise (noise draw 1001): the plain cost's best seed
  // ends at a near-undamped 42.2 Hz mode (the closed loop's resonance) for
  // the true 39.0 Hz, ζ 0.028; the final estimate from every seed's
  // distinct optimum reaches 38.9 Hz, ζ 0.027 (its prediction-error
  // criterion N log det lower by 57). The frequency within 2 % (the 42 Hz
  // basin is 8 % off) and both inside their intervals.
  const DiagnosisRun r = run_diagnosis_case(broad_hidden_case({Cause::kMissingMode}, HiddenPlant::kMimo, 98, 1001));
  INFO(summary(r));
  REQUIRE_FALSE(r.dx.findings.empty());
  const Finding& top = r.dx.findings.front();
  REQUIRE(top.cause == Cause::kMissingMode);
  const double f = r.hc.parameters.at("frequency_hz").at(0);
  CHECK(std::abs(top.parameters.at("frequency_hz").at(0) - f) <= 0.02 * f);
  for (const char* key : {"frequency_hz", "damping_ratio"}) {
    const double truth = r.hc.parameters.at(key).at(0);
    const ParameterInterval& in = top.parameter_intervals.at(key);
    INFO(key << ": truth " << truth << ", estimate " << top.parameters.at(key).at(0) << ", interval [" << in.low[0]
              << ", " << in.high[0] << "]");
    CHECK(in.low[0] <= truth);
    CHECK(truth <= in.high[0]);
  }
}
