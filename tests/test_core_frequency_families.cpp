// Seeded random families for the frequency method (SSFD with the
// Sanathanan–Koerner reweighting and the output-error refinement): plants of
// order 2–10 with modes between 1 % and 45 % of Nyquist and damping
// 0.005–0.3, SISO, 2×2, 3×2 and 2×2 with a rank-1 input matrix; linear and
// logarithmic grids of 50–2000 points; complex FRF noise 0, 0.1 %, 1 %, 5 %
// of each entry's magnitude.
//
// Requirements (the member is "resolved" when every true mode lies inside
// the grid with at least 5 frequencies in its half-power band):
//  - noise 0: frequency response to 1e-8 (max_k ‖G − Ĝ‖ / max_k ‖G‖) and
//    poles to 1e-8 (optimal matching), order right;
//  - noise ≤ 1 %: largest pole error ≤ 2e-3 (absolute, in z), FRF fit ≥ 97 %
//    on every channel, order right;
//  - an unresolved member: the result warns (`frequency_grid_too_coarse` or
//    `mode_outside_band`) unless it meets the resolved member's bar anyway.
// 5 % noise is reported (pass rate of the 1 % bar scaled ×5), not required.
// LOOPID_LONG=1 runs 50 seeds per family member and prints pass rates and
// the worst cases; the default run takes a few seeds each.

#include <catch2/catch.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <complex>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "core/methods/frequency.hpp"
#include "matchers.hpp"

namespace lt = loopid::testing;
using loopid::FrequencyData;
using loopid::StateSpace;
using loopid::Status;
using cd = std::complex<double>;

namespace {

constexpr double kPi = 3.14159265358979323846;

struct TrueMode {
  double f_hz, zeta;  // zeta < 0: a real pole
};

struct FamilyMember {
  std::string name;
  int n_min, n_max, m, q;
  bool rank_one_b;
};

struct Draw {
  StateSpace plant;
  std::vector<TrueMode> modes;
  FrequencyData clean, noisy;
  bool resolved = true;
  std::string grid;
};

/// A plant of order n in a random basis: pairs at log-uniform frequencies in
/// [1 %, 45 %] of Nyquist with log-uniform damping in [0.005, 0.3], a real pole
/// in [0.3, 0.9] when n is odd; modes at least 3 half-power bandwidths and
/// 2 % of Nyquist apart. B, C Gaussian (B of rank 1 on request), D Gaussian.
StateSpace draw_plant(int n, int m, int q, bool rank_one_b, double dt, std::mt19937_64& rng,
                      std::vector<TrueMode>* modes) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  std::normal_distribution<double> n01(0.0, 1.0);
  const double nyq = 0.5 / dt;
  modes->clear();
  const int pairs = n / 2;
  while (static_cast<int>(modes->size()) < pairs) {
    const double f = nyq * 0.01 * std::pow(45.0, u01(rng));
    const double z = 0.005 * std::pow(60.0, u01(rng));
    bool ok = true;
    for (const TrueMode& o : *modes)
      if (std::abs(o.f_hz - f) < std::max(0.02 * nyq, 3.0 * (o.zeta * o.f_hz + z * f))) ok = false;
    if (ok) modes->push_back({f, z});
  }
  Eigen::MatrixXd Am = Eigen::MatrixXd::Zero(n, n);
  int i = 0;
  for (const TrueMode& md : *modes) {
    const double w = 2.0 * kPi * md.f_hz;
    const cd s(-md.zeta * w, w * std::sqrt(1.0 - md.zeta * md.zeta));
    const cd p = std::exp(s * dt);
    Am(i, i) = Am(i + 1, i + 1) = p.real();
    Am(i, i + 1) = p.imag();
    Am(i + 1, i) = -p.imag();
    i += 2;
  }
  if (n % 2 == 1) {
    const double p = 0.3 + 0.6 * u01(rng);
    Am(i, i) = p;
    modes->push_back({-std::log(p) / (2.0 * kPi * dt), -1.0});
  }
  Eigen::MatrixXd T(n, n);
  for (Eigen::Index r = 0; r < T.size(); ++r) T(r) = n01(rng);
  T += 2.0 * Eigen::MatrixXd::Identity(n, n);  // keeps the basis well conditioned
  StateSpace s;
  s.dt = dt;
  s.A = T * Am * T.inverse();
  Eigen::MatrixXd B(n, m), C(q, n), D(q, m);
  for (Eigen::Index r = 0; r < B.size(); ++r) B(r) = n01(rng);
  if (rank_one_b) B = B.col(0) * Eigen::RowVectorXd::Constant(m, 1.0).cwiseProduct(Eigen::RowVectorXd::LinSpaced(m, 1.0, 0.5));
  for (Eigen::Index r = 0; r < C.size(); ++r) C(r) = n01(rng);
  for (Eigen::Index r = 0; r < D.size(); ++r) D(r) = 0.3 * n01(rng);
  // Each mode (block of modulus r) scaled by √(1 − r²) so that every mode
  // carries a comparable share of the H2 norm (|c b|² / (1 − r²) per block):
  // a lightly damped pair would otherwise dwarf the others by 1/ζ, and a
  // mode with a tenth of another's energy is not identifiable to 2e-3 at 1 %
  // noise (a real pole at 0.82 beside a pair ten times stronger came out
  // 4e-3 off at the maximum-likelihood optimum).
  Eigen::MatrixXd Bm = T.inverse() * B;
  i = 0;
  for (const TrueMode& md : *modes) {
    const int size = md.zeta < 0 ? 1 : 2;
    const double r = size == 1 ? std::abs(Am(i, i)) : std::hypot(Am(i, i), Am(i, i + 1));
    const double scale = std::sqrt((1.0 - r * r) / (1.0 - 0.9 * 0.9));
    Bm.middleRows(i, size) *= scale;
    i += size;
  }
  s.B = T * Bm;
  s.C = C * T.inverse();
  s.D = D;
  s.K = Eigen::MatrixXd::Zero(n, q);
  return s;
}

