#pragma once
/// \file coverage.hpp
/// Coverage runs of the model uncertainty (core/okid/uncertainty.hpp): a
/// seeded closed-loop experiment from a family, identified with the default
/// options, and for each true quantity whether the 95 % interval of the
/// identified model contains it. Identified modes are matched to the true
/// ones by the minimum-distance assignment of their eigenvalues (one entry
/// per complex pair or real pole).

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "core/okid/identify.hpp"
#include "support/closed_loop.hpp"

namespace loopid::testing {

/// A coverage family: SISO or 2×2, stable or with an unstable real pole,
/// white (innovations form, small K) or coloured noise (the standard form
/// with process noise dominant: the output noise takes the plant's
/// dynamics), record lengths log-uniform in [min_samples, max_samples].
struct CoverageFamily {
  std::string name;
  int outputs = 1;
  bool unstable = false;
  bool coloured = false;
  long min_samples = 2000, max_samples = 50000;
};
const std::vector<CoverageFamily>& coverage_families();

/// The quantities judged.
struct CoverageCount {
  int judged = 0, covered = 0;
  /// Intervals of infinite width (the quantity moves along a direction the
  /// data do not determine): not judged, counted apart.
  int undetermined = 0;
};

struct CoverageRun {
  bool identified = false;     ///< identify succeeded with an uncertainty section
  bool order_right = false;    ///< the identified order equals the true one
  std::string note;            ///< what failed, or the run's description
  long samples = 0;
  /// Quantity → counts: frequency_hz, damping_ratio, dc_gain, frf_magnitude.
  std::map<std::string, CoverageCount> counts;
  /// The largest |estimate − truth| / std over the judged quantities, and which.
  double worst_z = 0.0;
  std::string worst;
};

/// The seeded closed-loop experiment of `family` that `coverage_run` uses
/// (its noise level, std relative to the excitation, into `snr`).
Experiment coverage_experiment(const CoverageFamily& family, std::uint64_t seed, double* snr = nullptr);

/// One run with the default options but `refine` (off: the intervals are the
/// ERA model's bootstrap ones) and `method` (kRecursive and kFrequency by
/// their own pipelines, core/methods/; the frequency method on the time data).
CoverageRun coverage_run(const CoverageFamily& family, std::uint64_t seed, Refinement refine = Refinement::kAuto,
                         Method method = Method::kAuto);

/// One run of the frequency method on FRF data alone: a stable plant of the
/// coverage families (SISO or 2×2), its FRF at 100–400 log-spaced
/// frequencies with complex Gaussian relative errors of 0.3–10 %, fitted at
/// the true order; its intervals judged as `coverage_run`'s.
CoverageRun frf_coverage_run(int outputs, std::uint64_t seed);

/// The Wilson score interval of k successes in n at 95 % ({0, 1} for n = 0).
std::pair<double, double> wilson(int k, int n);

}  // namespace loopid::testing
