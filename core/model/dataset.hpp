#pragma once
/// \file dataset.hpp
/// Sampled experiment data.
///
/// Storage convention (said once, used everywhere in core/): signals are
/// **channel-major**, one row per channel and one column per sample, so
/// `u.col(k)` is the input vector u(k) and each sample is contiguous in memory
/// (Eigen is column-major). Sizes: u is m × N, y is q × N, r is m × N or 0 × N,
/// uf is m × N or 0 × N.
///
/// Feedback convention (docs/math.md): u(k) = r(k) + u_f(k). When r and u are given
/// and u_f is not, `feedback()` returns u − r.

#include <Eigen/Dense>
#include <string>
#include <vector>

namespace loopid {

struct Dataset {
  double dt = 1.0;     ///< sample time [s]
  double t0 = 0.0;     ///< time of the first sample [s]
  Eigen::MatrixXd u;   ///< plant inputs (control signal applied), m × N
  Eigen::MatrixXd y;   ///< measured outputs, q × N
  Eigen::MatrixXd r;   ///< references / excitation, m × N or empty (0 rows)
  Eigen::MatrixXd uf;  ///< measured feedback signal, m × N or empty (0 rows)
  std::vector<std::string> input_names;      ///< m names (u1, ...)
  std::vector<std::string> output_names;     ///< q names
  std::vector<std::string> reference_names;  ///< names of r rows
  std::vector<std::string> feedback_names;   ///< names of uf rows

  Eigen::Index samples() const { return y.cols(); }
  int num_inputs() const { return static_cast<int>(u.rows()); }
  int num_outputs() const { return static_cast<int>(y.rows()); }
  bool has_reference() const { return r.rows() > 0; }
  bool has_feedback() const { return uf.rows() > 0; }

  /// Feedback signal u_f (m × N): the measured one, else u − r, else empty.
  Eigen::MatrixXd feedback() const;
  /// Reference r (m × N): the measured one, else u − u_f, else empty.
  Eigen::MatrixXd reference() const;

  /// Samples [start, start + length). Throws std::invalid_argument when out of range.
  Dataset segment(Eigen::Index start, Eigen::Index length) const;

  /// Throws std::invalid_argument when the channel sizes disagree.
  void check_consistent() const;

  /// Names with defaults filled in (u1.., y1.., r1.., uf1..).
  void fill_default_names();
};

/// Means removed by `detrend`, one entry per channel (empty when absent).
struct DetrendInfo {
  Eigen::VectorXd u_mean, y_mean, r_mean, uf_mean;
};

/// Removes the mean of every channel (offset removal). The means are returned
/// in `info` so results can be mapped back to physical units.
Dataset detrend(const Dataset& data, DetrendInfo* info = nullptr);

/// The channel means `detrend` would remove, without the copy.
DetrendInfo channel_means(const Dataset& data);
/// Applies given means (e.g. those of the identification part) to other data.
Dataset remove_means(const Dataset& data, const DetrendInfo& means);

/// Splits into identification (first 1 − holdout) and validation (last holdout)
/// parts. holdout in (0, 1); throws std::invalid_argument otherwise.
void split(const Dataset& data, double holdout, Dataset* identification, Dataset* validation);

/// The same split without copying the identification part: `data` keeps the
/// first 1 − holdout of its samples, `validation` receives the rest.
void split_in_place(Dataset* data, double holdout, Dataset* validation);

}  // namespace loopid
