#pragma once
/// \file matchers.hpp
/// Matrix comparison for Catch2 tests, in the spirit of Drake's CompareMatrices:
///
///   REQUIRE_THAT(A, IsApprox(B, 1e-8));                       // relative (default)
///   REQUIRE_THAT(A, IsApprox(B, 1e-12, CompareType::kAbsolute));
///   CHECK(compare_matrices(A, B, 1e-8));                       // prints both on failure
///
/// and two helpers for the quantities the identification tests compare:
///  - `markov_relative_error`: max over k of ‖Ĝ_k − G_k‖_F divided by the peak
///    max_k ‖G_k‖_F of the true sequence (normalising each k by its own size is
///    meaningless once a stable sequence has decayed to round-off);
///  - `spectrum_distance`: the optimal (bottleneck) matching of two eigenvalue
///    sets, i.e. the smallest d such that a one-to-one pairing with every
///    |λ̂_i − λ_π(i)| ≤ d exists.
///
/// NaN handling: a NaN (or ±inf) entry matches only the same non-finite value
/// in the other matrix; a NaN against a finite number fails the comparison.

#include <catch2/catch.hpp>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <complex>
#include <functional>
#include <iomanip>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

namespace loopid {
namespace testing {

enum class CompareType {
  /// |a_ij − b_ij| ≤ tol for every entry.
  kAbsolute,
  /// |a_ij − b_ij| ≤ tol · max(|a_ij|, |b_ij|, 1): relative for entries larger
  /// than one, absolute for small ones (Drake's `relative` with a unit floor).
  kRelative,
  /// max|a − b| ≤ tol · max(max|b|, tiny): relative to the size of the
  /// reference matrix as a whole (suits matrices whose entries span decades).
  kNormRelative,
};

inline const char* to_string(CompareType type) {
  switch (type) {
    case CompareType::kAbsolute: return "absolute";
    case CompareType::kRelative: return "relative";
    case CompareType::kNormRelative: return "norm-relative";
  }
  return "?";
}

/// Result of a comparison: converts to bool, carries a readable message.
struct ComparisonResult {
  bool ok = false;
  std::string message;
  double worst = 0.0;  ///< the worst scaled error found (≤ tol when ok)
  explicit operator bool() const { return ok; }
};

inline std::string format_matrix(const Eigen::MatrixXd& m) {
  std::ostringstream os;
  os << std::setprecision(12);
  os << "[" << m.rows() << "x" << m.cols() << "]\n";
  if (m.size() <= 400) {
    os << m;
  } else {
    os << m.topLeftCorner(std::min<Eigen::Index>(m.rows(), 10), std::min<Eigen::Index>(m.cols(), 10))
       << "\n... (" << m.size() << " entries, showing the top-left corner)";
  }
  return os.str();
}

inline bool same_nonfinite(double a, double b) {
  if (std::isnan(a) && std::isnan(b)) return true;
  if (std::isinf(a) && std::isinf(b) && (a > 0) == (b > 0)) return true;
  return false;
}

/// Compares two real matrices entry by entry. Sizes must agree.
inline ComparisonResult compare_matrices(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b, double tol,
                                         CompareType type = CompareType::kRelative) {
  ComparisonResult result;
  std::ostringstream os;
  os << std::setprecision(6);
  if (a.rows() != b.rows() || a.cols() != b.cols()) {
    os << "size mismatch: " << a.rows() << "x" << a.cols() << " vs " << b.rows() << "x" << b.cols() << "\n"
       << "actual:\n" << format_matrix(a) << "\nexpected:\n" << format_matrix(b);
    result.message = os.str();
    result.worst = std::numeric_limits<double>::infinity();
    return result;
  }
  double ref_scale = 0.0;
  if (type == CompareType::kNormRelative) {
    for (Eigen::Index j = 0; j < b.cols(); ++j)
      for (Eigen::Index i = 0; i < b.rows(); ++i)
        if (std::isfinite(b(i, j))) ref_scale = std::max(ref_scale, std::abs(b(i, j)));
    ref_scale = std::max(ref_scale, std::numeric_limits<double>::min());
  }
  Eigen::Index wi = -1, wj = -1;
  bool nonfinite_mismatch = false;
  for (Eigen::Index j = 0; j < a.cols(); ++j) {
    for (Eigen::Index i = 0; i < a.rows(); ++i) {
      const double x = a(i, j), y = b(i, j);
      if (!std::isfinite(x) || !std::isfinite(y)) {
        if (!same_nonfinite(x, y) && !nonfinite_mismatch) {
          nonfinite_mismatch = true;
          wi = i;
          wj = j;
        }
        continue;
      }
      double scale = 1.0;
      if (type == CompareType::kRelative) scale = std::max({std::abs(x), std::abs(y), 1.0});
      if (type == CompareType::kNormRelative) scale = ref_scale;
      const double err = std::abs(x - y) / scale;
      if (err > result.worst) {
        result.worst = err;
        if (!nonfinite_mismatch) {
          wi = i;
          wj = j;
        }
      }
    }
  }
  if (nonfinite_mismatch) result.worst = std::numeric_limits<double>::infinity();
  result.ok = !nonfinite_mismatch && result.worst <= tol;
  os << (result.ok ? "matrices agree" : "matrices differ") << " (" << to_string(type) << " tol " << tol
     << ", worst scaled error " << result.worst;
  if (wi >= 0) os << " at (" << wi << "," << wj << "): " << std::setprecision(15) << a(wi, wj) << " vs " << b(wi, wj);
  os << ")\nactual:\n" << format_matrix(a) << "\nexpected:\n" << format_matrix(b);
  result.message = os.str();
  return result;
}

/// Catch2 matcher wrapping `compare_matrices`.
class IsApproxMatcher : public Catch::MatcherBase<Eigen::MatrixXd> {
 public:
  IsApproxMatcher(Eigen::MatrixXd expected, double tol, CompareType type)
      : expected_(std::move(expected)), tol_(tol), type_(type) {}
  bool match(const Eigen::MatrixXd& actual) const override {
    last_ = compare_matrices(actual, expected_, tol_, type_);
    return last_.ok;
  }
  std::string describe() const override {
    std::ostringstream os;
    os << "is approx. (" << to_string(type_) << " tol " << tol_ << ") to the expected matrix; " << last_.message;
    return os.str();
  }

