// frequency_grid_warnings of core/methods/frequency.hpp: which of a model's
// modes the measured frequency grid resolves.
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"

namespace loopid {

namespace {

/// An underdamped mode (one entry per pair, 0 < ζ < 0.5) and the grid's
/// frequencies in its half-power band [f_n (1 − ζ), f_n (1 + ζ)]; `inside`:
/// f_n lies within the measured band.
struct BandCount {
  double fn = 0.0, zeta = 0.0;
  bool inside = false;
  int points = 0;
};

std::vector<BandCount> band_counts(const FrequencyData& data, const StateSpace& model) {
  std::vector<BandCount> out;
  if (data.f.size() == 0) return out;
  const double f_lo = data.f.minCoeff(), f_hi = data.f.maxCoeff();
  for (const Mode& md : modes(model)) {
    const double fn = md.frequency_hz, z = md.damping_ratio;
    if (md.eigenvalue.imag() <= 0.0 || !(z > 0.0 && z < 0.5) || !std::isfinite(fn)) continue;
    BandCount c{fn, z, fn >= f_lo && fn <= f_hi, 0};
    for (Eigen::Index k = 0; k < data.f.size(); ++k) c.points += data.f(k) >= fn * (1.0 - z) && data.f(k) <= fn * (1.0 + z);
    out.push_back(c);
  }
  return out;
}

}  // namespace

namespace frequency_detail {

int fewest_band_points(const FrequencyData& data, const StateSpace& model) {
  int fewest = std::numeric_limits<int>::max();
  for (const BandCount& c : band_counts(data, model))
    if (c.inside) fewest = std::min(fewest, c.points);
  return fewest;
}

}  // namespace frequency_detail

std::vector<ResultWarning> frequency_grid_warnings(const FrequencyData& data, const StateSpace& model,
                                                   const std::string& remedy) {
  std::vector<ResultWarning> out;
  if (data.f.size() == 0) return out;
  const double f_lo = data.f.minCoeff(), f_hi = data.f.maxCoeff();
  for (const BandCount& c : band_counts(data, model)) {
    std::ostringstream s;
    s.precision(4);
    if (!c.inside) {
      s << "mode at " << c.fn << " Hz (damping " << c.zeta << ") lies outside the measured band " << f_lo << " - "
        << f_hi << " Hz: its frequency and damping are extrapolated, not measured";
      out.push_back({"mode_outside_band", s.str()});
    } else if (c.points < 5) {
      s << "mode at " << c.fn << " Hz (damping " << c.zeta << "): " << c.points
        << " frequencies within its half-power band " << c.fn * (1.0 - c.zeta) << " - " << c.fn * (1.0 + c.zeta)
        << " Hz, at least 5 are needed to resolve its frequency and damping; " << remedy;
      out.push_back({"frequency_grid_too_coarse", s.str()});
    }
  }
  return out;
}

}  // namespace loopid
