// Tests of core/frequency (SSFD, okid-ocid-ssfd-notes.txt §9): matrix-fraction
// fits, their Markov parameters and canonical realisations, the ERA model, and
// the Welch FRF estimate. Models are compared through frequency responses,
// Markov parameters and eigenvalues only.

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "core/methods/frequency.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::FrequencyData;
using loopid::MatrixFraction;
using loopid::StateSpace;
using loopid::Status;

namespace {

/// K frequencies uniformly in (0, Nyquist) at dt = 1 (excluding both ends).
FrequencyData exact_frf(const StateSpace& plant, int K) {
  FrequencyData d;
  d.dt = plant.dt;
  d.f.resize(K);
  for (int k = 0; k < K; ++k) d.f(k) = (k + 0.5) / K * 0.5 / plant.dt;
  d.G = loopid::frequency_response(plant, d.f);
  return d;
}

/// max_k ‖G_k − Ĝ_k‖_F / max_k ‖G_k‖_F over the data frequencies (optionally a band).
double frf_error(const FrequencyData& truth, const StateSpace& model, double f_lo = -1, double f_hi = 1e300) {
  double worst = 0.0, peak = 0.0;
  for (Eigen::Index k = 0; k < truth.f.size(); ++k) {
    if (truth.f(k) < f_lo || truth.f(k) > f_hi) continue;
    const Eigen::MatrixXcd Gm = model.frequency_response(truth.f(k));
    worst = std::max(worst, (Gm - truth.G[static_cast<std::size_t>(k)]).norm());
    peak = std::max(peak, truth.G[static_cast<std::size_t>(k)].norm());
  }
  return worst / peak;
}

StateSpace plant_with_feedthrough(int n, int m, int q, std::uint64_t seed) {
  lt::PlantOptions po;
  po.order = n;
  po.inputs = m;
  po.outputs = q;
  po.feedthrough = true;
  std::mt19937_64 rng(seed);
  return lt::random_plant(po, rng);
}

}  // namespace

TEST_CASE("LMFD and RMFD fits of an exact FRF give the exact Markov parameters and canonical realisations",
          "[frequency]") {
  // 2 outputs x 3 inputs, order 4: LMFD degree 2 (pq = 4), RMFD degree 2 (pm = 6 ≥ 4).
  const StateSpace P = plant_with_feedthrough(4, 3, 2, 11);
  const FrequencyData d = exact_frf(P, 200);
  const auto truth = lt::markov_sequence(P.A, P.B, P.C, P.D, 30);
  for (MatrixFraction form : {MatrixFraction::kLeft, MatrixFraction::kRight}) {
    INFO("form " << loopid::to_string(form));
    const loopid::MfdFit fit = loopid::fit_matrix_fraction(d, form, 2);
    // Exact data: the linear equations Q G = R hold to round-off (1e-10 leaves
    // room for the conditioning of the stacked Re/Im system).
    CHECK(fit.weighted_residual < 1e-10);
    const auto Y = loopid::mfd_markov(fit, 30);
    const double err = lt::markov_relative_error(Y, truth, 0, 30);
    INFO(lt::describe_markov(Y, truth, 0, 4));
    CHECK(err < 1e-8);
    // The canonical realisation has the frequency response of the fit.
    const StateSpace canon = loopid::canonical_realization(fit, d.dt);
    CHECK(canon.order() == 2 * (form == MatrixFraction::kLeft ? 2 : 3));
    CHECK(frf_error(d, canon) < 1e-8);
  }
}

