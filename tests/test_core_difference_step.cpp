// The difference step of the diagnosis intervals (core/diagnosis/
// intervals.hpp linear_step): kept where the response is linear over it,
// grown where the response reshuffles at small steps.
//
// Seeded families, 40 draws each, N = 300–5000 samples:
// 1. Smooth: r_t(θ) = sin(ω_t θ) a_t, θ0 ∈ [0.2, 3], ω ∈ [0.1, 2]. The step
//    stays at h0 = 1e-4 and the quotient matches the derivative to 1e-3
//    (the forward difference's error is h ω² / 2 of the slope, at most 2e-4
//    here).
// 2. Curved: r_t(θ) = a_t sin(ω θ t), the phase of a long record's sinusoid
//    (ω ∈ [0.5, 2] rad/sample per unit θ, N = 2000–5000): at h0 = 1e-4 the
//    phase at the end moves by 0.1–1 rad, so h0 is not in the linear range.
//    The step must shrink (never grow) and the quotient match the
//    derivative to 25 % (its relative error is about the accepted
//    departure from linearity, ≤ 0.2), where at h0 it is off by more on
//    some draws.
// 3. Reshuffling: r_t(θ) = a θ x_t + b sign(sin(10⁷ θ (t + 1) φ_t)), the
//    second term re-drawn by any step above 1e-6 (as a sign of a simulated
//    motion near rest is), b/a ∈ [1e-4, 2e-3]. At h0 the quotient is off the
//    slope by b√2/(a h0) = 1.4–28 times the slope; the grown step must
//    bring it within 30 % (accepted where the jumps are below a fifth of the
//    linear change over 2h: the error then at most 0.18, plus sampling).
// 4. A kink: r_t(θ) = max(0, x_t − θ) (a clip): few samples cross it over a
//    small step (N h φ(θ) ≤ 0.8 expected within 4 h0), so the step stays
//    small and the quotient is −1{x_t > θ} to 10 % (one crossing sample
//    errs by at most 1 against the slope's norm √(N/2) ≥ 12).
// 5. No response at all (a limit no sample reaches): h0 kept, change zero.

#include <catch2/catch.hpp>
#include <cmath>
#include <functional>
#include <random>

#include "core/diagnosis/intervals.hpp"

using namespace loopid::diagnosis;

namespace {

Eigen::VectorXd gaussian(std::mt19937_64& rng, Eigen::Index n) {
  std::normal_distribution<double> g;
  Eigen::VectorXd v(n);
  for (Eigen::Index i = 0; i < n; ++i) v(i) = g(rng);
  return v;
}

// linear_step on the response r about θ: the step and the quotient at it.
struct Step {
  double h = 0;
  Eigen::VectorXd quotient;
};
Step step_of(const std::function<Eigen::VectorXd(double)>& r, double theta, double h0, double cap) {
  const Eigen::VectorXd r0 = r(theta);
  const auto change = [&](double h, Eigen::VectorXd* dr) {
    *dr = r(theta + h) - r0;
    return true;
  };
  Step s;
  Eigen::VectorXd dr;
  REQUIRE(linear_step(change, h0, cap, &s.h, &dr));
  s.quotient = dr / s.h;
  return s;
}

// ‖q − slope‖ / ‖slope‖.
double off(const Eigen::VectorXd& q, const Eigen::VectorXd& slope) { return (q - slope).norm() / slope.norm(); }

}  // namespace

TEST_CASE("difference step: a smooth response keeps the first step", "[diagnosis][intervals]") {
  double worst = 0;
  for (std::uint64_t seed = 1; seed <= 40; ++seed) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> u01;
    const Eigen::Index N = 300 + static_cast<Eigen::Index>(4700 * u01(rng));
    const double theta = 0.2 + 2.8 * u01(rng);
    Eigen::VectorXd w(N), a = gaussian(rng, N);
    for (Eigen::Index t = 0; t < N; ++t) w(t) = 0.1 + 1.9 * u01(rng);
    const auto r = [&](double th) { return Eigen::VectorXd((w * th).array().sin() * a.array()); };
    const Step st = step_of(r, theta, 1e-4, 0.1);
    CHECK(st.h == 1e-4);
    const Eigen::VectorXd slope = (w * theta).array().cos() * w.array() * a.array();
    worst = std::max(worst, off(st.quotient, slope));
  }
  INFO("worst relative error of the quotient " << worst);
  CHECK(worst <= 1e-3);
}

