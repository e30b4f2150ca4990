#include "api/series_json.hpp"

#include <algorithm>
#include <cmath>

#include "api/model_json.hpp"

namespace loopid::api {

using nlohmann::json;

Decimation decimate(Eigen::Index samples, int max_points) {
  Decimation d;
  d.samples = std::max<Eigen::Index>(0, samples);
  const Eigen::Index points = std::max(2, max_points);
  if (d.samples > points) d.bucket = (2 * d.samples + points - 1) / points;
  return d;
}

json decimated_times(const Decimation& d, double t0, double dt) {
  json t = json::array();
  auto at = [&](Eigen::Index k) { return number_json(t0 + static_cast<double>(k) * dt); };
  if (!d.envelope()) {
    for (Eigen::Index k = 0; k < d.samples; ++k) t.push_back(at(k));
    return t;
  }
  for (Eigen::Index b = 0; b < d.samples; b += d.bucket) {
    t.push_back(at(b));
    t.push_back(at(std::min(d.samples - 1, b + d.bucket / 2)));
  }
  return t;
}

json decimated_traces(const Eigen::MatrixXd& M, const Decimation& d, const Eigen::VectorXd& offset) {
  json rows = json::array();
  for (Eigen::Index i = 0; i < M.rows(); ++i) {
    const double add = i < offset.size() ? offset(i) : 0.0;
    json row = json::array();
    const Eigen::Index n = std::min(d.samples, M.cols());
    if (!d.envelope()) {
      for (Eigen::Index k = 0; k < d.samples; ++k) row.push_back(k < n ? number_json(M(i, k) + add) : json(nullptr));
    } else {
      for (Eigen::Index b = 0; b < d.samples; b += d.bucket) {
        Eigen::Index lo = -1, hi = -1;
        for (Eigen::Index k = b; k < std::min(n, b + d.bucket); ++k) {
          if (!std::isfinite(M(i, k))) continue;
          if (lo < 0 || M(i, k) < M(i, lo)) lo = k;
          if (hi < 0 || M(i, k) > M(i, hi)) hi = k;
        }
        if (lo < 0) {
          row.push_back(nullptr);
          row.push_back(nullptr);
          continue;
        }
        const Eigen::Index first = std::min(lo, hi), second = std::max(lo, hi);
        row.push_back(number_json(M(i, first) + add));
        row.push_back(number_json(M(i, second) + add));
      }
    }
    rows.push_back(std::move(row));
  }
  return rows;
}

void describe_decimation(const Decimation& d, json* j) {
  (*j)["decimation"] = d.bucket;
  (*j)["envelope"] = d.envelope() ? "min_max" : "none";
}

}  // namespace loopid::api