/// Frequencies: `K` points, linear or logarithmic, over [f_a, f_b] with f_a in
/// [0.2 %, 0.8 %] and f_b in [60 %, 98 %] of Nyquist.
Eigen::VectorXd draw_grid(int K, bool log_grid, double dt, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double nyq = 0.5 / dt;
  const double fa = nyq * (0.002 + 0.006 * u01(rng)), fb = nyq * (0.6 + 0.38 * u01(rng));
  Eigen::VectorXd f(K);
  for (int k = 0; k < K; ++k) {
    const double t = K == 1 ? 0.0 : static_cast<double>(k) / (K - 1);
    f(k) = log_grid ? fa * std::pow(fb / fa, t) : fa + (fb - fa) * t;
  }
  return f;
}

bool mode_resolved(const TrueMode& md, const Eigen::VectorXd& f) {
  if (md.zeta < 0) return true;
  if (md.f_hz < f.minCoeff() || md.f_hz > f.maxCoeff()) return false;
  int count = 0;
  for (Eigen::Index k = 0; k < f.size(); ++k) count += f(k) >= md.f_hz * (1 - md.zeta) && f(k) <= md.f_hz * (1 + md.zeta);
  return count >= 5;
}

Draw draw_member(const FamilyMember& fm, double noise, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int> order(fm.n_min, fm.n_max);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  std::normal_distribution<double> n01(0.0, 1.0);
  Draw d;
  const int n = order(rng);
  const double dt = std::pow(10.0, -3.0 + 2.0 * u01(rng));  // 1 ms … 100 ms
  d.plant = draw_plant(n, fm.m, fm.q, fm.rank_one_b, dt, rng, &d.modes);
  const int K = static_cast<int>(std::lround(50.0 * std::pow(40.0, u01(rng))));  // 50 … 2000
  const bool log_grid = u01(rng) < 0.5;
  d.clean.dt = dt;
  d.clean.f = draw_grid(K, log_grid, dt, rng);
  d.clean.G = loopid::frequency_response(d.plant, d.clean.f);
  d.noisy = d.clean;
  for (auto& G : d.noisy.G)
    for (Eigen::Index i = 0; i < G.size(); ++i) G(i) += noise / std::sqrt(2.0) * std::abs(G(i)) * cd(n01(rng), n01(rng));
  for (const TrueMode& md : d.modes) d.resolved = d.resolved && mode_resolved(md, d.clean.f);
  std::ostringstream g;
  g << K << (log_grid ? " log" : " lin") << " points, dt " << dt << ", n " << n;
  d.grid = g.str();
  return d;
}

double frf_error(const FrequencyData& truth, const StateSpace& model) {
  double worst = 0.0, peak = 0.0;
  for (Eigen::Index k = 0; k < truth.f.size(); ++k) {
    worst = std::max(worst, (model.frequency_response(truth.f(k)) - truth.G[static_cast<std::size_t>(k)]).norm());
    peak = std::max(peak, truth.G[static_cast<std::size_t>(k)].norm());
  }
  return worst / peak;
}

