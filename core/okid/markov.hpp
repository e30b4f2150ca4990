#pragma once
/// \file markov.hpp
/// From observer ARX coefficients to Markov parameters (docs/math.md "Recovery" and
/// "OCID"). With α_k = 0, β_k = 0, d_k = 0, c_k = 0 for k > p:
///  - system     Y_0 = D, Y_k = α_k + Σ_{i=1..min(k,p)} β_i Y_{k−i}
///               (recursion (20) of closed-loop-markov-recursions.txt; notes §7.2);
///  - Kalman     Z_k = β_k + Σ_{i=1..min(k−1,p)} β_i Z_{k−i}            ((25); notes §7.3);
///  - controller W_k = d_k + Σ_{i=1..min(k,p)} c_i Y_{k−i}               ((21); Y_0 = D);
///  - controller/Kalman X_k = c_k + Σ_{i=1..min(k−1,p)} c_i Z_{k−i}       ((26)).
/// Expected values: Y_k = C A^{k−1} B, Z_k = C A^{k−1} K, W_k = −F A^{k−1} B,
/// X_k = −F A^{k−1} K (the last only when the rig's estimator is the Kalman filter).

#include <Eigen/Dense>
#include <vector>

#include "core/okid/arx.hpp"

namespace loopid {

struct MarkovParameters {
  /// system[k] = Y_k for k = 0..count (system[0] = D), q×m.
  std::vector<Eigen::MatrixXd> system;
  /// kalman[k] = Z_k for k = 1..count stored at index k (kalman[0] = 0), q×q.
  std::vector<Eigen::MatrixXd> kalman;
  /// controller[k] = W_k at index k (controller[0] = 0), m×m; empty without OCID.
  std::vector<Eigen::MatrixXd> controller;
  /// controller_kalman[k] = X_k at index k, m×q; empty without OCID.
  std::vector<Eigen::MatrixXd> controller_kalman;
  int count() const { return static_cast<int>(system.size()) - 1; }
};

/// Markov parameters from an ARX fit by the recursions above.
///
/// \param arx    a successful `fit_arx` result (its α, β, D and, with the
///               feedback regression, d, c).
/// \param count  the last index k computed (≥ 1); beyond p the recursions
///               extrapolate the ARX (α_k = β_k = d_k = c_k = 0 for k > p).
/// \return Y_0 … Y_count and Z_0 … Z_count (Z_0 = 0), and W, X when the fit
///         has the feedback regression (empty otherwise). No status: the
///         recursion cannot fail, though with an unstable plant the terms
///         beyond p may grow without bound.
/// \throws std::invalid_argument when `arx.status` is not kSuccess or count < 1.
MarkovParameters recover_markov(const ArxResult& arx, int count);

}  // namespace loopid
