// Propagation of the parameter covariance to the basis-free quantities
// (core/okid/uncertainty.hpp): modes, frequency response.

#include "core/okid/uncertainty.hpp"

#include <cmath>
#include <complex>
#include <limits>

namespace loopid {

namespace {

/// Frequency (Hz) and damping ratio of eigenvalue λ (as modes() computes them).
void frequency_damping(std::complex<double> z, double dt, double* f, double* zeta) {
  const double r = std::abs(z);
  if (!(r > 0)) {
    *f = std::numeric_limits<double>::infinity();
    *zeta = 1.0;
    return;
  }
  const std::complex<double> s = std::log(z) / dt;
  const double w = std::abs(s);
  *f = w / (2.0 * M_PI);
  *zeta = w > 0 ? -s.real() / w : 1.0;
}

/// The eigenvalue of `perturbed` nearest to each of `base` (a greedy
/// assignment: the perturbation is small against the eigenvalues' spacing).
Eigen::VectorXcd match(const Eigen::VectorXcd& base, const Eigen::VectorXcd& perturbed) {
  Eigen::VectorXcd out(base.size());
  std::vector<bool> used(static_cast<size_t>(perturbed.size()), false);
  for (Eigen::Index i = 0; i < base.size(); ++i) {
    Eigen::Index best = -1;
    double bd = std::numeric_limits<double>::infinity();
    for (Eigen::Index j = 0; j < perturbed.size(); ++j)
      if (!used[static_cast<size_t>(j)] && std::abs(perturbed(j) - base(i)) < bd) {
        bd = std::abs(perturbed(j) - base(i));
        best = j;
      }
    if (best < 0) {
      out(i) = base(i);
      continue;
    }
    used[static_cast<size_t>(best)] = true;
    out(i) = perturbed(best);
  }
  return out;
}

double wrap_pi(double a) { return std::remainder(a, 2.0 * M_PI); }

}  // namespace

std::vector<ModeUncertainty> mode_uncertainty(const ParameterCovariance& cov, const std::vector<Mode>& modes) {
  const Eigen::Index n = static_cast<Eigen::Index>(modes.size());
  Eigen::VectorXcd base(n);
  for (Eigen::Index i = 0; i < n; ++i) base(i) = modes[static_cast<size_t>(i)].eigenvalue;
  const double dt = cov.model.dt;
  // g: frequency and damping of each base eigenvalue's match.
  auto g = [&](const StateSpace& s) {
    const Eigen::VectorXcd z = match(base, s.poles());
    Eigen::VectorXd v(2 * n);
    for (Eigen::Index i = 0; i < n; ++i) frequency_damping(z(i), dt, &v(2 * i), &v(2 * i + 1));
    return v;
  };
  Eigen::VectorXd value;
  const Eigen::MatrixXd C = propagate(cov, g, &value);
  std::vector<ModeUncertainty> out(static_cast<size_t>(n));
  for (Eigen::Index i = 0; i < n; ++i) {
    out[static_cast<size_t>(i)].frequency_hz = interval(modes[static_cast<size_t>(i)].frequency_hz, C(2 * i, 2 * i));
    out[static_cast<size_t>(i)].damping_ratio =
        interval(modes[static_cast<size_t>(i)].damping_ratio, C(2 * i + 1, 2 * i + 1));
  }
  return out;
}

Eigen::VectorXd bode_grid(double dt, int points) {
  Eigen::VectorXd f(std::max(points, 2));
  const double nyquist = 0.5 / dt;
  for (Eigen::Index k = 0; k < f.size(); ++k)
    f(k) = nyquist * std::pow(10.0, -3.0 + 3.0 * static_cast<double>(k) / static_cast<double>(f.size() - 1));
  return f;
}

ResponseBand frequency_response_band(const ParameterCovariance& cov, const Eigen::VectorXd& f) {
  const StateSpace& model = cov.model;
  const Eigen::Index q = model.num_outputs(), m = model.num_inputs(), F = f.size(), ch = q * m;
  std::vector<Eigen::MatrixXcd> g0(static_cast<size_t>(F));
  for (Eigen::Index k = 0; k < F; ++k) g0[static_cast<size_t>(k)] = model.frequency_response(f(k));
  // g: per channel and frequency, log-magnitude (dB) and the phase change
  // against θ̂'s (radians, wrapped), so the derivative never crosses a cut.
  auto g = [&](const StateSpace& s) {
    Eigen::VectorXd v(2 * ch * F);
    for (Eigen::Index k = 0; k < F; ++k) {
      const Eigen::MatrixXcd G = s.frequency_response(f(k));
      for (Eigen::Index c = 0; c < ch; ++c) {
        const std::complex<double> x = G(c / m, c % m), x0 = g0[static_cast<size_t>(k)](c / m, c % m);
        v(2 * (k * ch + c)) = 20.0 * std::log10(std::max(std::abs(x), 1e-300));
        v(2 * (k * ch + c) + 1) = wrap_pi(std::arg(x) - std::arg(x0));
      }
    }
    return v;
  };
  Eigen::VectorXd value;
  const Eigen::MatrixXd C = propagate(cov, g, &value);
  ResponseBand b;
  b.f = f;
  b.magnitude_db_low.resize(ch, F);
  b.magnitude_db_high.resize(ch, F);
  b.phase_deg_low.resize(ch, F);
  b.phase_deg_high.resize(ch, F);
  b.magnitude_db_std.resize(ch, F);
  b.phase_deg_std.resize(ch, F);
  for (Eigen::Index c = 0; c < ch; ++c) {
    double shift = 0.0, last = 0.0;
    for (Eigen::Index k = 0; k < F; ++k) {
      const Eigen::Index at = 2 * (k * ch + c);
      const Interval mag = interval(value(at), C(at, at));
      // The phase unwrapped along the grid as the report draws it.
      double ph = std::arg(g0[static_cast<size_t>(k)](c / m, c % m)) * 180.0 / M_PI;
      if (k > 0) shift -= 360.0 * std::round((ph + shift - last) / 360.0);
      ph += shift;
      last = ph;
      const Interval phase = interval(ph, C(at + 1, at + 1) * std::pow(180.0 / M_PI, 2));
      b.magnitude_db_low(c, k) = mag.low;
      b.magnitude_db_high(c, k) = mag.high;
      b.magnitude_db_std(c, k) = mag.std;
      b.phase_deg_low(c, k) = phase.low;
      b.phase_deg_high(c, k) = phase.high;
      b.phase_deg_std(c, k) = phase.std;
    }
  }
  return b;
}

}  // namespace loopid
