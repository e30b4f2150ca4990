#pragma once
/// \file pivoted_qr.hpp
/// Column-pivoted Householder QR with cancellation checkpoints: Eigen's
/// ColPivHouseholderQR (Householder reflections with column pivoting by the
/// largest remaining norm, LAPACK xGEQPF's norm downdates), the same
/// arithmetic step by step, with the token polled between the Householder
/// steps. A least squares of an initial state over a long record (N·q rows,
/// n columns) costs O(N·q·n²): for a prior of hundreds of states it is the
/// longest single step of a validation or of a diagnosis evaluation, which
/// the plain decomposition runs without a checkpoint. The solve, rank and
/// threshold are ColPivHouseholderQR's own.

#include <Eigen/Dense>

#include "core/model/status.hpp"

namespace loopid {

class CancellableQR : public Eigen::ColPivHouseholderQR<Eigen::MatrixXd> {
 public:
  /// Decomposes `matrix`, polling `cancel` (may be null) between the
  /// Householder steps (throws Cancelled when it is set).
  CancellableQR(const Eigen::MatrixXd& matrix, const CancelToken* cancel);
};

}  // namespace loopid
