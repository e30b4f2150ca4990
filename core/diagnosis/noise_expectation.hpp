#pragma once
/// \file noise_expectation.hpp
/// Internal to core/diagnosis: the expectation of the static nonlinearities
/// of the extended model when Gaussian noise the simulation does not carry
/// enters before them, E[N(x + w)] with w ~ N(0, s²).
///
/// The data's nonlinearity acts on the signal with its noise; a noise-free
/// simulation applies it to the signal alone, and E[N(x + w)] ≠ N(x) where N
/// has a kink (a limit, a dead zone, the sign of the motion): a fit of the
/// noise-free nonlinearity is biased (a limit low, a friction level low).
/// With X ~ N(x, s²), Φ and φ the standard normal distribution and density:
///   E[clip(X, L, H)] = x + s (φ(a) − φ(b)) + (L − x) Φ(a) + (H − x)(1 − Φ(b)),
///                      a = (L − x)/s, b = (H − x)/s (a side at ∓inf adds nothing);
///   E[(X − c)⁺]      = (x − c) Φ(d) + s φ(d), d = (x − c)/s, so the dead zone
///   E[dz_w(X)]       = E[(X − w)⁺] − E[(−X − w)⁺];
///   E[sign(X)]       = 2 Φ(x/s) − 1 = erf(x / (s √2)).
/// Each reduces to the noise-free nonlinearity at s = 0.

#include <cmath>

namespace loopid::diagnosis {

inline double normal_pdf(double z) { return 0.3989422804014327 * std::exp(-0.5 * z * z); }
/// Φ(z), accurate in both tails.
inline double normal_cdf(double z) { return 0.5 * std::erfc(-z * 0.7071067811865476); }

inline double expected_clip(double x, double low, double high, double s) {
  if (!(s > 0)) return std::fmin(std::fmax(x, low), high);
  double e = x;
  if (std::isfinite(low)) {
    const double a = (low - x) / s;
    e += s * normal_pdf(a) + (low - x) * normal_cdf(a);
  }
  if (std::isfinite(high)) {
    const double b = (high - x) / s;
    e += -s * normal_pdf(b) + (high - x) * normal_cdf(-b);
  }
  return e;
}

/// E[(X − c)⁺] for X ~ N(x, s²), s > 0.
inline double expected_positive_part(double x, double c, double s) {
  const double d = (x - c) / s;
  return (x - c) * normal_cdf(d) + s * normal_pdf(d);
}

inline double expected_dead_zone(double x, double w, double s) {
  if (!(s > 0)) return (x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0)) * std::fmax(std::abs(x) - w, 0.0);
  return expected_positive_part(x, w, s) - expected_positive_part(-x, w, s);
}

inline double expected_sign(double x, double s) {
  if (!(s > 0)) return x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0);
  return std::erf(x / (s * 1.4142135623730951));
}

}  // namespace loopid::diagnosis
