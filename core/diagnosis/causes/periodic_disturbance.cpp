// Cause `periodic_disturbance`: a sinusoid added to the outputs, at the
// largest line of the baseline residual's spectrum.

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_periodic_disturbance(const DiagnosisContext& c) {
  const Spectrum& line = c.residual.line;
  if (!(c.residual.finite && line.omega > 0)) return {};
  auto make = [&c](double w) {
    ExtendedModel e = c.base;
    e.disturbance_omega = w;
    return e;
  };
  // The frequency refined within ±1.5 DFT bins of the line (the amplitudes
  // are part of the initial state, fitted by least squares at each ω).
  const double dw = 2 * M_PI / static_cast<double>(c.N);
  const double w = golden(
      [&](double om) { return evaluate(make(om), c.ident, c.controller, 0, false, &c.base_basis, c.cancel).fit.cost; },
      std::max(line.omega - 1.5 * dw, 1e-6), std::min(line.omega + 1.5 * dw, M_PI - 1e-6), 24);
  ExtendedModel e = make(w);
  const Evaluation ev_id = evaluate(e, c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
  const Eigen::Index n = e.plant.order(), nc = c.closed ? controller_states(c.controller) : 0;
  Eigen::MatrixXd a(c.q, 2);
  a.col(0) = ev_id.fit.z0.segment(n + nc, c.q);
  a.col(1) = ev_id.fit.z0.segment(n + nc + c.q, c.q);
  e.disturbance_amplitude = a;
  const Eigen::VectorXd amp = a.rowwise().norm();
  // Nearest model mode, to tell a line from a resonance.
  double nearest = kInf;
  for (const Mode& md : modes(c.baseline))
    nearest = std::min(nearest, std::abs(std::abs(std::arg(md.eigenvalue)) - w));
  std::ostringstream ev;
  ev << "residual spectrum line at " << hz(w, c.dt) << ", " << fmt(line.over_floor_db, 3) << " dB over the floor ("
     << line.peak_width << " bin" << (line.peak_width == 1 ? "" : "s") << " above half its height)";
  if (std::isfinite(nearest)) ev << ", nearest model mode " << fmt(nearest / (2 * M_PI * c.dt), 3) << " Hz away";
  ev << "; amplitude [" << vec_list(amp) << "]";
  return {Candidate{Cause::kPeriodicDisturbance, e, ev_id.fit.cost,
                    {{"frequency_hz", {w / (2 * M_PI * c.dt)}}, {"amplitude", to_vec(amp)}}, "", ev.str()}};
}

}  // namespace loopid::diagnosis
