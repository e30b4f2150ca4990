// Cause `missing_mode`: a mode the baseline lacks, added in parallel to the
// plant. Seeds: the identified model's modes that the baseline lacks (its
// modal input and output matrices), and a lightly damped mode at the largest
// line of the residual spectrum; each is fitted (pole and input matrix) by
// Levenberg–Marquardt, the best kept.

#include <algorithm>
#include <cmath>
#include <complex>
#include <sstream>
#include <utility>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

namespace {

// The real 2-state block of the pair λ, λ̄ as [σ ω; −ω σ] (or [Re λ] for a real pole).
Eigen::MatrixXd mode_block(std::complex<double> lambda, bool pair) {
  if (!pair) return Eigen::MatrixXd::Constant(1, 1, lambda.real());
  Eigen::MatrixXd A(2, 2);
  A << lambda.real(), std::abs(lambda.imag()), -std::abs(lambda.imag()), lambda.real();
  return A;
}

// Appends a parallel block (Am, Bm, Cm) to the plant.
StateSpace add_parallel(const StateSpace& p, const Eigen::MatrixXd& Am, const Eigen::MatrixXd& Bm,
                        const Eigen::MatrixXd& Cm) {
  StateSpace out = p;
  const Eigen::Index n = p.order(), k = Am.rows();
  out.A = Eigen::MatrixXd::Zero(n + k, n + k);
  out.A.topLeftCorner(n, n) = p.A;
  out.A.bottomRightCorner(k, k) = Am;
  out.B.resize(n + k, p.num_inputs());
  out.B << p.B, Bm;
  out.C.resize(p.num_outputs(), n + k);
  out.C << p.C, Cm;
  out.K.resize(0, 0);
  out.F.resize(0, 0);
  return out;
}

// The block of `model` for the eigenvalue nearest λ in real modal
// coordinates: (Bm, Cm) such that Cm (zI − Am)^{−1} Bm is that mode's part of
// the transfer function.
bool modal_part(const StateSpace& model, std::complex<double> lambda, Eigen::MatrixXd* Bm, Eigen::MatrixXd* Cm) {
  Eigen::EigenSolver<Eigen::MatrixXd> es(model.A);
  if (es.info() != Eigen::Success) return false;
  const Eigen::VectorXcd ev = es.eigenvalues();
  Eigen::Index best = 0;
  for (Eigen::Index i = 1; i < ev.size(); ++i)
    if (std::abs(ev(i) - lambda) < std::abs(ev(best) - lambda)) best = i;
  const Eigen::MatrixXcd V = es.eigenvectors();
  const Eigen::MatrixXcd W = V.inverse();  // rows: left eigenvectors
  const std::complex<double> l = ev(best);
  const Eigen::VectorXcd v = V.col(best);
  const Eigen::RowVectorXcd w = W.row(best);
  const Eigen::VectorXcd c = model.C.cast<std::complex<double>>() * v;   // q
  const Eigen::RowVectorXcd b = w * model.B.cast<std::complex<double>>();  // m
  if (l.imag() == 0.0) {
    *Cm = c.real();
    *Bm = b.real();
    return true;
  }
  // Pair λ, λ̄ with residue R = c b: R/(z−λ) + R̄/(z−λ̄) realised on the basis
  // x = [Re ξ; Im ξ] with ξ+ = λ ξ + b u: Am = [σ −ω'; ω' σ] for λ = σ + iω'.
  // mode_block uses ω = |Im λ|; take the conjugate member with Im λ > 0 ... then
  // Re/Im of ξ obey [Re; Im]+ = [σ −ω; ω σ][Re; Im] + [Re b; Im b] u, y = 2 Re(c ξ).
  std::complex<double> lp = l;
  Eigen::VectorXcd cp = c;
  Eigen::RowVectorXcd bp = b;
  if (l.imag() < 0) {
    lp = std::conj(l);
    cp = c.conjugate();
    bp = b.conjugate();
  }
  // Our block is [σ ω; −ω σ] = transpose; use the basis [Re ξ; −Im ξ].
  Bm->resize(2, model.num_inputs());
  Bm->row(0) = bp.real();
  Bm->row(1) = -bp.imag();
  Cm->resize(model.num_outputs(), 2);
  Cm->col(0) = 2 * cp.real();
  Cm->col(1) = 2 * cp.imag();
  return true;
}

// A starting mode: its pole (the member with Im λ >= 0 of a pair), input and
// output matrices, and where it came from (for the evidence).
struct Seed {
  std::complex<double> lambda;
  Eigen::MatrixXd Bm, Cm;
  std::string origin;
};

std::vector<Seed> seeds(const DiagnosisContext& c) {
  std::vector<Seed> out;
  const std::vector<Mode> bm = modes(c.baseline);
  auto distance = [&](std::complex<double> l) {
    double d = kInf;
    for (const Mode& md : bm) d = std::min(d, std::abs(md.eigenvalue - l));
    return d;
  };
  if (c.identified != nullptr && c.identified->order() > 0) {
    // The identified modes farthest from every baseline mode, three at most.
    std::vector<std::pair<double, std::complex<double>>> unmatched;
    for (const Mode& md : modes(*c.identified)) {
      if (md.eigenvalue.imag() < 0) continue;
      const double d = distance(md.eigenvalue);
      if (d > 0.02) unmatched.push_back({d, md.eigenvalue});
    }
    std::sort(unmatched.begin(), unmatched.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
    for (size_t i = 0; i < unmatched.size() && i < 3; ++i) {
      Seed s;
      s.lambda = unmatched[i].second;
      if (!modal_part(*c.identified, s.lambda, &s.Bm, &s.Cm)) continue;
      s.origin = "the identified model has a mode the baseline lacks";
      out.push_back(std::move(s));
    }
  }
  const Spectrum& line = c.residual.line;
  for (double zeta : {0.02, 0.08}) {
    if (!(c.residual.finite && line.omega > 0)) break;
    Seed s;
    s.lambda = std::polar(std::exp(-zeta * line.omega), line.omega);
    s.Bm = Eigen::MatrixXd::Zero(2, c.m);
    s.Cm = Eigen::MatrixXd::Zero(c.q, 2);
    s.Cm.col(0).setOnes();
    s.Bm.row(0) = (0.1 * c.ystd.mean() / c.ustd.array()).matrix().transpose();
    s.origin = "residual spectrum line";
    out.push_back(std::move(s));
  }
  return out;
}

// θ = [λ; vec Bm] for a real pole, [log|λ|; arg λ; vec Bm] for a pair; Cm fixed.
std::complex<double> pole_of(const Eigen::VectorXd& th, bool real) {
  return real ? std::complex<double>(th(0), 0.0) : std::polar(std::exp(th(0)), th(1));
}

Family mode_family(const DiagnosisContext& c, const Seed& s) {
  const bool real = s.Bm.rows() == 1;
  const int m = c.m;
  Family f;
  f.cause = Cause::kMissingMode;
  const Eigen::Index nb = s.Bm.size();
  f.theta0.resize((real ? 1 : 2) + nb);
  f.typical.resize(f.theta0.size());
  if (real) {
    f.theta0(0) = s.lambda.real();
    f.typical(0) = 0.1;
  } else {
    f.theta0(0) = std::log(std::abs(s.lambda));
    f.theta0(1) = std::arg(s.lambda);
    f.typical(0) = 0.01;
    f.typical(1) = 0.01;
  }
  f.theta0.tail(nb) = s.Bm.reshaped();
  f.typical.tail(nb).setConstant(std::max(s.Bm.cwiseAbs().maxCoeff(), 1e-6));
  const Eigen::MatrixXd Cm = s.Cm;
  f.make = [&base = c.base, real, nb, m, Cm](const Eigen::VectorXd& th) {
    ExtendedModel e = base;
    const std::complex<double> l = pole_of(th, real);
    const Eigen::MatrixXd Bm = th.tail(nb).reshaped(real ? 1 : 2, m);
    e.plant = add_parallel(base.plant, mode_block(l, !real), Bm, Cm);
    return e;
  };
  return f;
}

// The evidence of the fitted mode λ (`md`: its frequency and damping).
std::string mode_evidence(const DiagnosisContext& c, const Seed& seed, std::complex<double> l, const Mode& md) {
  std::ostringstream ev;
  ev << seed.origin << ": " << fmt(md.frequency_hz, 4) << " Hz, damping ratio " << fmt(md.damping_ratio, 3)
     << " (|z| = " << fmt(std::abs(l), 4) << ")";
  const std::vector<Mode> bm = modes(c.baseline);
  double nearest = kInf;
  const Mode* nm = nullptr;
  for (const Mode& b : bm)
    if (std::abs(b.eigenvalue - l) < nearest) {
      nearest = std::abs(b.eigenvalue - l);
      nm = &b;
    }
  if (nm != nullptr)
    ev << "; nearest baseline mode " << fmt(nm->frequency_hz, 4) << " Hz, damping ratio "
       << fmt(nm->damping_ratio, 3);
  const Spectrum& line = c.residual.line;
  if (c.residual.finite && line.omega > 0)
    ev << "; residual spectrum peak at " << hz(line.omega, c.dt) << " (" << fmt(line.over_floor_db, 3)
       << " dB over the floor)";
  return ev.str();
}

}  // namespace

std::vector<Probe> probe_missing_mode(const DiagnosisContext& c) {
  // Each seed as its fit starts (the identified modes the baseline lacks
  // with their own input matrix, a lightly damped mode at the residual's
  // line), the search of the band counted.
  std::vector<Probe> out;
  for (const Seed& s : seeds(c)) {
    const Family f = mode_family(c, s);
    out.push_back(Probe{f.make(f.theta0), std::max(1.0, 0.5 * static_cast<double>(c.N))});
  }
  return out;
}

std::vector<Candidate> fit_missing_mode(const DiagnosisContext& c) {
  const std::vector<Seed> all = seeds(c);
  Fitted best;
  Family best_family;
  const Seed* best_seed = nullptr;
  for (const Seed& s : all) {
    // The added states change the basis: each fit computes its own.
    Family f = mode_family(c, s);
    Fitted r = fit_family(f, c, c.options.max_iterations);
    if (r.cost < best.cost) {
      best = std::move(r);
      best_family = std::move(f);
      best_seed = &s;
    }
    c.check();
  }
  if (best_seed == nullptr) return {};
  best = whitened_refit(best_family, c, std::move(best), nullptr);
  const bool real = best_seed->Bm.rows() == 1;
  const std::complex<double> l = pole_of(best.theta, real);
  // Frequency and damping of λ alone.
  StateSpace one;
  one.dt = c.dt;
  one.A = mode_block(l, !real);
  one.B = Eigen::MatrixXd::Zero(one.A.rows(), 1);
  one.C = Eigen::MatrixXd::Zero(1, one.A.rows());
  one.D = Eigen::MatrixXd::Zero(1, 1);
  const std::vector<Mode> mm = modes(one);
  const Mode& md = mm.back();
  Candidate cand{Cause::kMissingMode, best.model, best.cost,
                 {{"frequency_hz", {md.frequency_hz}}, {"damping_ratio", {md.damping_ratio}}}, "",
                 mode_evidence(c, *best_seed, l, md)};
  // The seeds come from a scan of the whole band (N/2 independent frequencies).
  cand.search_multiplicity = std::max(1.0, 0.5 * static_cast<double>(c.N));
  const double dt = c.dt;
  cand.intervals = family_intervals(c, best_family, best, [real, dt](const Eigen::VectorXd& th) {
    StateSpace m1;
    m1.dt = dt;
    m1.A = mode_block(pole_of(th, real), !real);
    m1.B = Eigen::MatrixXd::Zero(m1.A.rows(), 1);
    m1.C = Eigen::MatrixXd::Zero(1, m1.A.rows());
    m1.D = Eigen::MatrixXd::Zero(1, 1);
    const Mode mode = modes(m1).back();
    return std::map<std::string, std::vector<double>>{{"frequency_hz", {mode.frequency_hz}},
                                                      {"damping_ratio", {mode.damping_ratio}}};
  });
  return {cand};
}

}  // namespace loopid::diagnosis
