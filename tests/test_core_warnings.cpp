// The result's warnings (IdentifyResult::warnings): check_assumptions of
// core/okid/pipeline.hpp on the residuals of the identified model, and the
// frequency grid's warnings. Both directions are tested: a model that misses
// part of the plant must be flagged, a right model on noisy closed-loop data
// must not be (seeded families, SISO and 2×2, stable and unstable).

#include <catch2/catch.hpp>

#include <string>

#include "core/methods/frequency.hpp"
#include "core/okid/identify.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::Status;

namespace {

bool has_warning(const std::vector<loopid::ResultWarning>& w, const std::string& code) {
  for (const auto& x : w)
    if (x.code == code) return true;
  return false;
}

std::string codes(const std::vector<loopid::ResultWarning>& w) {
  std::string s;
  for (const auto& x : w) s += x.code + ": " + x.detail + "\n";
  return s.empty() ? "none" : s;
}

}  // namespace

TEST_CASE("A right OCID model on noisy closed-loop data carries no residual warning", "[warnings]") {
  // The false-alarm side: the order found from the data, innovations or
  // standard noise, 4000 samples. Each test is at p < 1e-4 with an effect
  // bar, so over these 12 records a false alarm would show a broken test.
  int records = 0;
  for (int seed = 0; seed < 4; ++seed)
    for (const lt::PlantOptions& po : {lt::siso_stable(), lt::siso_unstable(), lt::mimo_2x2()}) {
      lt::ExperimentOptions o;
      o.samples = 4000;
      o.noise = seed % 2 ? lt::NoiseForm::kInnovations : lt::NoiseForm::kStandard;
      const lt::Experiment ex = lt::make_experiment(po, o, 4200 + static_cast<std::uint64_t>(seed) * 13 + po.outputs);
      loopid::IdentifyOptions opt;
      opt.era.order = po.order;
      const loopid::IdentifyResult res = loopid::identify(ex.data, nullptr, opt);
      INFO("seed " << seed << " q " << po.outputs << ": " << res.message << ", HSV "
                    << res.era_system.hankel_singular_values.head(6).transpose());
      REQUIRE(res.status == Status::kSuccess);
      INFO("seed " << seed << " q " << po.outputs << " kind " << static_cast<int>(po.kind) << ": " << codes(res.warnings));
      CHECK_FALSE(has_warning(res.warnings, "residuals_not_white"));
      CHECK_FALSE(has_warning(res.warnings, "residuals_not_independent"));
      ++records;
    }
  CHECK(records == 12);
}

TEST_CASE("A model of too low an order is flagged: its errors correlate with r", "[warnings]") {
  // A 4-state plant identified at order 2 misses a mode: the prediction
  // errors carry the missed response to r (and are coloured).
  int flagged = 0, runs = 0;
  for (int seed = 0; seed < 4; ++seed) {
    lt::ExperimentOptions o;
    o.samples = 4000;
    o.process_noise = 0.01;
    o.measurement_noise = 0.01;
    const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), o, 4400 + static_cast<std::uint64_t>(seed));
    loopid::IdentifyOptions opt;
    opt.era.order = 2;
    const loopid::IdentifyResult res = loopid::identify(ex.data, nullptr, opt);
    REQUIRE(res.status == Status::kSuccess);
    INFO("seed " << seed << ": " << codes(res.warnings));
    ++runs;
    flagged += has_warning(res.warnings, "residuals_not_independent") || has_warning(res.warnings, "residuals_not_white");
  }
  // Every one of the four: a missing mode at 1 % noise is far above both bars.
  CHECK(flagged == runs);
}

TEST_CASE("The frequency method says when the grid cannot resolve a mode", "[warnings][frequency]") {
  // A pair at 0.1 of Nyquist with damping 0.005: half-power band 0.001 of
  // Nyquist wide; 100 linear points over the band have a spacing 10x larger.
  loopid::StateSpace s;
  s.dt = 1.0;
  const double w = 2.0 * 3.14159265358979323846 * 0.05, zeta = 0.005;
  const std::complex<double> p = std::exp(std::complex<double>(-zeta * w, w * std::sqrt(1 - zeta * zeta)));
  s.A = (Eigen::Matrix2d() << p.real(), p.imag(), -p.imag(), p.real()).finished();
  s.B = Eigen::Vector2d(1.0, 0.5);
  s.C = Eigen::RowVector2d(0.3, 1.0);
  s.D = Eigen::MatrixXd::Zero(1, 1);
  loopid::FrequencyData d;
  d.dt = 1.0;
  d.f = Eigen::VectorXd::LinSpaced(100, 0.002, 0.45);
  d.G = loopid::frequency_response(s, d.f);
  const loopid::FrequencyResult coarse = loopid::identify_frequency(d, loopid::FrequencyOptions(), true);
  REQUIRE(coarse.status == Status::kSuccess);
  INFO(codes(coarse.warnings));
  CHECK(has_warning(coarse.warnings, "frequency_grid_too_coarse"));
  // 8000 points (spacing 5.6e-5): 8 or 9 in the band, no warning.
  d.f = Eigen::VectorXd::LinSpaced(8000, 0.002, 0.45);
  d.G = loopid::frequency_response(s, d.f);
  const loopid::FrequencyResult fine = loopid::identify_frequency(d, loopid::FrequencyOptions(), true);
  REQUIRE(fine.status == Status::kSuccess);
  INFO(codes(fine.warnings));
  CHECK(fine.warnings.empty());
  // A grid that stops below the mode: extrapolated.
  d.f = Eigen::VectorXd::LinSpaced(400, 0.002, 0.03);
  d.G = loopid::frequency_response(s, d.f);
  const loopid::FrequencyResult below = loopid::identify_frequency(d, loopid::FrequencyOptions(), true);
  REQUIRE(below.status == Status::kSuccess);
  INFO(codes(below.warnings));
  CHECK(has_warning(below.warnings, "mode_outside_band"));
}
