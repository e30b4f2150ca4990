// Summary modes (api/mode_summary.hpp): a complex-conjugate pair of the
// result's `modes` is one mode for a reader; the JSON keeps both entries.

#include <catch2/catch.hpp>

#include <cmath>

#include "api/mode_summary.hpp"
#include "api/result_json.hpp"
#include "core/model/state_space.hpp"

namespace {

using nlohmann::json;

json mode(double re, double im, double hz, double zeta, bool stable = true) {
  return {{"eigenvalue", {re, im}}, {"frequency_hz", hz}, {"damping_ratio", zeta}, {"stable", stable}};
}

}  // namespace

TEST_CASE("summary_modes lists a complex pair once, real and lone eigenvalues as they are", "[api][modes]") {
  const json modes = json::array({mode(0.9, -0.2, 3.0, 0.1), mode(0.5, 0.0, 0.0, 1.0), mode(0.9, 0.2, 3.0, 0.1),
                                  mode(1.1, 0.3, 5.0, -0.02, false),
                                  json{{"eigenvalue", {nullptr, nullptr}}, {"frequency_hz", nullptr}}});
  const auto s = loopid::api::summary_modes(modes);
  REQUIRE(s.size() == 4);
  CHECK(s[0].real == 0.5);
  CHECK_FALSE(s[0].pair);
  CHECK(s[1].real == 0.9);
  CHECK(s[1].imag == 0.2);
  CHECK(s[1].pair);
  CHECK(s[1].frequency_hz == 3.0);
  // 1.1 + 0.3i has no conjugate in the list: kept, with its sign, not a pair.
  CHECK(s[2].imag == 0.3);
  CHECK_FALSE(s[2].pair);
  CHECK_FALSE(s[2].stable);
  CHECK(std::isnan(s[3].frequency_hz));
  CHECK(loopid::api::summary_modes(json()).empty());
}

TEST_CASE("summary_modes of a model's modes: one entry per pair or real pole", "[api][modes]") {
  // Two lightly damped pairs and a real pole: 5 eigenvalues, 3 summary modes.
  loopid::StateSpace s;
  s.dt = 0.01;
  s.A = Eigen::MatrixXd::Zero(5, 5);
  s.A.block(0, 0, 2, 2) << 0.94, 0.24, -0.24, 0.94;
  s.A.block(2, 2, 2, 2) << 0.57, 0.72, -0.72, 0.57;
  s.A(4, 4) = 0.8;
  s.B = Eigen::MatrixXd::Ones(5, 1);
  s.C = Eigen::MatrixXd::Ones(1, 5);
  s.D = Eigen::MatrixXd::Zero(1, 1);
  const json modes = loopid::api::modes_json(loopid::modes(s));
  REQUIRE(modes.size() == 5);
  const auto sm = loopid::api::summary_modes(modes);
  REQUIRE(sm.size() == 3);
  int pairs = 0;
  for (const auto& m : sm) pairs += m.pair ? 1 : 0;
  CHECK(pairs == 2);
  for (const auto& m : sm)
    if (m.pair) CHECK(m.imag > 0);
}