TEST_CASE("SSFD on exact FRFs of random MIMO systems recovers the frequency response and poles to 1e-8",
          "[frequency]") {
  struct Case {
    int n, m, q;
    std::uint64_t seed;
  };
  for (const Case c : {Case{4, 1, 1, 21}, Case{4, 2, 2, 22}, Case{6, 2, 3, 23}, Case{3, 1, 2, 24}}) {
    INFO("n " << c.n << " m " << c.m << " q " << c.q << " seed " << c.seed);
    const StateSpace P = plant_with_feedthrough(c.n, c.m, c.q, c.seed);
    const FrequencyData d = exact_frf(P, 256);
    loopid::FrequencyOptions o;  // automatic degree and order
    const loopid::FrequencyResult r = loopid::identify_frequency(d, o, true);
    REQUIRE(r.status == Status::kSuccess);
    CHECK(r.model.order() == c.n);
    // Exact data and the true order: the ERA model reproduces the FRF up to
    // round-off amplified by the Hankel conditioning (1e-8).
    CHECK(frf_error(d, r.model) < 1e-8);
    CHECK(lt::spectrum_distance(r.model.poles(), P.poles()) < 1e-7);
    // The Hankel singular values drop by more than 1e6 after the true order.
    const Eigen::VectorXd& hsv = r.era.hankel_singular_values;
    REQUIRE(hsv.size() > c.n);
    CHECK(hsv(c.n) < 1e-6 * hsv(c.n - 1));
    for (Eigen::Index i = 0; i < r.fit_percent.size(); ++i) CHECK(r.fit_percent(i) > 99.9999);
  }
}

TEST_CASE("SSFD with 1 % FRF noise stays within a few percent of the truth", "[frequency]") {
  const StateSpace P = plant_with_feedthrough(4, 2, 2, 31);
  FrequencyData d = exact_frf(P, 400);
  std::mt19937_64 rng(32);
  std::normal_distribution<double> n01(0.0, 1.0);
  // Complex noise of 1 % of each entry's magnitude (relative, per entry).
  for (auto& G : d.G)
    for (Eigen::Index i = 0; i < G.size(); ++i)
      G(i) += 0.01 / std::sqrt(2.0) * std::abs(G(i)) * std::complex<double>(n01(rng), n01(rng));
  const FrequencyData clean = exact_frf(P, 400);
  loopid::FrequencyOptions o;
  o.era.order = 4;
  const loopid::FrequencyResult r = loopid::identify_frequency(d, o, true);
  REQUIRE(r.status == Status::kSuccess);
  // 1 % noise on 400 frequencies averages down: the fitted response is within
  // 1 % (relative to the peak) of the true one, poles within 0.01.
  const double e = frf_error(clean, r.model);
  INFO("FRF error " << e << ", poles " << lt::format_spectrum(r.model.poles()) << " vs " << lt::format_spectrum(P.poles()));
  CHECK(e < 0.01);
  CHECK(lt::spectrum_distance(r.model.poles(), P.poles()) < 0.01);
}

TEST_CASE("Frequency weighting moves the accuracy of a reduced-order fit to the weighted band", "[frequency]") {
  // A 6th-order SISO plant fitted with order 2: the fit cannot match every
  // mode, so it fits where the weight is. Weight 1 in the low band, 0.001
  // elsewhere, against the unweighted fit.
  const StateSpace P = plant_with_feedthrough(6, 1, 1, 41);
  FrequencyData d = exact_frf(P, 300);
  // Band: up to midway between the two lowest resonances (one mode inside).
  std::vector<double> fr;
  const Eigen::VectorXcd poles = P.poles();
  for (Eigen::Index i = 0; i < poles.size(); ++i)
    if (poles(i).imag() > 0) fr.push_back(std::arg(poles(i)) / (2.0 * 3.14159265358979323846));
  std::sort(fr.begin(), fr.end());
  REQUIRE(fr.size() == 3);
  const double f_lo = 0.0, f_hi = 0.5 * (fr[0] + fr[1]);
  loopid::FrequencyOptions o;
  o.era.order = 2;
  o.degree = 2;
  const loopid::FrequencyResult plain = loopid::identify_frequency(d, o, true);
  d.w = Eigen::VectorXd::Constant(d.f.size(), 0.001);
  for (Eigen::Index k = 0; k < d.f.size(); ++k)
    if (d.f(k) <= f_hi) d.w(k) = 1.0;
  const loopid::FrequencyResult weighted = loopid::identify_frequency(d, o, true);
  REQUIRE(plain.status == Status::kSuccess);
  REQUIRE(weighted.status == Status::kSuccess);
  const double e_plain = frf_error(d, plain.model, f_lo, f_hi), e_weighted = frf_error(d, weighted.model, f_lo, f_hi);
  INFO("band [0, " << f_hi << "] Hz; in-band error: unweighted " << e_plain << ", weighted " << e_weighted);
  // The weighted fit is at least 2x more accurate in its band (measured 3.0x:
  // 0.077 against 0.231 of the peak in-band response).
  CHECK(e_weighted < e_plain / 2.0);
}

