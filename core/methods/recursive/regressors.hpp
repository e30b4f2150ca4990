#pragma once
/// \file regressors.hpp
/// Internal to the recursive method (core/methods/recursive/*.cpp): the
/// identifiable subset of the matchable-observable regressors, shared by the
/// estimator and the change-point test. Readers start at core/methods/recursive.hpp.

#include <Eigen/Dense>
#include <vector>

namespace loopid::recursive_detail {

/// Rows of the full φ_i that are free parameters (the identifiable subset; see
/// recursive.hpp): drops (q^l/λ_i) y_j for l ≥ n_j when n_j < n_i, and g_ij when n_j ≤ n_i.
std::vector<Eigen::Index> free_rows(const std::vector<int>& indices, int i, int m, Eigen::Index rows);

/// The free rows of every output's full regressor: `kept[i]` the row numbers
/// in φ_i (`free_rows`), `phi[i]` those rows (d_i × N, in the same order).
struct FreeRegressors {
  std::vector<std::vector<Eigen::Index>> kept;
  std::vector<Eigen::MatrixXd> phi;
  /// Σ d_i: the free parameters over all outputs.
  Eigen::Index parameters() const;
  /// A reduced θ_i (free parameters) in the full layout of φ_i, structural zeros included.
  Eigen::VectorXd scatter(int i, Eigen::Index full_rows, const Eigen::VectorXd& reduced) const;
};
FreeRegressors free_regressors(const std::vector<Eigen::MatrixXd>& full, const std::vector<int>& indices, int m);

}  // namespace loopid::recursive_detail
