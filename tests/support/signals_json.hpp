#pragma once
/// \file signals_json.hpp
/// The JSON dataset form {"dt", "signals": {"r1", "u1", "y1", ...}} of a
/// dataset (tests that submit data to api::parse_job_spec).

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/model/dataset.hpp"

namespace loopid::testing {

inline nlohmann::json signals_json(const Dataset& d) {
  nlohmann::json j;
  j["dt"] = d.dt;
  auto put = [&](const Eigen::MatrixXd& M, const char* prefix) {
    for (Eigen::Index i = 0; i < M.rows(); ++i) {
      std::vector<double> v(static_cast<std::size_t>(M.cols()));
      for (Eigen::Index k = 0; k < M.cols(); ++k) v[static_cast<std::size_t>(k)] = M(i, k);
      j["signals"][prefix + std::to_string(i + 1)] = v;
    }
  };
  put(d.r, "r");
  put(d.u, "u");
  put(d.y, "y");
  return j;
}

}  // namespace loopid::testing
