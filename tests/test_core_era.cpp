// Tests of core/era: the realisation from Markov parameters, the Hankel
// singular values and the order selection.

#include <catch2/catch.hpp>

#include <cmath>
#include <random>
#include <vector>

#include "core/okid/era.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

namespace lt = loopid::testing;
using loopid::Status;

namespace {

/// [Y_k Z_k] of a known plant, k = 0..count (block 0 = [D 0]).
std::vector<Eigen::MatrixXd> stacked_markov(const loopid::StateSpace& p, int count) {
  const int m = p.num_inputs(), q = p.num_outputs();
  Eigen::MatrixXd G(p.order(), m + q), G0(q, m + q);
  G << p.B, p.K;
  G0 << p.D, Eigen::MatrixXd::Zero(q, q);
  return lt::markov_sequence(p.A, G, p.C, G0, count);
}

loopid::StateSpace plant_with_gain(const lt::PlantOptions& po, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  loopid::StateSpace p = lt::random_plant(po, rng);
  p.K = 0.5 * lt::gaussian(p.order(), p.num_outputs(), rng);
  return p;
}

}  // namespace

TEST_CASE("ERA on exact Markov parameters realises the system", "[core][era]") {
  // Exact [Y_k Z_k] (powers of A, round-off ~1e-15 relative): the Hankel matrix
  // has rank n exactly, so σ_{n+1}/σ_n is at round-off (< 1e-8 required,
  // ~1e-12 expected for plants whose σ_n/σ_1 ≥ 1e-3 by construction), the order
  // is found, and the eigenvalues and realised Markov parameters are correct to
  // round-off amplified by σ_1/σ_n (≤ 1e3): 1e-9.
  struct Case {
    const char* name;
    lt::PlantOptions po;
    std::uint64_t seed;
  };
  const std::vector<Case> cases = {{"SISO stable n=4", lt::siso_stable(4), 1},
                                   {"SISO unstable n=5", lt::siso_unstable(5), 2},
                                   {"2x2 stable n=6", lt::mimo_2x2(6), 3},
                                   {"2x2 unstable pair n=4", lt::mimo_2x2(4, lt::PlantKind::kUnstablePair), 4}};
  for (const auto& c : cases) {
    const loopid::StateSpace p = plant_with_gain(c.po, c.seed);
    const int n = p.order(), q = p.num_outputs(), w = p.num_inputs() + q;
    const int count = 40;
    const auto markov = stacked_markov(p, count);
    const loopid::EraResult res = loopid::era(markov, loopid::EraOptions());
    INFO(c.name << ": " << res.message << " / " << res.order_rule);
    REQUIRE(res.status == Status::kSuccess);
    CHECK(res.order == n);
    REQUIRE(res.A.rows() == n);
    REQUIRE(res.Bw.rows() == n);
    REQUIRE(res.Bw.cols() == w);
    REQUIRE(res.C.rows() == q);
    // Hankel sizes: reported, within the available blocks.
    CHECK(res.block_rows >= 1);
    CHECK(res.block_columns >= 1);
    CHECK(res.block_rows + res.block_columns + 1 <= count);
    // The singular values are those of the Hankel matrix built here from the
    // discounted sequence ρ^{-k} G_k: ρ = 1 unless the spectral radius r grows
    // more than 10x across the Hankel span (r^(α+β) > 10), then ρ > r.
    const double radius = p.poles().cwiseAbs().maxCoeff();
    if (std::pow(radius, res.block_rows + res.block_columns) > 10.0) {
      CHECK(res.discount > radius);
    } else {
      CHECK(res.discount == 1.0);
    }
    std::vector<Eigen::MatrixXd> discounted = markov;
    for (size_t k = 0; k < discounted.size(); ++k) discounted[k] *= std::pow(res.discount, -static_cast<double>(k));
    const Eigen::VectorXd sv = lt::hankel_singular_values(discounted, res.block_rows, res.block_columns);
    REQUIRE(res.hankel_singular_values.size() == sv.size());
    CHECK_THAT(res.hankel_singular_values, lt::IsApprox(sv, 1e-12, lt::CompareType::kNormRelative));
    const auto& hsv = res.hankel_singular_values;
    INFO("HSV " << hsv.head(std::min<Eigen::Index>(hsv.size(), n + 2)).transpose());
    CHECK(hsv[n] < 1e-8 * hsv[n - 1]);
    // Eigenvalues.
    const Eigen::VectorXcd lam = Eigen::EigenSolver<Eigen::MatrixXd>(res.A).eigenvalues();
    const double dlam = lt::spectrum_distance(lam, p.poles());
    INFO("eigenvalues " << lt::format_spectrum(lam) << " vs " << lt::format_spectrum(p.poles()));
    CHECK(dlam < 1e-9);
    // Realised Markov parameters C A^{k−1} [B K].
    const auto realised = lt::markov_sequence(res.A, res.Bw, res.C, markov[0], count);
    CHECK(lt::markov_relative_error(realised, markov, 1, count) < 1e-9);
  }
}

