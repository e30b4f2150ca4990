#pragma once
/// \file format.hpp
/// Internal to core/diagnosis: number formatting of the evidence texts.

#include <Eigen/Dense>
#include <cmath>
#include <sstream>
#include <string>
#include <vector>

namespace loopid::diagnosis {

/// `v` with `prec` significant digits (stream default notation).
inline std::string fmt(double v, int prec = 3) {
  std::ostringstream o;
  o.precision(prec);
  o << v;
  return o.str();
}

/// A frequency in rad/sample as "f Hz" with the sample time dt.
inline std::string hz(double omega, double dt) { return fmt(omega / (2 * M_PI * dt), 4) + " Hz"; }

/// "a, b, c" of the entries (fmt each).
inline std::string vec_list(const Eigen::VectorXd& v) {
  std::ostringstream o;
  for (Eigen::Index i = 0; i < v.size(); ++i) o << (i ? ", " : "") << fmt(v(i));
  return o.str();
}

inline std::vector<double> to_vec(const Eigen::VectorXd& v) {
  return std::vector<double>(v.data(), v.data() + v.size());
}

}  // namespace loopid::diagnosis
