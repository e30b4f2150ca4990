#pragma once
/// \file detail.hpp
/// Internal to the frequency method (core/methods/frequency/*.cpp): the
/// weight of a frequency and its point on the unit circle. Readers start at
/// core/methods/frequency.hpp.

#include <complex>

#include "core/methods/frequency.hpp"

namespace loopid::frequency_detail {

constexpr double kPi = 3.14159265358979323846;
using cd = std::complex<double>;

/// w_k, or 1 when the data carry no weights.
inline double weight(const FrequencyData& d, Eigen::Index k) { return d.w.size() > 0 ? d.w(k) : 1.0; }

/// z_k = exp(j 2π f_k dt).
inline cd unit_circle_point(const FrequencyData& d, Eigen::Index k) { return std::polar(1.0, 2.0 * kPi * d.f(k) * d.dt); }

/// The fewest frequencies of `data` in the half-power band [f_n(1 − ζ), f_n(1 + ζ)]
/// of any underdamped mode (0 < ζ < 0.5) of `model` inside the measured band
/// (INT_MAX when there is none).
int fewest_band_points(const FrequencyData& data, const StateSpace& model);

}  // namespace loopid::frequency_detail
