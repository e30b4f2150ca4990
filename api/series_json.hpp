#pragma once
/// \file series_json.hpp
/// Time series of the result for display (validation traces, the diagnosis's
/// simulations and residuals): at most `max_points` points per trace. A trace
/// longer than that is cut into buckets of `bucket` samples, and each bucket
/// gives two points, its minimum and its maximum in the order they occur,
/// at the bucket's first and middle sample times (`envelope: "min_max"`), so
/// the peaks a stride would skip stay in the plot.

#include <Eigen/Dense>
#include <nlohmann/json.hpp>
#include <vector>

namespace loopid::api {

struct Decimation {
  Eigen::Index samples = 0;  ///< of the full traces
  Eigen::Index bucket = 1;   ///< samples per bucket (1: every sample, no envelope)
  bool envelope() const { return bucket > 1; }
};

/// The decimation of `samples` samples to at most `max_points` points.
Decimation decimate(Eigen::Index samples, int max_points);

/// The time axis: t0 + k·dt at every kept point.
nlohmann::json decimated_times(const Decimation& d, double t0, double dt);

/// The rows of M (plus offset(i) on row i when offset is sized) at the kept
/// points: each bucket's minimum and maximum in sample order. Non-finite
/// samples are skipped within a bucket (null when a bucket has none).
nlohmann::json decimated_traces(const Eigen::MatrixXd& M, const Decimation& d,
                                const Eigen::VectorXd& offset = Eigen::VectorXd());

/// The fields `decimation` (samples per bucket) and `envelope` ("min_max" or
/// "none") into `j`.
void describe_decimation(const Decimation& d, nlohmann::json* j);

}  // namespace loopid::api