TEST_CASE("ERA on slightly noisy Markov parameters keeps the order and the poles", "[core][era]") {
  // Additive white noise of 1e-5 × the Markov peak: the signal singular values
  // (σ_n/σ_1 ≥ 1e-3) stay far above the noise floor (~1e-5·√(block size)), so
  // the order is unchanged and the poles move by O(noise·σ_1/σ_n) ≲ 1e-2; we
  // allow 5e-3 for these plants (first-order perturbation of simple poles).
  for (std::uint64_t seed : {11u, 12u, 13u}) {
    const loopid::StateSpace p = plant_with_gain(lt::siso_stable(4), seed);
    auto markov = stacked_markov(p, 50);
    double peak = 0.0;
    for (size_t k = 1; k < markov.size(); ++k) peak = std::max(peak, markov[k].norm());
    std::mt19937_64 rng(seed + 100);
    for (size_t k = 1; k < markov.size(); ++k)
      markov[k] += lt::gaussian(markov[k].rows(), markov[k].cols(), rng, 1e-5 * peak);
    const auto res = loopid::era(markov, loopid::EraOptions());
    INFO("seed " << seed << ": " << res.order_rule);
    REQUIRE(res.status == Status::kSuccess);
    CHECK(res.order == 4);
    const double dlam = lt::spectrum_distance(Eigen::EigenSolver<Eigen::MatrixXd>(res.A).eigenvalues(), p.poles());
    INFO("max |dlambda| = " << dlam);
    CHECK(dlam < 5e-3);
  }
}

TEST_CASE("select_order finds the gap and reports its candidates", "[core][era]") {
  Eigen::VectorXd sv(8);
  sv << 10.0, 8.0, 5.0, 3.0, 1e-6, 8e-7, 5e-7, 1e-7;
  std::vector<loopid::OrderCandidate> cands;
  std::string rule;
  const int n = loopid::select_order(sv, 30, 1e-12, &cands, &rule);
  CHECK(n == 4);
  CHECK_FALSE(rule.empty());
  REQUIRE(cands.size() >= 4);
  // Scores are log(σ_n/σ_{n+1}): exact up to the log's round-off.
  for (const auto& c : cands) {
    INFO("order " << c.order);
    CHECK(c.score == Approx(std::log(sv[c.order - 1] / sv[c.order])).epsilon(1e-12));
  }
  // A dominant slow mode (big first gap) does not hide the rest of the signal part.
  Eigen::VectorXd sv2(7);
  sv2 << 1000.0, 10.0, 8.0, 6.0, 1e-5, 1e-5, 9e-6;
  CHECK(loopid::select_order(sv2, 30, 1e-12, nullptr, nullptr) == 4);
  // max_order caps the choice.
  CHECK(loopid::select_order(sv, 2, 1e-12, nullptr, nullptr) <= 2);
}

TEST_CASE("ERA honours given order and block sizes and reports bad requests", "[core][era]") {
  const loopid::StateSpace p = plant_with_gain(lt::mimo_2x2(4), 21);
  const auto markov = stacked_markov(p, 30);
  SECTION("given order and block sizes") {
    loopid::EraOptions o;
    o.order = 3;
    o.block_rows = 6;
    o.block_columns = 5;
    const auto res = loopid::era(markov, o);
    REQUIRE(res.status == Status::kSuccess);
    CHECK(res.order == 3);
    CHECK(res.order_rule == "given");
    CHECK(res.block_rows == 6);
    CHECK(res.block_columns == 5);
    CHECK(res.hankel_singular_values.size() == std::min(2 * 6, 4 * 5));
  }
  SECTION("an order above the Hankel rank is kRankDeficient") {
    loopid::EraOptions o;
    o.order = 7;  // the exact Hankel matrix has rank 4
    o.rank_tolerance = 1e-9;
    CHECK(loopid::era(markov, o).status == Status::kRankDeficient);
  }
  SECTION("too few Markov parameters for the Hankel size is kNotEnoughData") {
    loopid::EraOptions o;
    o.block_rows = 20;
    o.block_columns = 20;
    CHECK(loopid::era(markov, o).status == Status::kNotEnoughData);
    std::vector<Eigen::MatrixXd> two(markov.begin(), markov.begin() + 3);
    CHECK(loopid::era(two, loopid::EraOptions()).status == Status::kNotEnoughData);
  }
  SECTION("invalid options are kInvalidInput") {
    loopid::EraOptions o;
    o.rank_tolerance = 2.0;
    CHECK(loopid::era(markov, o).status == Status::kInvalidInput);
  }
}