struct Outcome {
  bool pass = false;
  double ms = 0.0;
  double pole_error = 0.0, frf_err = 0.0, min_fit = 0.0;
  int order = 0;
  bool warned = false;
  std::string text;
};

Outcome run_member(const FamilyMember& fm, double noise, std::uint64_t seed) {
  const Draw d = draw_member(fm, noise, seed);
  loopid::FrequencyOptions o;
  const auto t0 = std::chrono::steady_clock::now();
  const loopid::FrequencyResult r = loopid::identify_frequency(d.noisy, o, true);
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  Outcome out;
  out.ms = ms;
  std::ostringstream t;
  t << fm.name << " seed " << seed << " noise " << noise << " (" << ms << " ms): " << d.grid << (d.resolved ? "" : " (unresolved)");
  if (r.status != Status::kSuccess) {
    t << " status " << loopid::to_string(r.status) << ": " << r.message;
    out.text = t.str();
    return out;
  }
  out.order = r.model.order();
  out.pole_error = lt::spectrum_distance(r.model.poles(), d.plant.poles());
  out.frf_err = frf_error(d.clean, r.model);
  out.min_fit = r.fit_percent.minCoeff();
  for (const auto& w : r.warnings)
    out.warned = out.warned || w.code == "frequency_grid_too_coarse" || w.code == "mode_outside_band";
  const bool exact = noise == 0.0;
  const double scale = std::max(1.0, noise / 0.01);  // 5 %: the 1 % bar ×5 (reported only)
  const bool right_order = out.order == d.plant.order();
  const bool accurate = exact ? right_order && out.frf_err < 1e-8 && out.pole_error < 1e-8
                              : right_order && out.pole_error <= 2e-3 * scale && out.min_fit >= 100 - 3 * scale;
  out.pass = accurate || (!d.resolved && out.warned);
  t << " -> order " << out.order << "/" << d.plant.order() << ", pole error " << out.pole_error << ", FRF error "
    << out.frf_err << ", min fit " << out.min_fit << " %" << (out.warned ? ", warned" : "") << "; "
    << r.refinement.message << "; HSV " << r.era.hankel_singular_values.head(std::min<Eigen::Index>(12, r.era.hankel_singular_values.size())).transpose()
    << " (" << r.era.order_rule << "); degree " << (r.chosen == loopid::MatrixFraction::kLeft ? r.lmfd : r.rmfd).fit.degree << "; poles " << lt::format_spectrum(r.model.poles()) << " vs "
    << lt::format_spectrum(d.plant.poles());
  out.text = t.str();
  return out;
}

const std::vector<FamilyMember>& members() {
  static const std::vector<FamilyMember> m = {
      {"SISO n 2-10", 2, 10, 1, 1, false},
      {"2x2 n 2-8", 2, 8, 2, 2, false},
      {"3x2 n 2-8", 2, 8, 2, 3, false},
      {"2x2 rank-1 B n 2-6", 2, 6, 2, 2, true},
  };
  return m;
}

bool long_mode() {
  const char* e = std::getenv("LOOPID_LONG");
  return e != nullptr && std::string(e) == "1";
}

}  // namespace

TEST_CASE("Frequency families: exact and noisy FRFs of random plants on random grids", "[frequency][family]") {
  // Default: 2 seeds per member at noise 0 and 1 % (the required bars); the
  // long mode (LOOPID_LONG=1): 50 seeds per member at every noise level,
  // with the pass rate, worst pole error and slowest run printed.
  const bool long_run = long_mode();
  const int seeds = long_run ? 50 : 2;
  const std::vector<double> noises = long_run ? std::vector<double>{0.0, 0.001, 0.01, 0.05} : std::vector<double>{0.0, 0.01};
  for (double noise : noises) {
    for (const FamilyMember& fm : members()) {
      int pass = 0;
      double worst_pole = 0.0, slowest = 0.0;
      std::string worst;
      for (int s = 0; s < seeds; ++s) {
        const std::uint64_t seed = 1000 + 97 * static_cast<std::uint64_t>(s) + static_cast<std::uint64_t>(fm.n_max * 7 + fm.q);
        const Outcome o = run_member(fm, noise, seed);
        pass += o.pass;
        slowest = std::max(slowest, o.ms);
        if (!o.pass || (worst.empty() && o.pole_error >= worst_pole) || (o.pole_error > worst_pole && worst.find("FAIL") == std::string::npos)) {
          worst = (o.pass ? "" : "FAIL ") + o.text;
        }
        if (std::isfinite(o.pole_error)) worst_pole = std::max(worst_pole, o.pole_error);
        if (noise <= 0.01) {
          INFO(o.text);
          CHECK(o.pass);  // the bars of the file's header
        }
      }
      if (long_run)
        std::printf("frequency family %-20s noise %5.3f: %d/%d pass, worst finite pole error %.3g, slowest %.0f ms\n  worst: %s\n",
                    fm.name.c_str(), noise, pass, seeds, worst_pole, slowest, worst.c_str());
    }
  }
}