TEST_CASE("difference step: a curved response shrinks the step", "[diagnosis][intervals]") {
  double worst = 0, naive_worst = 0;
  int shrunk = 0;
  for (std::uint64_t seed = 1; seed <= 40; ++seed) {
    std::mt19937_64 rng(300 + seed);
    std::uniform_real_distribution<double> u01;
    const Eigen::Index N = 2000 + static_cast<Eigen::Index>(3000 * u01(rng));
    const double omega = 0.5 + 1.5 * u01(rng), theta = 0.5 + 1.5 * u01(rng);
    const Eigen::VectorXd a = gaussian(rng, N);
    const Eigen::VectorXd t = Eigen::VectorXd::LinSpaced(N, 1.0, static_cast<double>(N));
    const auto r = [&](double th) { return Eigen::VectorXd((omega * th * t).array().sin() * a.array()); };
    const Eigen::VectorXd slope = (omega * theta * t).array().cos() * (omega * t).array() * a.array();
    const double h0 = 1e-4 * theta;
    naive_worst = std::max(naive_worst, off((r(theta + h0) - r(theta)) / h0, slope));
    const Step st = step_of(r, theta, h0, 0.1 * theta);
    CHECK(st.h <= h0);
    shrunk += st.h < h0;
    worst = std::max(worst, off(st.quotient, slope));
  }
  INFO("quotient at h0 off by up to " << naive_worst << "; at the chosen step by at most " << worst << "; " << shrunk
                                      << " of 40 shrunk");
  CHECK(naive_worst >= 0.3);  // the family is one h0 gets wrong
  CHECK(shrunk >= 10);
  CHECK(worst <= 0.25);
}

TEST_CASE("difference step: a reshuffling response grows the step until it is linear", "[diagnosis][intervals]") {
  double worst = 0, naive_best = HUGE_VAL;
  for (std::uint64_t seed = 1; seed <= 40; ++seed) {
    std::mt19937_64 rng(100 + seed);
    std::uniform_real_distribution<double> u01;
    const Eigen::Index N = 300 + static_cast<Eigen::Index>(4700 * u01(rng));
    const double a = 0.5 + 1.5 * u01(rng), b = a * std::pow(10.0, -4 + std::log10(20.0) * u01(rng));
    const double theta = 0.2 + 0.8 * u01(rng);
    const Eigen::VectorXd x = gaussian(rng, N);
    Eigen::VectorXd phi(N);
    for (Eigen::Index t = 0; t < N; ++t) phi(t) = 0.5 + u01(rng);
    const auto r = [&](double th) {
      Eigen::VectorXd v = a * th * x;
      for (Eigen::Index t = 0; t < N; ++t) v(t) += b * (std::sin(1e7 * th * static_cast<double>(t + 1) * phi(t)) > 0 ? 1 : -1);
      return v;
    };
    const Eigen::VectorXd slope = a * x;
    naive_best = std::min(naive_best, off((r(theta + 1e-4) - r(theta)) / 1e-4, slope));
    const Step st = step_of(r, theta, 1e-4, 0.1);
    CHECK(st.h > 1e-4);
    CHECK(st.h <= 0.1);
    worst = std::max(worst, off(st.quotient, slope));
  }
  INFO("quotient at the first step off by at least " << naive_best << "; at the grown step by at most " << worst);
  CHECK(naive_best >= 1.0);  // the family is one the first step gets wrong
  CHECK(worst <= 0.3);
}

TEST_CASE("difference step: a kink keeps a small step; no response keeps the first", "[diagnosis][intervals]") {
  double worst = 0;
  for (std::uint64_t seed = 1; seed <= 40; ++seed) {
    std::mt19937_64 rng(200 + seed);
    std::uniform_real_distribution<double> u01;
    const Eigen::Index N = 300 + static_cast<Eigen::Index>(4700 * u01(rng));
    const Eigen::VectorXd x = gaussian(rng, N);
    const double theta = -1 + 2 * u01(rng);
    const auto r = [&](double th) { return Eigen::VectorXd((x.array() - th).max(0.0)); };
    const Step st = step_of(r, theta, 1e-4, 0.1);
    CHECK(st.h <= 1.6e-3);
    const Eigen::VectorXd slope = -(x.array() > theta).cast<double>();
    worst = std::max(worst, off(st.quotient, slope));

    // A limit beyond every sample: no change at h0, none sought further.
    const auto none = [&](double, Eigen::VectorXd* d) {
      *d = Eigen::VectorXd::Zero(N);
      return true;
    };
    double h = 0;
    Eigen::VectorXd dr;
    REQUIRE(linear_step(none, 1e-4, 0.1, &h, &dr));
    CHECK(h == 1e-4);
    CHECK(dr.squaredNorm() == 0);
  }
  INFO("worst relative error of the kink's quotient " << worst);
  CHECK(worst <= 0.1);
  // A response that cannot be evaluated at h0 fails.
  double h = 0;
  Eigen::VectorXd dr;
  CHECK_FALSE(linear_step([](double, Eigen::VectorXd*) { return false; }, 1e-4, 0.1, &h, &dr));
}