 private:
  Eigen::MatrixXd expected_;
  double tol_;
  CompareType type_;
  mutable ComparisonResult last_;
};

inline IsApproxMatcher IsApprox(const Eigen::MatrixXd& expected, double tol,
                                CompareType type = CompareType::kRelative) {
  return IsApproxMatcher(expected, tol, type);
}

/// max_{k ∈ [k_begin, k_end]} ‖est[k] − truth[k]‖_F / max_{k ∈ [k_begin, k_end]} ‖truth[k]‖_F.
/// Both sequences are indexed the same way (the caller aligns them). Returns
/// +inf on size mismatch, too-short sequences or non-finite entries.
inline double markov_relative_error(const std::vector<Eigen::MatrixXd>& est, const std::vector<Eigen::MatrixXd>& truth,
                                    int k_begin, int k_end) {
  const double inf = std::numeric_limits<double>::infinity();
  if (k_begin < 0 || k_end < k_begin) return inf;
  if (static_cast<int>(est.size()) <= k_end || static_cast<int>(truth.size()) <= k_end) return inf;
  double peak = 0.0, worst = 0.0;
  for (int k = k_begin; k <= k_end; ++k) {
    if (est[k].rows() != truth[k].rows() || est[k].cols() != truth[k].cols()) return inf;
    if (!est[k].allFinite() || !truth[k].allFinite()) return inf;
    peak = std::max(peak, truth[k].norm());
    worst = std::max(worst, (est[k] - truth[k]).norm());
  }
  if (peak == 0.0) return worst == 0.0 ? 0.0 : inf;
  return worst / peak;
}

/// Readable listing of a Markov sequence comparison (for INFO on failure).
inline std::string describe_markov(const std::vector<Eigen::MatrixXd>& est, const std::vector<Eigen::MatrixXd>& truth,
                                   int k_begin, int k_end) {
  std::ostringstream os;
  os << std::setprecision(8);
  for (int k = k_begin; k <= k_end && k < static_cast<int>(est.size()) && k < static_cast<int>(truth.size()); ++k) {
    os << "k=" << k << " est " << Eigen::Map<const Eigen::RowVectorXd>(est[k].data(), est[k].size())
       << " | true " << Eigen::Map<const Eigen::RowVectorXd>(truth[k].data(), truth[k].size()) << "\n";
  }
  return os.str();
}

/// Smallest d such that a perfect matching of `a` to `b` with all |a_i − b_j| ≤ d
/// exists (bottleneck assignment by bisection over the sorted distances and
/// augmenting-path bipartite matching). +inf when the sizes differ or an
/// eigenvalue is not finite.
inline double spectrum_distance(const Eigen::VectorXcd& a, const Eigen::VectorXcd& b) {
  const double inf = std::numeric_limits<double>::infinity();
  const int n = static_cast<int>(a.size());
  if (n != b.size()) return inf;
  if (n == 0) return 0.0;
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(a[i].real()) || !std::isfinite(a[i].imag()) || !std::isfinite(b[i].real()) ||
        !std::isfinite(b[i].imag()))
      return inf;
  Eigen::MatrixXd dist(n, n);
  std::vector<double> all;
  all.reserve(static_cast<size_t>(n) * n);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      dist(i, j) = std::abs(a[i] - b[j]);
      all.push_back(dist(i, j));
    }
  std::sort(all.begin(), all.end());
  auto perfect = [&](double d) {
    std::vector<int> match_b(n, -1);
    std::function<bool(int, std::vector<char>&)> augment = [&](int i, std::vector<char>& seen) {
      for (int j = 0; j < n; ++j) {
        if (dist(i, j) > d || seen[j]) continue;
        seen[j] = 1;
        if (match_b[j] < 0 || augment(match_b[j], seen)) {
          match_b[j] = i;
          return true;
        }
      }
      return false;
    };
    for (int i = 0; i < n; ++i) {
      std::vector<char> seen(n, 0);
      if (!augment(i, seen)) return false;
    }
    return true;
  };
  size_t lo = 0, hi = all.size() - 1;  // all[hi] always admits a perfect matching
  while (lo < hi) {
    const size_t mid = (lo + hi) / 2;
    if (perfect(all[mid]))
      hi = mid;
    else
      lo = mid + 1;
  }
  return all[lo];
}

