// Cause `periodic_disturbance`: a sinusoid added to the outputs, at the
// largest line of the baseline residual's spectrum.

#include <algorithm>
#include <cmath>
#include <complex>
#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

namespace {
constexpr double kMaxLineWidth = 2.5;  ///< DFT bins at half height
/// The line's phase coherence over kSegments parts of the record
/// (line_coherence): at least kMinCoherence. Noise reaches 0.5 with
/// probability (1 − 0.5)^7 ≈ 0.008, a sinusoid as strong as the noise in
/// its bin gives about 0.5, a stronger one more.
constexpr int kSegments = 8;
constexpr double kMinCoherence = 0.5;

// The poles that shape the residual's noise spectrum: the plant's, and in a
// closed-loop simulation those of the loop (closed_loop_matrix).
std::vector<std::complex<double>> noise_poles(const DiagnosisContext& c) {
  std::vector<std::complex<double>> poles;
  const Eigen::VectorXcd ev = c.baseline.A.eigenvalues();
  for (Eigen::Index i = 0; i < ev.size(); ++i) poles.push_back(ev(i));
  if (c.controller == nullptr) return poles;
  const Eigen::MatrixXd T = closed_loop_matrix(c.baseline, *c.controller);
  if (T.size() == 0 || !T.allFinite()) return poles;
  const Eigen::VectorXcd evc = T.eigenvalues();
  for (Eigen::Index i = 0; i < evc.size(); ++i) poles.push_back(evc(i));
  return poles;
}

// A line within three half-bandwidths (1 − |z|) plus a DFT bin of a lightly
// damped pole of the noise spectrum (half-bandwidth below 20 DFT bins: a
// peak narrow enough to pass for a line in the periodogram) cannot be told
// from that resonance's noise response on a finite record: such a pole, or
// null.
const std::complex<double>* resonance_at(const std::vector<std::complex<double>>& poles, double w, Eigen::Index N) {
  const std::complex<double>* hit = nullptr;
  for (const std::complex<double>& z : poles) {
    const double r = std::abs(z);
    if (!(r < 1.0) || std::abs(z.imag()) <= 0) continue;
    const double half = 1.0 - r, bin = 2 * M_PI / static_cast<double>(N);
    if (half < 20 * bin && std::abs(std::abs(std::arg(z)) - w) < 3 * half + bin) hit = &z;
  }
  return hit;
}


// The baseline with a sinusoid at ω (rad/sample) whose coefficients are
// fitted with the initial state.
ExtendedModel with_line(const DiagnosisContext& c, double w) {
  ExtendedModel e = c.base;
  e.disturbance_omega = w;
  return e;
}

// A sinusoid is a line, no wider than the main lobe of the record's window
// (about one DFT bin at half height); a wider peak is coloured noise (a
// resonance of the loop's noise response), not a periodic disturbance.
bool narrow_line(const DiagnosisContext& c) {
  const Spectrum& line = c.residual.line;
  return c.residual.finite && line.omega > 0 && line.peak_width <= kMaxLineWidth;
}

// A disturbance independent of the input is a steady sinusoid: the same
// phase throughout the record. A lightly damped resonance of the noise
// response also gives a narrow peak, but its phase wanders (its coherence
// time is 1/(ζω)), so its coherence over parts of the record is low; and a
// line on a lightly damped pole of the noise spectrum cannot be told from
// it. The coherence at ω, or −1 when ω fails either test.
double steady_line(const DiagnosisContext& c, double w) {
  const double coherence = line_coherence(c.residual.ey, w, kSegments);
  if (coherence < kMinCoherence) return -1.0;
  if (resonance_at(noise_poles(c), w, c.N) != nullptr) return -1.0;
  return coherence;
}
}  // namespace

double screen_periodic_disturbance(const DiagnosisContext& c) {
  // The residual's largest line, if it passes the fit's tests of a steady
  // line, against its neighbourhood of the periodogram.
  if (!narrow_line(c) || steady_line(c, c.residual.line.omega) < 0) return 1.0;
  return line_screen_p_value(c.residual.ey, c.residual.line.omega);
}

std::vector<Candidate> fit_periodic_disturbance(const DiagnosisContext& c) {
  const Spectrum& line = c.residual.line;
  if (!narrow_line(c)) return {};
  auto make = [&c](double w) { return with_line(c, w); };
  // The frequency refined within ±1.5 DFT bins of the line (the amplitudes
  // are part of the initial state, fitted by least squares at each ω).
  const double dw = 2 * M_PI / static_cast<double>(c.N);
  const double w = golden(
      [&](double om) { return evaluate(make(om), c.ident, c.controller, 0, false, &c.base_basis, c.cancel).fit.cost; },
      std::max(line.omega - 1.5 * dw, 1e-6), std::min(line.omega + 1.5 * dw, M_PI - 1e-6), 24);
  const double coherence = steady_line(c, w);
  if (coherence < 0) return {};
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
  ev << "; phase coherence over " << kSegments << " parts of the record " << fmt(coherence, 2)
     << " (noise: about " << fmt(1.0 / kSegments, 2) << ")";
  ev << "; amplitude [" << vec_list(amp) << "]";
  Candidate cand{Cause::kPeriodicDisturbance, e, ev_id.fit.cost,
                 {{"frequency_hz", {w / (2 * M_PI * c.dt)}}, {"amplitude", to_vec(amp)}}, "", ev.str()};
  // The line is the largest of N/2 independent periodogram ordinates.
  cand.search_multiplicity = std::max(1.0, 0.5 * static_cast<double>(c.N));
  // Intervals: the frequency and the coefficients as one family (the
  // coefficients known, not re-estimated at each θ).
  Family f;
  f.cause = Cause::kPeriodicDisturbance;
  const int q = c.q;
  f.theta0.resize(1 + 2 * q);
  f.theta0(0) = w;
  f.theta0.segment(1, q) = a.col(0);
  f.theta0.segment(1 + q, q) = a.col(1);
  f.typical = Eigen::VectorXd::Constant(f.theta0.size(), 1.0);
  f.typical(0) = 2 * M_PI / static_cast<double>(c.N);
  f.typical.tail(2 * q) = c.ystd.replicate(2, 1);
  f.make = [&base = c.base, q](const Eigen::VectorXd& th) {
    ExtendedModel e = base;
    e.disturbance_omega = th(0);
    e.disturbance_known = true;
    e.disturbance_amplitude.resize(q, 2);
    e.disturbance_amplitude.col(0) = th.segment(1, q);
    e.disturbance_amplitude.col(1) = th.segment(1 + q, q);
    return e;
  };
  const double dt = c.dt;
  cand.intervals = family_intervals(c, f, f.theta0, [q, dt](const Eigen::VectorXd& th) {
    Eigen::VectorXd amp(q);
    for (int i = 0; i < q; ++i) amp(i) = std::hypot(th(1 + i), th(1 + q + i));
    return std::map<std::string, std::vector<double>>{{"frequency_hz", {th(0) / (2 * M_PI * dt)}},
                                                      {"amplitude", to_vec(amp)}};
  });
  return {cand};
}

}  // namespace loopid::diagnosis
