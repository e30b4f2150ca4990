// The frequency method on closed-loop time data of open-loop unstable plants
// (core/methods/frequency/pipeline.cpp identify_frequency_data): the FRF fit
// keeps its poles inside the unit circle, so the unstable real pole comes
// out at 1 (or folded inside) and the refinement from it may not move; the
// pipeline also starts from OCID's model at the same order and keeps the
// lower one-step error. Family: the coverage test's SISO unstable families
// (tests/support/coverage.hpp: order 3–6, damping 0.005–0.3, dt 1e-3–1 s,
// 2 000–50 000 samples, noise 3–30 %, white and coloured), seeds 1–10 each.
// Where the order is the true one, the model must have the truth's number of
// poles outside the unit circle, the nearest within half the true pole's
// distance from the circle (a pole held at 1 is a whole distance off; OCID
// places it within 1e-4 to 6e-3 on these records).

#include <catch2/catch.hpp>
#include <cmath>

#include "core/methods/frequency.hpp"
#include "support/coverage.hpp"

using namespace loopid;
using namespace loopid::testing;

namespace {

int outside_unit_circle(const Eigen::VectorXcd& p) {
  int k = 0;
  for (Eigen::Index i = 0; i < p.size(); ++i) k += std::abs(p(i)) > 1.0;
  return k;
}

}  // namespace

TEST_CASE("frequency method on closed-loop data keeps an open-loop unstable plant's pole", "[frequency]") {
  int judged = 0;
  for (const CoverageFamily& f : coverage_families()) {
    if (!f.unstable || f.outputs != 1) continue;
    for (std::uint64_t seed = 1; seed <= 10; ++seed) {
      const Experiment ex = coverage_experiment(f, seed);
      IdentifyOptions io;
      io.uncertainty.enabled = false;
      const IdentifyResult r =
          identify_frequency_data(ex.data, nullptr, io, FrequencyOptions(), WelchOptions()).result;
      INFO(f.name << " seed " << seed << ": " << r.message << " / " << r.refinement.message);
      REQUIRE(r.status == Status::kSuccess);
      if (r.model.order() != ex.truth.plant.order()) continue;
      ++judged;
      const Eigen::VectorXcd tp = ex.truth.plant.poles(), ep = r.model.poles();
      CHECK(outside_unit_circle(ep) == outside_unit_circle(tp));
      for (Eigen::Index i = 0; i < tp.size(); ++i) {
        if (std::abs(tp(i)) <= 1.0) continue;
        double nearest = HUGE_VAL;
        for (Eigen::Index j = 0; j < ep.size(); ++j) nearest = std::min(nearest, std::abs(ep(j) - tp(i)));
        INFO("true pole " << tp(i) << ", poles " << ep.transpose());
        CHECK(nearest <= 0.5 * (std::abs(tp(i)) - 1.0));
      }
    }
  }
  CHECK(judged >= 14);  // the order is right in about 80 % of these runs
}