/// Same as `spectrum_distance`, divided by max(1, max|b|) (eigenvalues of
/// discrete models are O(1), so this is the absolute distance in practice).
inline double spectrum_relative_distance(const Eigen::VectorXcd& a, const Eigen::VectorXcd& b) {
  double scale = 1.0;
  for (Eigen::Index i = 0; i < b.size(); ++i) scale = std::max(scale, std::abs(b[i]));
  return spectrum_distance(a, b) / scale;
}

inline std::string format_spectrum(const Eigen::VectorXcd& v) {
  std::vector<std::complex<double>> s(v.data(), v.data() + v.size());
  std::sort(s.begin(), s.end(), [](const std::complex<double>& x, const std::complex<double>& y) {
    return x.real() != y.real() ? x.real() < y.real() : x.imag() < y.imag();
  });
  std::ostringstream os;
  os << std::setprecision(12) << "{";
  for (size_t i = 0; i < s.size(); ++i) os << (i ? ", " : "") << s[i].real() << (s[i].imag() < 0 ? "" : "+") << s[i].imag() << "i";
  os << "}";
  return os.str();
}

}  // namespace testing
}  // namespace loopid

namespace Catch {
template <>
struct StringMaker<loopid::testing::ComparisonResult> {
  static std::string convert(const loopid::testing::ComparisonResult& r) { return r.message; }
};
}  // namespace Catch
