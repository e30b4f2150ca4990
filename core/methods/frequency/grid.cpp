// frequency_grid_warnings of core/methods/frequency.hpp: which of a model's
// modes the measured frequency grid resolves.
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"

namespace loopid {

namespace frequency_detail {

int fewest_band_points(const FrequencyData& data, const StateSpace& model) {
  int fewest = std::numeric_limits<int>::max();
  if (data.f.size() == 0) return fewest;
  const double f_lo = data.f.minCoeff(), f_hi = data.f.maxCoeff();
  for (const Mode& md : modes(model)) {
    const double fn = md.frequency_hz, z = md.damping_ratio;
    if (md.eigenvalue.imag() <= 0.0 || !(z > 0.0 && z < 0.5) || !(fn >= f_lo && fn <= f_hi)) continue;
    int count = 0;
    for (Eigen::Index k = 0; k < data.f.size(); ++k) count += data.f(k) >= fn * (1.0 - z) && data.f(k) <= fn * (1.0 + z);
    fewest = std::min(fewest, count);
  }
  return fewest;
}

}  // namespace frequency_detail

std::vector<ResultWarning> frequency_grid_warnings(const FrequencyData& data, const StateSpace& model) {
  std::vector<ResultWarning> out;
  if (data.f.size() == 0) return out;
  const double f_lo = data.f.minCoeff(), f_hi = data.f.maxCoeff();
  for (const Mode& md : modes(model)) {
    if (md.eigenvalue.imag() <= 0.0) continue;  // one entry per pair; real poles have no resonance
    const double fn = md.frequency_hz, z = md.damping_ratio;
    if (!(z > 0.0 && z < 0.5) || !std::isfinite(fn)) continue;
    std::ostringstream s;
    s.precision(4);
    if (fn < f_lo || fn > f_hi) {
      s << "mode at " << fn << " Hz (damping " << z << ") lies outside the measured band " << f_lo << " - " << f_hi
        << " Hz: its frequency and damping are extrapolated, not measured";
      out.push_back({"mode_outside_band", s.str()});
      continue;
    }
    const double a = fn * (1.0 - z), b = fn * (1.0 + z);
    int count = 0;
    for (Eigen::Index k = 0; k < data.f.size(); ++k) count += data.f(k) >= a && data.f(k) <= b;
    if (count < 5) {
      s << "mode at " << fn << " Hz (damping " << z << "): " << count << " frequencies within its half-power band "
        << a << " - " << b << " Hz, at least 5 are needed to resolve its frequency and damping; measure a finer grid "
        << "near it";
      out.push_back({"frequency_grid_too_coarse", s.str()});
    }
  }
  return out;
}

}  // namespace loopid
