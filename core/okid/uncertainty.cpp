// Propagation of the parameter covariance to the basis-free quantities
// (core/okid/uncertainty.hpp): modes, frequency response.

#include "core/okid/uncertainty.hpp"

#include "core/okid/pem_passes.hpp"

#include <cmath>
#include <complex>
#include <limits>

namespace loopid {

namespace {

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
    for (Eigen::Index i = 0; i < n; ++i) {
      const Mode md = eigenvalue_mode(z(i), dt);
      v(2 * i) = md.frequency_hz;
      v(2 * i + 1) = md.damping_ratio;
    }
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

Eigen::MatrixXcd frequency_response_gradient(const StateSpace& model, const pem_detail::Layout& l,
                                             const Eigen::VectorXd& f, Eigen::MatrixXcd* G) {
  using cd = std::complex<double>;
  const Eigen::Index n = model.order(), q = model.num_outputs(), m = model.num_inputs(), F = f.size(), ch = q * m;
  const Eigen::MatrixXcd A = model.A.cast<cd>(), B = model.B.cast<cd>(), C = model.C.cast<cd>();
  Eigen::MatrixXcd grad = Eigen::MatrixXcd::Zero(ch * F, l.total);
  G->resize(ch, F);
  for (Eigen::Index k = 0; k < F; ++k) {
    const cd z = std::exp(cd(0.0, 2.0 * M_PI * f(k) * model.dt));
    const Eigen::MatrixXcd Minv = (z * Eigen::MatrixXcd::Identity(n, n) - A).partialPivLu().inverse();
    const Eigen::MatrixXcd X = Minv * B, W = C * Minv;
    const Eigen::MatrixXcd Gk = C * X + model.D.cast<cd>();
    for (Eigen::Index c = 0; c < ch; ++c) {
      const Eigen::Index i = c / m, j = c % m, row = k * ch + c;
      // ∂G_ij over θ: A(a,b) → W(i,a) X(b,j); B(a,j) → W(i,a); C(i,b) → X(b,j); D(i,j) → 1.
      for (Eigen::Index bb = 0; bb < n; ++bb)
        for (Eigen::Index a = 0; a < n; ++a) grad(row, l.a + bb * n + a) = W(i, a) * X(bb, j);
      for (Eigen::Index a = 0; a < n; ++a) grad(row, l.b + j * n + a) = W(i, a);
      for (Eigen::Index bb = 0; bb < n; ++bb) grad(row, l.c + bb * q + i) = X(bb, j);
      if (l.with_d()) grad(row, l.d + j * q + i) = 1.0;
      (*G)(c, k) = Gk(i, j);
    }
  }
  return grad;
}

ResponseBand frequency_response_band(const ParameterCovariance& cov, const Eigen::VectorXd& f) {
  using cd = std::complex<double>;
  const StateSpace& model = cov.model;
  const Eigen::Index n = model.order(), q = model.num_outputs(), m = model.num_inputs(), F = f.size(), ch = q * m;
  const pem_detail::Layout l(n, m, q, cov.with_feedthrough);
  ResponseBand b;
  b.f = f;
  for (Eigen::MatrixXd* M : {&b.magnitude_db_low, &b.magnitude_db_high, &b.phase_deg_low, &b.phase_deg_high,
                             &b.magnitude_db_std, &b.phase_deg_std})
    M->resize(ch, F);
  // The gradients of ln G_ij for every channel and frequency (one row each,
  // real and imaginary parts apart), then their product with the factor at once.
  Eigen::MatrixXcd G;
  Eigen::MatrixXcd grad = frequency_response_gradient(model, l, f, &G);
  for (Eigen::Index k = 0; k < F; ++k)
    for (Eigen::Index c = 0; c < ch; ++c) grad.row(k * ch + c) /= G(c, k);  // d ln G = dG / G
  // Real part: d ln|G|; imaginary part: d arg G.
  const Eigen::MatrixXd gre = grad.real(), gim = grad.imag();
  const Eigen::MatrixXd dln = gre * cov.factor, darg = gim * cov.factor;
  Eigen::VectorXd var_ln = dln.rowwise().squaredNorm(), var_arg = darg.rowwise().squaredNorm();
  if (cov.undetermined.cols() > 0) {
    // Exact derivatives along the undetermined directions too.
    const auto moves_ln = cov.undetermined_rows(dln, gre * cov.undetermined);
    const auto moves_arg = cov.undetermined_rows(darg, gim * cov.undetermined);
    for (Eigen::Index i = 0; i < var_ln.size(); ++i)
      if (moves_ln(i) || moves_arg(i)) var_ln(i) = var_arg(i) = std::numeric_limits<double>::infinity();
  }
  const double db = 20.0 / std::log(10.0);
  for (Eigen::Index c = 0; c < ch; ++c) {
    // The phase unwrapped along the grid as the report draws it.
    double shift = 0.0, last = 0.0;
    for (Eigen::Index k = 0; k < F; ++k) {
      const cd g = G(c, k);
      const Interval mag = interval(db * std::log(std::max(std::abs(g), 1e-300)), db * db * var_ln(k * ch + c));
      double ph = std::arg(g) * 180.0 / M_PI;
      if (k > 0) shift -= 360.0 * std::round((ph + shift - last) / 360.0);
      ph += shift;
      last = ph;
      const Interval phase = interval(ph, var_arg(k * ch + c) * std::pow(180.0 / M_PI, 2));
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