TEST_CASE("Welch FRF from a closed-loop run matches the true FRF in the excited band", "[frequency]") {
  lt::ExperimentOptions eo;
  eo.samples = 16384;
  eo.process_noise = 0.02;
  eo.measurement_noise = 0.02;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), eo, 51);
  const StateSpace& P = ex.truth.plant;
  loopid::WelchOptions wo;
  const loopid::WelchResult w = loopid::estimate_frf(ex.data, wo);
  REQUIRE(w.status == Status::kSuccess);
  CHECK(w.segment_length == 2048);  // largest power of two <= N/8
  CHECK(w.estimator.find("reference") != std::string::npos);
  // Relative error per bin, against the peak of |G|: white r excites every
  // bin; 15 segments of 2048 samples with 20 dB SNR leave a few percent.
  double peak = 0.0, worst = 0.0;
  for (Eigen::Index k = 0; k < w.frf.f.size(); ++k) peak = std::max(peak, std::abs(P.frequency_response(w.frf.f(k))(0, 0)));
  for (Eigen::Index k = 0; k < w.frf.f.size(); ++k)
    worst = std::max(worst, std::abs(w.frf.G[static_cast<std::size_t>(k)](0, 0) - P.frequency_response(w.frf.f(k))(0, 0)));
  INFO("worst bin error " << worst << " of peak " << peak);
  CHECK(worst < 0.05 * peak);

  // The H1 estimate against u is biased under feedback: worse than the
  // reference-based estimate on the same data.
  loopid::WelchOptions h1 = wo;
  h1.use_reference = false;
  const loopid::WelchResult wh = loopid::estimate_frf(ex.data, h1);
  REQUIRE(wh.status == Status::kSuccess);
  double worst_h1 = 0.0;
  for (Eigen::Index k = 0; k < wh.frf.f.size(); ++k)
    worst_h1 = std::max(worst_h1, std::abs(wh.frf.G[static_cast<std::size_t>(k)](0, 0) - P.frequency_response(wh.frf.f(k))(0, 0)));
  INFO("H1 worst bin error " << worst_h1);
  CHECK(worst_h1 > worst);

  // SSFD on the estimated FRF: order 4, poles near the truth.
  loopid::FrequencyOptions fo;
  fo.era.order = 4;
  const loopid::FrequencyResult r = loopid::identify_frequency(w.frf, fo, true);
  REQUIRE(r.status == Status::kSuccess);
  INFO("poles " << lt::format_spectrum(r.model.poles()) << " vs " << lt::format_spectrum(P.poles()));
  CHECK(lt::spectrum_distance(r.model.poles(), P.poles()) < 0.02);
  CHECK(frf_error(exact_frf(P, 300), r.model) < 0.05);
}

