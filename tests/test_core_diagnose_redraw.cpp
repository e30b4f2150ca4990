// Diagnosis intervals over fresh noise on fixed broad cases (long mode):
// the spread of each estimate against the σ its interval claims, within a
// case, where the broad board (test_core_diagnose_broad.cpp) sees one draw
// per case. docs/uncertainty.md "Diagnosis intervals" has its figures.

#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <iomanip>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include "support/coverage.hpp"
#include "support/diagnosis_runs.hpp"
#include "support/hidden_effects.hpp"

using namespace loopid;
using namespace loopid::testing;

namespace {

std::string env_or(const char* name, const char* fallback) {
  const char* v = std::getenv(name);
  return v != nullptr ? v : fallback;
}

// One interval entry over the draws of a case.
struct Entry {
  std::vector<double> error, sigma;  ///< estimate − truth, and half-width / 1.96
  int covered = 0;
};

}  // namespace

// LOOPID_REDRAW_CAUSE (a cause name, default periodic_disturbance),
// LOOPID_REDRAW_KIND (a plant kind as the board prints it, default
// "unstable SISO"), LOOPID_REDRAW_SEEDS (the board's seeds, default 50-53),
// LOOPID_REDRAW_DRAWS (noise draws per case, default 16), LOOPID_REDRAW_FIRST
// (the first noise_redraw, default 1000), LOOPID_REDRAW_VERBOSE=1 (each
// draw's estimate, interval and truth). Prints per case and entry the
// spread and mean error in units of the claimed σ (rms over the draws) and
// the coverage; passes when the pooled coverage's Wilson 95 % interval
// reaches [92 %, 98 %].
TEST_CASE("diagnosis intervals over fresh noise on fixed broad cases: long mode", "[.][redraw-long]") {
  const std::string cause_name = env_or("LOOPID_REDRAW_CAUSE", "periodic_disturbance");
  const std::string kind_name = env_or("LOOPID_REDRAW_KIND", "unstable SISO");
  Cause cause = Cause::kNone;
  for (Cause c : all_causes())
    if (cause_name == to_string(c)) cause = c;
  HiddenPlant kind = HiddenPlant::kSisoStable;
  bool kind_found = false;
  for (HiddenPlant k : all_kinds())
    if (kind_name == to_string(k)) {
      kind = k;
      kind_found = true;
    }
  REQUIRE(cause != Cause::kNone);
  REQUIRE(kind_found);
  const int draws = std::atoi(env_or("LOOPID_REDRAW_DRAWS", "16").c_str());
  const std::uint64_t first = std::strtoull(env_or("LOOPID_REDRAW_FIRST", "1000").c_str(), nullptr, 10);
  REQUIRE(draws >= 2);
  REQUIRE(first >= 2);
  const bool verbose = env_or("LOOPID_REDRAW_VERBOSE", "0") != "0";
  int covered = 0, judged = 0, other = 0;
  for (std::uint64_t seed : parse_seeds(env_or("LOOPID_REDRAW_SEEDS", "50-53"))) {
    std::map<std::string, Entry> entries;
    std::string description;
    for (int k = 0; k < draws; ++k) {
      HiddenCase hc;
      try {
        hc = broad_hidden_case({cause}, kind, seed, first + static_cast<std::uint64_t>(k));
      } catch (const std::exception&) {
        continue;  // no well-behaved loop with this draw
      }
      const DiagnosisRun r = run_diagnosis_case(std::move(hc));
      if (description.empty()) description = r.hc.description;
      if (r.dx.findings.empty() || r.dx.findings.front().cause != cause) {
        ++other;  // another top cause: no interval of this cause to judge
        continue;
      }
      const Finding& top = r.dx.findings.front();
      for (const auto& [key, truth] : r.hc.parameters) {
        const auto it = top.parameter_intervals.find(key);
        const auto est = top.parameters.find(key);
        if (it == top.parameter_intervals.end() || est == top.parameters.end()) continue;
        for (size_t i = 0; i < truth.size() && i < est->second.size() && i < it->second.low.size(); ++i) {
          const double lo = it->second.low[i], hi = it->second.high[i];
          if (!std::isfinite(lo) || !std::isfinite(hi)) continue;  // unbounded: no σ to compare
          Entry& e = entries[key + "[" + std::to_string(i) + "] (" + to_string(r.dx.simulation) + ")"];
          e.error.push_back(est->second[i] - truth[i]);
          e.sigma.push_back((hi - lo) / (2 * 1.959963984540054));
          const bool in = lo <= truth[i] && truth[i] <= hi;
          if (verbose)
            std::cout << "    draw " << k << " " << key << "[" << i << "]: " << std::setprecision(6) << est->second[i]
                      << " in [" << lo << ", " << hi << "], truth " << truth[i] << (in ? "" : "  (outside)") << "\n";
          e.covered += in;
          covered += in;
          ++judged;
        }
      }
    }
    std::cout << description.substr(0, description.find("): ") + 1) << "\n";
    for (const auto& [name, e] : entries) {
      const double n = static_cast<double>(e.error.size());
      double mean = 0, s2 = 0;
      for (size_t i = 0; i < e.error.size(); ++i) {
        mean += e.error[i] / n;
        s2 += e.sigma[i] * e.sigma[i] / n;
      }
      double var = 0;
      for (double x : e.error) var += (x - mean) * (x - mean) / std::max(1.0, n - 1);
      const double sigma = std::sqrt(s2);
      std::cout << "  " << name << ": " << e.error.size() << " draws, spread " << std::setprecision(3)
                << std::sqrt(var) / sigma << " σ, mean error " << mean / sigma << " σ, covered " << e.covered << "/"
                << e.error.size() << "\n";
    }
    std::cout << std::flush;
  }
  const auto [low, high] = wilson(covered, judged);
  std::cout << "redraw pooled: " << covered << "/" << judged << " covered, Wilson 95 % [" << std::setprecision(3)
            << 100 * low << ", " << 100 * high << "] %; " << other << " draws named another cause\n";
  REQUIRE(judged > 0);
  CHECK(high >= 0.92);
  CHECK(low <= 0.98);
}