TEST_CASE("The reported cases: 6.20 Hz / 28.0 Hz SISO and 2x2 plants at 1 % FRF noise", "[frequency][family]") {
  // Modes 6.20 Hz (ζ 0.075) and 28.0 Hz (ζ 0.128), dt 2 ms, 600 linear
  // frequencies 1-225 Hz, 1 % complex noise: before the reweighting and the
  // refinement the SISO fit was 61.9 % with the first mode at 6.49 Hz, ζ 0.62.
  // B and C are drawn (seeded); the 2×2 cases: the 6.20 Hz mode alone (2
  // states), and with a lightly damped 15 Hz mode (ζ 0.01) added (6 states).
  struct Case {
    int m, q;
    std::vector<TrueMode> modes;
  };
  const std::vector<Case> cases = {{1, 1, {{6.20, 0.075}, {28.0, 0.128}}},
                                   {2, 2, {{6.20, 0.075}}},
                                   {2, 2, {{6.20, 0.075}, {28.0, 0.128}, {15.0, 0.01}}}};
  std::mt19937_64 rng(616);
  std::normal_distribution<double> n01(0.0, 1.0);
  for (const Case& c : cases) {
    const int n = 2 * static_cast<int>(c.modes.size());
    StateSpace s;
    s.dt = 0.002;
    s.A = Eigen::MatrixXd::Zero(n, n);
    for (std::size_t i = 0; i < c.modes.size(); ++i) {
      const double w = 2.0 * kPi * c.modes[i].f_hz, z = c.modes[i].zeta;
      const cd p = std::exp(cd(-z * w, w * std::sqrt(1 - z * z)) * s.dt);
      const int k = 2 * static_cast<int>(i);
      s.A(k, k) = s.A(k + 1, k + 1) = p.real();
      s.A(k, k + 1) = p.imag();
      s.A(k + 1, k) = -p.imag();
    }
    s.B.resize(n, c.m);
    s.C.resize(c.q, n);
    for (Eigen::Index i = 0; i < s.B.size(); ++i) s.B(i) = n01(rng);
    for (Eigen::Index i = 0; i < s.C.size(); ++i) s.C(i) = n01(rng);
    s.D = Eigen::MatrixXd::Zero(c.q, c.m);
    FrequencyData d;
    d.dt = s.dt;
    d.f = Eigen::VectorXd::LinSpaced(600, 1.0, 225.0);
    d.G = loopid::frequency_response(s, d.f);
    for (auto& G : d.G)
      for (Eigen::Index i = 0; i < G.size(); ++i) G(i) += 0.01 / std::sqrt(2.0) * std::abs(G(i)) * cd(n01(rng), n01(rng));
    loopid::FrequencyOptions o;
    o.era.order = n;  // --order as in the report
    const loopid::FrequencyResult r = loopid::identify_frequency(d, o, true);
    REQUIRE(r.status == Status::kSuccess);
    const double pe = lt::spectrum_distance(r.model.poles(), s.poles());
    INFO(c.q << "x" << c.m << " n " << n << ": fit " << r.fit_percent.transpose() << " %, pole error " << pe << "; "
              << r.refinement.message);
    CHECK(r.fit_percent.minCoeff() >= 97.0);  // the 1 % bar of the header
    CHECK(pe <= 2e-3);
    // The automatic order agrees.
    const loopid::FrequencyResult a = loopid::identify_frequency(d, loopid::FrequencyOptions(), true);
    REQUIRE(a.status == Status::kSuccess);
    const auto& fs = a.chosen == loopid::MatrixFraction::kLeft ? a.lmfd : a.rmfd;
    std::ostringstream deg;
    for (const auto& pc : fs.degree_candidates) deg << " p " << pc.first << ": " << pc.second;
    INFO("automatic: degree " << fs.fit.degree << " (" << deg.str() << "), order rule " << a.era.order_rule << ", HSV "
                              << a.era.hankel_singular_values.head(std::min<Eigen::Index>(8, a.era.hankel_singular_values.size())).transpose());
    CHECK(a.model.order() == n);
  }
}