TEST_CASE("Welch on open-loop data is the H1 estimate, exact for noise-free periodic excitation", "[frequency]") {
  // Noise-free open-loop data, x0 = 0, white input: H1 is exact up to the
  // leakage of the Hann window; with the plant's fast decay (radius 0.7) that
  // is below 1e-2 of the peak.
  lt::PlantOptions po = lt::siso_stable(2);
  po.max_radius = 0.7;
  po.min_radius = 0.6;
  std::mt19937_64 rng(61);
  const StateSpace P = lt::random_plant(po, rng);
  const Eigen::Index N = 8192;
  loopid::Dataset d;
  d.dt = 1.0;
  d.u = lt::gaussian(1, N, rng);
  d.y.resize(1, N);
  Eigen::VectorXd x = Eigen::VectorXd::Zero(P.order());
  for (Eigen::Index k = 0; k < N; ++k) {
    d.y.col(k) = P.C * x + P.D * d.u.col(k);
    x = P.A * x + P.B * d.u.col(k);
  }
  const loopid::WelchResult w = loopid::estimate_frf(d, loopid::WelchOptions{});
  REQUIRE(w.status == Status::kSuccess);
  CHECK(w.estimator.rfind("H1", 0) == 0);
  double peak = 0.0, worst = 0.0;
  for (Eigen::Index k = 0; k < w.frf.f.size(); ++k) {
    const auto g = P.frequency_response(w.frf.f(k))(0, 0);
    peak = std::max(peak, std::abs(g));
    worst = std::max(worst, std::abs(w.frf.G[static_cast<std::size_t>(k)](0, 0) - g));
  }
  INFO("worst " << worst << " peak " << peak);
  CHECK(worst < 1e-2 * peak);
  // Coherence is 1 without noise.
  CHECK(w.coherence.minCoeff() > 0.999);
}

TEST_CASE("IdentifyOptions::estimate_feedthrough = false gives D = 0 in the frequency pipelines", "[frequency]") {
  const StateSpace P = plant_with_feedthrough(4, 2, 2, 31);
  const FrequencyData d = exact_frf(P, 256);
  loopid::IdentifyOptions options;
  options.era.order = 4;
  const loopid::FrequencyOptions fo;
  SECTION("the flag on: D is estimated") {
    const loopid::FrequencyIdentifyResult r = loopid::identify_frequency_frf(d, nullptr, options, fo);
    REQUIRE(r.result.status == Status::kSuccess);
    CHECK((r.result.model.D - P.D).norm() < 1e-6 * P.D.norm());
  }
  SECTION("the flag off: D = 0, with and without the refit of B and D") {
    options.estimate_feedthrough = false;
    for (bool refit : {true, false}) {
      loopid::FrequencyOptions f = fo;
      f.refit_input_matrices = refit;
      const loopid::FrequencyIdentifyResult r = loopid::identify_frequency_frf(d, nullptr, options, f);
      REQUIRE(r.result.status == Status::kSuccess);
      CHECK(r.result.model.D.rows() == 2);
      CHECK(r.result.model.D.cols() == 2);
      CHECK(r.result.model.D.isZero(0.0));
      CHECK(r.frequency.model.D.isZero(0.0));
    }
  }
}

TEST_CASE("Frequency and Welch options name the field and its value", "[frequency]") {
  std::string why;
  loopid::WelchOptions w;
  w.segment_length = 3;
  CHECK_FALSE(w.is_valid(&why));
  CHECK(why.find("segment_length = 3") != std::string::npos);
  w = loopid::WelchOptions{};
  w.overlap = 1.5;
  CHECK_FALSE(w.is_valid(&why));
  CHECK(why.find("overlap = 1.5") != std::string::npos);
  loopid::FrequencyOptions f;
  f.degree = -2;
  CHECK_FALSE(f.is_valid(&why));
  CHECK(why.find("degree = -2") != std::string::npos);
  // The pipelines check every options object before any work: the message is the result's.
  const StateSpace P = plant_with_feedthrough(2, 1, 1, 32);
  const loopid::FrequencyIdentifyResult r =
      loopid::identify_frequency_frf(exact_frf(P, 64), nullptr, loopid::IdentifyOptions{}, f);
  CHECK(r.result.status == Status::kInvalidInput);
  CHECK(r.result.message.find("degree = -2") != std::string::npos);
  // A given degree with more unknowns than equations is refused, not solved.
  f.degree = 40;  // LMFD: 40 + 41 = 81 unknowns per column, 2 x 20 equations
  f.both = false;
  const loopid::FrequencyResult big = loopid::identify_frequency(exact_frf(P, 20), f, true);
  CHECK(big.status == Status::kRankDeficient);
  CHECK(big.message.find("degree p = 40") != std::string::npos);
}
