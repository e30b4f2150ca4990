// CancellableQR (core/model/pivoted_qr.hpp). The decomposition follows
// Eigen 3.4's ColPivHouseholderQR::computeInPlace (Eigen/src/QR/
// ColPivHouseholderQR.h, MPL-2.0, https://eigen.tuxfamily.org) statement
// by statement, so the factors are bit for bit Eigen's
// (tests/test_core_cancel.cpp compares them); only the checkpoints are added.

#include "core/model/pivoted_qr.hpp"

#include <cmath>
#include <utility>

namespace loopid {

CancellableQR::CancellableQR(const Eigen::MatrixXd& matrix, const CancelToken* cancel)
    : Eigen::ColPivHouseholderQR<Eigen::MatrixXd>(matrix.rows(), matrix.cols()) {
  using Eigen::Index;
  using Real = double;
  using PermIndexType = PermutationType::StorageIndex;
  m_qr = matrix;
  const Index rows = m_qr.rows(), cols = m_qr.cols(), size = m_qr.diagonalSize();
  m_hCoeffs.resize(size);
  m_temp.resize(cols);
  m_colsTranspositions.resize(cols);
  Index number_of_transpositions = 0;
  m_colNormsUpdated.resize(cols);
  m_colNormsDirect.resize(cols);
  for (Index k = 0; k < cols; ++k) {
    m_colNormsDirect.coeffRef(k) = m_qr.col(k).norm();
    m_colNormsUpdated.coeffRef(k) = m_colNormsDirect.coeffRef(k);
  }
  const Real threshold_helper =
      Eigen::numext::abs2<Real>(m_colNormsUpdated.maxCoeff() * Eigen::NumTraits<Real>::epsilon()) / Real(rows);
  const Real norm_downdate_threshold = Eigen::numext::sqrt(Eigen::NumTraits<Real>::epsilon());
  m_nonzero_pivots = size;
  m_maxpivot = Real(0);
  CancelPoller poller(cancel, "pivoted QR");
  for (Index k = 0; k < size; ++k) {
    // The reflection of the trailing (rows − k) × (cols − k) block: two
    // memory-bound passes over it (three units per multiply-add: measured
    // about a third of a matrix product's rate).
    poller.work(6.0 * static_cast<double>((rows - k) * (cols - k)));
    Index biggest_col_index;
    const Real biggest_col_sq_norm = Eigen::numext::abs2(m_colNormsUpdated.tail(cols - k).maxCoeff(&biggest_col_index));
    biggest_col_index += k;
    if (m_nonzero_pivots == size && biggest_col_sq_norm < threshold_helper * Real(rows - k)) m_nonzero_pivots = k;
    m_colsTranspositions.coeffRef(k) = biggest_col_index;
    if (k != biggest_col_index) {
      m_qr.col(k).swap(m_qr.col(biggest_col_index));
      std::swap(m_colNormsUpdated.coeffRef(k), m_colNormsUpdated.coeffRef(biggest_col_index));
      std::swap(m_colNormsDirect.coeffRef(k), m_colNormsDirect.coeffRef(biggest_col_index));
      ++number_of_transpositions;
    }
    Real beta;
    m_qr.col(k).tail(rows - k).makeHouseholderInPlace(m_hCoeffs.coeffRef(k), beta);
    m_qr.coeffRef(k, k) = beta;
    if (std::abs(beta) > m_maxpivot) m_maxpivot = std::abs(beta);
    m_qr.bottomRightCorner(rows - k, cols - k - 1)
        .applyHouseholderOnTheLeft(m_qr.col(k).tail(rows - k - 1), m_hCoeffs.coeffRef(k), &m_temp.coeffRef(k + 1));
    for (Index j = k + 1; j < cols; ++j) {
      if (m_colNormsUpdated.coeffRef(j) != Real(0)) {
        Real temp = std::abs(m_qr.coeffRef(k, j)) / m_colNormsUpdated.coeffRef(j);
        temp = (Real(1) + temp) * (Real(1) - temp);
        temp = temp < Real(0) ? Real(0) : temp;
        const Real temp2 =
            temp * Eigen::numext::abs2<Real>(m_colNormsUpdated.coeffRef(j) / m_colNormsDirect.coeffRef(j));
        if (temp2 <= norm_downdate_threshold) {
          m_colNormsDirect.coeffRef(j) = m_qr.col(j).tail(rows - k - 1).norm();
          m_colNormsUpdated.coeffRef(j) = m_colNormsDirect.coeffRef(j);
        } else {
          m_colNormsUpdated.coeffRef(j) *= Eigen::numext::sqrt(temp);
        }
      }
    }
  }
  m_colsPermutation.setIdentity(PermIndexType(cols));
  for (PermIndexType k = 0; k < size; ++k)
    m_colsPermutation.applyTranspositionOnTheRight(k, PermIndexType(m_colsTranspositions.coeff(k)));
  m_det_pq = (number_of_transpositions % 2) ? -1 : 1;
  m_isInitialized = true;
}

}  // namespace loopid
