// The expected nonlinearities under Gaussian noise
// (core/diagnosis/noise_expectation.hpp) against Monte-Carlo means: seeded
// draws of the point x, the noise s (0.01–3) and the limits (a side at
// ±inf on some draws), 200 000 noise samples each. The closed form must lie
// within 5 standard errors of the sample mean (a standard error is at most
// s/√n: each nonlinearity is 1-Lipschitz, so its spread is at most the
// noise's; 5 of them: 40 draws × 3 functions pass by chance with
// probability above 0.9999 when the formula is right), and equal the
// noise-free nonlinearity at s = 0.

#include <catch2/catch.hpp>
#include <cmath>
#include <random>

#include "core/diagnosis/noise_expectation.hpp"

using namespace loopid::diagnosis;

TEST_CASE("expected nonlinearities under Gaussian noise match Monte-Carlo means", "[diagnosis][noise]") {
  std::mt19937_64 rng(20261224);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  std::normal_distribution<double> normal(0.0, 1.0);
  const int n = 200000;
  double worst = 0;
  for (int draw = 0; draw < 40; ++draw) {
    const double s = std::exp(std::log(0.01) + uni(rng) * std::log(300.0));
    const double x = (uni(rng) * 2 - 1) * 3;
    const double low = uni(rng) < 0.2 ? -HUGE_VAL : -uni(rng) * 2;
    const double high = uni(rng) < 0.2 ? HUGE_VAL : uni(rng) * 2;
    const double w = uni(rng) * 1.5;
    double clip = 0, dz = 0, sg = 0;
    for (int k = 0; k < n; ++k) {
      const double X = x + s * normal(rng);
      clip += std::fmin(std::fmax(X, low), high);
      dz += (X > 0 ? 1.0 : -1.0) * std::fmax(std::abs(X) - w, 0.0);
      sg += X > 0 ? 1.0 : (X < 0 ? -1.0 : 0.0);
    }
    const double se = std::max(s, 1e-300) / std::sqrt(static_cast<double>(n));
    INFO("draw " << draw << ": x " << x << " s " << s << " [" << low << ", " << high << "] w " << w);
    CHECK(std::abs(expected_clip(x, low, high, s) - clip / n) <= 5 * se);
    CHECK(std::abs(expected_dead_zone(x, w, s) - dz / n) <= 5 * se);
    // The sign's spread is at most 1: its standard error is at most 1/√n.
    CHECK(std::abs(expected_sign(x, s) - sg / n) <= 5 / std::sqrt(static_cast<double>(n)));
    worst = std::max(worst, std::abs(expected_clip(x, low, high, s) - clip / n) / se);
    // Without noise: the nonlinearity itself.
    CHECK(expected_clip(x, low, high, 0.0) == std::fmin(std::fmax(x, low), high));
    CHECK(expected_dead_zone(x, w, 0.0) == (x > 0 ? 1.0 : -1.0) * std::fmax(std::abs(x) - w, 0.0));
    CHECK(expected_sign(x, 0.0) == (x > 0 ? 1.0 : -1.0));
  }
  // Far from every kink the noise changes nothing (to rounding).
  CHECK(expected_clip(0.0, -50.0, 50.0, 1.0) == Approx(0.0).margin(1e-12));
  CHECK(expected_dead_zone(60.0, 1.0, 1.0) == Approx(59.0).epsilon(1e-14));
  CHECK(expected_sign(-40.0, 1.0) == -1.0);
  INFO("worst clip deviation " << worst << " standard errors");
  CHECK(worst < 5);
}
