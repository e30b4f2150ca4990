// Cause `missing_mode`: a mode the baseline lacks, added in parallel to the
// plant. Seeds: the identified model's modes that the baseline lacks (its
// modal input and output matrices), and a lightly damped mode at the largest
// line of the residual spectrum; each is fitted (pole and input matrix, the
// output matrix held at the seed's) by Levenberg–Marquardt, the best kept.
// The finding's final estimate, once the ranking has kept it, has the output
// matrix free but for one row and its whitened refit chosen by the
// prediction-error criterion, the least over the seeds' distinct optima
// (Candidate::refine).

#include <algorithm>
#include <cmath>
#include <complex>
#include <optional>
#include <sstream>
#include <tuple>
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

// θ = [λ; vec Bm] for a real pole, [log|λ|; arg λ; vec Bm] for a pair, with
// Cm held at the seed's; with `free_direction`, θ continues with vec Cm', Cm'
// the rows of Cm but one. The block's transfer Cm (zI − Am)⁻¹ Bm is
// unchanged by Cm T, T⁻¹ Bm for any T that commutes with Am (a scalar for a
// real pole, a I + b J for a pair: a complex scalar), so one nonzero row of
// Cm, the seed's largest, is held and fixes that freedom; for one output
// nothing is added.
std::complex<double> pole_of(const Eigen::VectorXd& th, bool real) {
  return real ? std::complex<double>(th(0), 0.0) : std::polar(std::exp(th(0)), th(1));
}

Family mode_family(const DiagnosisContext& c, const Seed& s, bool free_direction = false) {
  const bool real = s.Bm.rows() == 1;
  const int m = c.m, q = c.q;
  const Eigen::Index k = real ? 1 : 2, nb = s.Bm.size(), nc = free_direction ? (q - 1) * k : 0;
  Eigen::Index held = 0;
  s.Cm.rowwise().squaredNorm().maxCoeff(&held);
  Family f;
  f.cause = Cause::kMissingMode;
  f.theta0.resize(k + nb + nc);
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
  f.theta0.segment(k, nb) = s.Bm.reshaped();
  f.typical.segment(k, nb).setConstant(std::max(s.Bm.cwiseAbs().maxCoeff(), 1e-6));
  Eigen::MatrixXd rest(nc / k, k);
  for (Eigen::Index i = 0, r = 0; nc > 0 && i < q; ++i)
    if (i != held) rest.row(r++) = s.Cm.row(i);
  f.theta0.tail(nc) = rest.reshaped();
  f.typical.tail(nc).setConstant(std::max(s.Cm.cwiseAbs().maxCoeff(), 1e-6));
  f.make = [&base = c.base, real, k, nb, nc, m, held, Cm0 = s.Cm](const Eigen::VectorXd& th) {
    ExtendedModel e = base;
    const std::complex<double> l = pole_of(th, real);
    const Eigen::MatrixXd Bm = th.segment(k, nb).reshaped(k, m);
    Eigen::MatrixXd Cm = Cm0;
    const Eigen::MatrixXd others = th.tail(nc).reshaped(nc / k, k);
    for (Eigen::Index i = 0, r = 0; nc > 0 && i < Cm.rows(); ++i)
      if (i != held) Cm.row(i) = others.row(r++);
    e.plant = add_parallel(base.plant, mode_block(l, !real), Bm, Cm);
    return e;
  };
  return f;
}

// The seed that starts the fit with the output direction free from the
// held-direction fit's optimum `th`: its pole and input matrix, the seed's Cm.
Seed from_fit(const Seed& seed, const Eigen::VectorXd& th) {
  const bool real = seed.Bm.rows() == 1;
  Seed s = seed;
  s.lambda = pole_of(th, real);
  if (s.lambda.imag() < 0) s.lambda = std::conj(s.lambda);
  s.Bm = th.segment(real ? 1 : 2, seed.Bm.size()).reshaped(seed.Bm.rows(), seed.Bm.cols());
  return s;
}

