// The missing mode's final estimate (core/diagnosis/causes/missing_mode.cpp,
// Candidate::refine) on exact data: the ranking's fit holds the mode's output
// direction at its seed's, the identified model's modal part. Here the
// identified model carries the true mode with a wrong output direction (the
// other outputs' rows of its modal output matrix rotated and scaled, as an
// estimate from a noisy record would be), the data are noise-free, and the
// plant has several outputs. The held fit cannot reach the truth (its pole
// moves to make up for the direction); the final estimate, with the
// direction free but for the row that fixes the realisation's scale, must
// recover the mode's frequency and damping to machine precision.
//
// Family (seeded): 2×2 and 3×2 baselines of order 2–4, stable modes; the
// missing mode at 5–40 % of Nyquist with damping 0.01–0.2 (log-uniform);
// open-loop white-noise input, 3000 samples, 30 % held out. Tolerance:
// relative 1e-6 on the frequency and the damping ratio. The data are exact,
// so the cost's minimum is 0 at the truth and the estimates reach it to
// about 1e-15; with the direction held, the same cases miss the damping by
// 0.3–2 % and the frequency by up to 0.5 %, and fit the validation data
// 83–91 %.

#include <catch2/catch.hpp>

#include <cmath>
#include <complex>
#include <random>

#include "core/diagnosis/diagnose.hpp"
#include "core/model/simulate.hpp"
#include "support/closed_loop.hpp"

using namespace loopid;
using namespace loopid::testing;

namespace {

// The plant `p` with the mode z = r e^{±iθ} in parallel, its modal output
// matrix Cm (q × 2) and input matrix Bm (2 × m).
StateSpace with_mode(const StateSpace& p, double r, double theta, const Eigen::MatrixXd& Bm,
                     const Eigen::MatrixXd& Cm) {
  const Eigen::Index n = p.order();
  StateSpace out = p;
  out.A = Eigen::MatrixXd::Zero(n + 2, n + 2);
  out.A.topLeftCorner(n, n) = p.A;
  out.A.bottomRightCorner(2, 2) << r * std::cos(theta), r * std::sin(theta), -r * std::sin(theta),
      r * std::cos(theta);
  out.B.resize(n + 2, p.num_inputs());
  out.B << p.B, Bm;
  out.C.resize(p.num_outputs(), n + 2);
  out.C << p.C, Cm;
  out.K.resize(0, 0);
  out.F.resize(0, 0);
  return out;
}

}  // namespace

TEST_CASE("diagnosis: a missing mode's output direction is estimated in its final estimate", "[diagnose]") {
  int cases = 0;
  for (std::uint64_t seed = 1; seed <= 6; ++seed) {
    std::mt19937_64 rng(9100 + seed);
    std::uniform_real_distribution<double> unit(0.0, 1.0);
    PlantOptions po = mimo_2x2(2 + static_cast<int>(seed % 3));
    po.outputs = seed % 2 == 0 ? 3 : 2;
    po.max_radius = 0.9;
    const StateSpace baseline = random_plant(po, rng);
    const int m = baseline.num_inputs(), q = baseline.num_outputs();
    // The missing mode: ω dt at 5–40 % of Nyquist, ζ log-uniform in [0.01, 0.2].
    const double w = M_PI * (0.05 + 0.35 * unit(rng));
    const double zeta = 0.01 * std::pow(20.0, unit(rng));
    const double r = std::exp(-zeta * w), theta = w * std::sqrt(1 - zeta * zeta);
    const Eigen::MatrixXd Bm = gaussian(2, m, rng, 0.5);
    const Eigen::MatrixXd Cm = gaussian(q, 2, rng, 1.0);
    const StateSpace truth = with_mode(baseline, r, theta, Bm, Cm);
    // The identified model: the mode with every row but the largest rotated
    // by 0.3 rad and scaled by 1.25 (a complex factor 1.25 e^{0.3i}).
    Eigen::Index largest = 0;
    Cm.rowwise().squaredNorm().maxCoeff(&largest);
    Eigen::MatrixXd Cw = Cm;
    const std::complex<double> factor = std::polar(1.25, 0.3);
    for (Eigen::Index i = 0; i < q; ++i) {
      if (i == largest) continue;
      const std::complex<double> c = std::complex<double>(Cm(i, 0), Cm(i, 1)) * factor;
      Cw(i, 0) = c.real();
      Cw(i, 1) = c.imag();
    }
    const StateSpace identified = with_mode(baseline, r, theta, Bm, Cw);

    const Eigen::Index N = 3000, n_id = 2100;
    Dataset data;
    data.dt = 0.01;
    data.u = gaussian(m, N, rng, 1.0);
    data.y = simulate(truth, data.u);
    data.fill_default_names();
    const Dataset ident = data.segment(0, n_id), valid = data.segment(n_id, N - n_id);
    DiagnosisOptions options;
    options.simulation = SimulationMode::kOpenLoop;
    const DiagnosisResult dx =
        diagnose(baseline, "prior", ident, valid, n_id, nullptr, &identified, options, nullptr);
    INFO("seed " << seed << ": " << q << "x" << m << ", baseline order " << baseline.order() << ", mode "
                 << w / (2 * M_PI * data.dt) << " Hz, damping " << zeta);
    REQUIRE(dx.status == Status::kSuccess);
    REQUIRE_FALSE(dx.findings.empty());
    const Finding& top = dx.findings.front();
    INFO("top finding " << to_string(top.cause) << ": " << top.evidence);
    REQUIRE(top.cause == Cause::kMissingMode);
    const double f_true = w / (2 * M_PI * data.dt);
    const double f_est = top.parameters.at("frequency_hz").at(0), z_est = top.parameters.at("damping_ratio").at(0);
    INFO("frequency " << f_est << " (truth " << f_true << ", relative error " << (f_est - f_true) / f_true
                      << "), damping " << z_est << " (truth " << zeta << ", relative error " << (z_est - zeta) / zeta
                      << ")");
    CHECK(std::abs(f_est - f_true) <= 1e-6 * f_true);
    CHECK(std::abs(z_est - zeta) <= 1e-6 * zeta);
    // The reported model is the final estimate's: its fit on the noise-free
    // validation data is that of the truth (100 %), to 0.01 point.
    CHECK(top.fit_percent_after.minCoeff() >= 99.99);
    ++cases;
  }
  CHECK(cases == 6);
}