// The evidence of the fitted mode λ (its frequency and damping).
std::string mode_evidence(const DiagnosisContext& c, const Seed& seed, std::complex<double> l, double frequency_hz,
                          double damping_ratio) {
  std::ostringstream ev;
  ev << seed.origin << ": " << fmt(frequency_hz, 4) << " Hz, damping ratio " << fmt(damping_ratio, 3)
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

// Frequency and damping of the pole at θ alone.
std::map<std::string, std::vector<double>> mode_parameters(const Eigen::VectorXd& th, bool real, double dt) {
  StateSpace one;
  one.dt = dt;
  one.A = mode_block(pole_of(th, real), !real);
  one.B = Eigen::MatrixXd::Zero(one.A.rows(), 1);
  one.C = Eigen::MatrixXd::Zero(1, one.A.rows());
  one.D = Eigen::MatrixXd::Zero(1, 1);
  const Mode md = modes(one).back();
  return {{"frequency_hz", {md.frequency_hz}}, {"damping_ratio", {md.damping_ratio}}};
}

// The estimate of fit `r` of family `f` from `seed`: model, cost, parameters,
// evidence, intervals.
Estimate mode_estimate(const DiagnosisContext& c, const Seed& seed, const Family& f, const Fitted& r,
                       const char* direction) {
  const bool real = seed.Bm.rows() == 1;
  const double dt = c.dt;
  const std::complex<double> l = pole_of(r.theta, real);
  const std::map<std::string, std::vector<double>> p = mode_parameters(r.theta, real, dt);
  Estimate e{r.model, r.cost, p, mode_evidence(c, seed, l, p.at("frequency_hz")[0], p.at("damping_ratio")[0])};
  if (c.q > 1) e.evidence += std::string("; output direction ") + direction;
  e.intervals = family_intervals(c, f, r, [real, dt](const Eigen::VectorXd& th) { return mode_parameters(th, real, dt); });
  return e;
}

// The final estimate's starts: the held-direction fit's optimum `first`,
// then each other seed's optimum unless its pole is within 2 % of the
// half-power half-width 1 − |λ| of an earlier start's (the same optimum
// reached from two seeds). Farther, the free direction's fits can part:
// on 2×2 seed 98 (noise draw 1001) optima 0.3 Hz apart, a fifth of the
// half-width, ended at 42.2 and 38.9 Hz.
using Start = std::pair<Seed, Eigen::VectorXd>;
std::vector<Start> distinct_starts(Start first, std::vector<Start> others) {
  std::vector<Start> out{std::move(first)};
  for (Start& o : others) {
    const bool real = o.first.Bm.rows() == 1;
    bool near = false;
    for (const Start& s : out)
      if ((s.first.Bm.rows() == 1) == real) {
        const std::complex<double> a = pole_of(s.second, real), b = pole_of(o.second, real);
        near = near || std::abs(a - b) < 0.02 * std::max(1.0 - std::abs(a), 1e-6);
      }
    if (!near) out.push_back(std::move(o));
  }
  return out;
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
  // The seeds are fitted with the output direction held at theirs (which
  // the significance test and the ranking see); the kept finding's final
  // estimate has it free (Candidate::refine).
  const std::vector<Seed> all = seeds(c);
  std::vector<Start> optima;  // each seed's held-direction optimum
  Fitted best;
  Family best_family;
  const Seed* best_seed = nullptr;
  for (const Seed& s : all) {
    // The added states change the basis: each fit computes its own.
    Family f = mode_family(c, s);
    Fitted r = fit_family(f, c, c.options.max_iterations);
    if (std::isfinite(r.cost) && r.cost < c.before.fit.cost) optima.push_back({s, r.theta});
    if (r.cost < best.cost) {
      best = std::move(r);
      best_family = std::move(f);
      best_seed = &s;
    }
    c.check();
  }
  if (best_seed == nullptr) return {};
  best = whitened_refit(best_family, c, std::move(best), nullptr);
  Estimate held = mode_estimate(c, *best_seed, best_family, best, "held at the seed's in the ranking");
  Candidate cand{Cause::kMissingMode, held.model, held.ident_cost, held.parameters, "", held.evidence};
  // The seeds come from a scan of the whole band (N/2 independent frequencies).
  cand.search_multiplicity = std::max(1.0, 0.5 * static_cast<double>(c.N));
  // The final estimate, with the finding's intervals. With several outputs
  // the direction is free: the seed's is the identified model's, an
  // estimate from the same record, and held, its scatter moves the pole
  // while the intervals (conditional on it) leave that out. The whitened
  // refit is chosen by the prediction-error criterion: a mode that the
  // process noise excites rings with it, and the consistent estimate can
  // then simulate the data worse than the biased plain one (the ranking's
  // fit keeps the plain-cost rule).
  // From every seed's optimum that is a basin of its own (distinct_starts),
  // the least criterion kept: under feedback the plain cost's best seed can
  // sit in the wrong basin (2×2 seed 98, fresh noise: a near-undamped mode
  // at 42 Hz, the closed loop's resonance, for the true 39 Hz, ζ 0.028).
  cand.refine = [&c, starts = distinct_starts({*best_seed, best.theta}, std::move(optima)), held = std::move(held)]() {
    double least = kInf;
    std::optional<std::tuple<Seed, Family, Fitted>> chosen;
    for (const auto& [s0, th] : starts) {
      Seed seed = from_fit(s0, th);
      Family f = mode_family(c, seed, true);
      Fitted r = fit_family(f, c, c.options.max_iterations);
      r = whitened_refit(f, c, std::move(r), nullptr, -1, WhitenedChoice::kLikelihood);
      const double ld = std::isfinite(r.cost) ? innovation_log_det(r.model, c, nullptr) : kInf;
      if (ld < least) {
        least = ld;
        chosen.emplace(std::move(seed), std::move(f), std::move(r));
      }
      c.check();
    }
    if (!chosen) return held;
    const auto& [seed, f, r] = *chosen;
    return mode_estimate(c, seed, f, r, "estimated (held at the seed's in the ranking)");
  };
  return {cand};
}

}  // namespace loopid::diagnosis
