// Diagnosis on measured data (data/real, README there) against simple
// physical priors. How each prior was built is stated with it (and in
// tests/real/make_priors.py, which writes the same priors as JSON for
// `loopid diagnose DATA.csv --prior PRIOR.json --validate VALID.csv`).
// Each case asserts the cause physics predicts and a parameter range that
// follows from the rig's documented values.

#include <catch2/catch.hpp>

#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "core/diagnosis/diagnose.hpp"
#include "core/okid/identify.hpp"
#include "support/real_data.hpp"

using namespace loopid;

namespace {

using loopid::testing::read_columns;
using loopid::testing::real_path;

// SISO dataset from columns (0-based; r < 0: no reference), rows [begin, begin + len).
Dataset siso(const Eigen::MatrixXd& cols, int r, int u, int y, Eigen::Index begin, Eigen::Index len, double dt) {
  Dataset d;
  d.dt = dt;
  d.u = cols.col(u).segment(begin, len).transpose();
  d.y = cols.col(y).segment(begin, len).transpose();
  if (r >= 0) d.r = cols.col(r).segment(begin, len).transpose();
  else d.r.resize(0, len);
  d.fill_default_names();
  return d;
}

StateSpace continuous_model(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& C, double dt) {
  StateSpace s;
  s.A = A;
  s.B = B;
  s.C = C;
  s.D = Eigen::MatrixXd::Zero(C.rows(), B.cols());
  return c2d_zoh(s, dt);
}

// As `loopid diagnose` with --validate: the identified model of the
// identification data supplies missing-mode candidates; the validation file
// does not continue the record.
DiagnosisResult run(const StateSpace& prior, const Controller* ctrl, const Dataset& id, const Dataset& val) {
  const IdentifyResult idr = identify(id, nullptr, IdentifyOptions());
  DiagnosisOptions o;
  o.validation_continues = false;
  return diagnose(prior, "prior", id, val, id.samples(), ctrl,
                  idr.status == Status::kSuccess ? &idr.model : nullptr, o);
}

std::string describe(const DiagnosisResult& d) {
  std::ostringstream o;
  o << "fit before " << d.fit_percent_before.transpose();
  if (d.input_fit_percent_before.size()) o << " (input " << d.input_fit_percent_before.transpose() << ")";
  for (const Finding& f : d.findings) {
    o << "\n  " << to_string(f.cause) << ": gain " << f.rank_gain << ", after " << f.fit_percent_after.transpose();
    for (const auto& [k, v] : f.parameters) {
      o << ", " << k << " =";
      for (double x : v) o << " " << x;
    }
    o << " | " << f.evidence;
  }
  return o.str();
}

const Finding* find(const DiagnosisResult& d, Cause c) {
  for (const Finding& f : d.findings)
    if (f.cause == c) return &f;
  return nullptr;
}

}  // namespace

// EMPS (README §9): closed loop, r = qg, u = vir [V], y = qm [m], 1 ms.
// Prior: the rigid cart M q'' + Fv q' = gtau vir with the benchmark's
// M = 95.1089 kg, Fv = 203.5034 N s/m, gtau = 35.15065188 N/V, and neither
// the Coulomb friction Fc = 20.3935 N nor the offset -3.1648 N of the
// reference model. Controller: the documented PD,
//   vir = kp kv (qg - qm) - kv (qm(k) - qm(k-2)) / (2 dt), kp = 160.18, kv = 243.45.
// Validation: the pulses file; the pulses enter at the drive input
// (vir = law + 1.014 pulses), i.e. as the reference qg + 1.014 pulses/(kp kv).
// Physics: the largest effect left out is Coulomb friction, Fc/gtau = 0.580 V
// at the input; the diagnosis must name friction with that level (+-25 %).
TEST_CASE("diagnosis of the EMPS rig against a rigid-body prior finds Coulomb friction", "[real][diagnose]") {
  const double dt = 1e-3, M = 95.1089, Fv = 203.5034, gtau = 35.15065188, kp = 160.18, kv = 243.45;
  const Eigen::Index N = 20000;  // what the service diagnoses of a long record
  const Eigen::MatrixXd est = read_columns(real_path("emps/emps_estimation.txt"));
  Eigen::MatrixXd pul = read_columns(real_path("emps/emps_validation_pulses.txt"));
  REQUIRE(est.rows() >= N);
  REQUIRE(pul.rows() >= N);
  pul.col(1) += 1.014 / (kp * kv) * pul.col(4);
  const Dataset id = siso(est, 1, 2, 3, 0, N, dt), val = siso(pul, 1, 2, 3, 0, N, dt);
  Eigen::MatrixXd A(2, 2), B(2, 1), C(1, 2);
  A << 0, 1, 0, -Fv / M;
  B << 0, gtau / M;
  C << 1, 0;
  const StateSpace prior = continuous_model(A, B, C, dt);
  // Controller state [qm(k-1), qm(k-2)], inputs [r; y].
  Eigen::MatrixXd Ac(2, 2), Bc(2, 2), Cc(1, 2), Dc(1, 2);
  Ac << 0, 0, 1, 0;
  Bc << 0, 1, 0, 0;
  Cc << 0, kv / (2 * dt);
  Dc << kp * kv, -kp * kv - kv / (2 * dt);
  Controller ctrl = state_space_controller(Ac, Bc, Cc, Dc, {0, 1}, 1, 1);
  const DiagnosisResult d = run(prior, &ctrl, id, val);
  INFO(describe(d));
  REQUIRE(d.status == Status::kSuccess);
  REQUIRE(d.simulation == SimulationMode::kClosedLoop);  // the prior integrates
  REQUIRE_FALSE(d.findings.empty());
  const Finding& top = d.findings.front();
  CHECK(std::string(to_string(top.cause)) == "friction");
  if (top.cause == Cause::kFriction) {
    const double level = top.parameters.at("level").at(0);
    CHECK(std::abs(level - 20.3935 / gtau) <= 0.25 * 20.3935 / gtau);
    // The control effort is where the rigid model is wrong (the position fits
    // within 0.1 % either way): at least 10 points of input fit gained.
    CHECK(top.rank_gain >= 10.0);
  }
}

// Cascaded tanks (README §10): u pump voltage, y lower-tank level, Ts 4 s.
// Prior: the linearised two-tank model, two lags in series,
// K/((t1 s + 1)(t2 s + 1)) with K = 4.587, t1 = 169.2 s, t2 = 49.5 s, the
// least-squares fit of that structure to the deviations of the estimation
// record from its means (u0 = 2.8 V, y0 = 5.583 V); like every linearised
// model it is written in deviations, and the diagnosis sees the raw signals.
// Physics: Torricelli outflow makes the level grow with the square of the
// flow, so the linear model through the origin misses the operating point:
// y0 = K (u0 + d) gives an input offset d = y0/K - u0 = -1.58 V (a pump
// threshold below which the lower tank stays empty); +-25 %.
TEST_CASE("diagnosis of the cascaded tanks against a linearised prior finds the operating-point offset",
          "[real][diagnose]") {
  const double dt = 4.0, K = 4.5867479, t1 = 169.18356, t2 = 49.522245;
  const Eigen::MatrixXd c = read_columns(real_path("cascaded_tanks/cascaded_tanks_uEst_uVal_yEst_yVal.txt"));
  REQUIRE(c.rows() == 1024);
  const Dataset id = siso(c, -1, 0, 2, 0, 1024, dt), val = siso(c, -1, 1, 3, 0, 1024, dt);
  Eigen::MatrixXd A(2, 2), B(2, 1), C(1, 2);
  A << -1 / t1, 0, 1 / t2, -1 / t2;
  B << K / t1, 0;
  C << 0, 1;
  const DiagnosisResult d = run(continuous_model(A, B, C, dt), nullptr, id, val);
  INFO(describe(d));
  REQUIRE(d.status == Status::kSuccess);
  REQUIRE_FALSE(d.findings.empty());
  const Finding& top = d.findings.front();
  // The record starts with both tanks nearly empty (at rest), so the start
  // transient tells the input offset from the output offset.
  CHECK(std::string(to_string(top.cause)) == "input_offset");
  if (top.cause == Cause::kInputOffset) {
    const double expected = 5.5827291 / K - 2.8;
    CHECK(std::abs(top.parameters.at("offset").at(0) - expected) <= 0.25 * std::abs(expected));
    CHECK(top.rank_gain >= 10.0);
  }
}

// Hair dryer (README §2): u heater voltage, y outlet temperature, Ts 0.08 s,
// open loop; both detrended with the means of the identification half
// (samples 1-500; validation 501-1000), as the reference studies do.
// Prior: a delay-free first-order thermal lag K/(tau s + 1), K = 1.140 and
// tau = 0.780 s fitted by least squares (simulation error) to the first half.
// Physics: the air takes a few samples to reach the thermocouple (dead time),
// and the lag is more than one thermal capacity. The diagnosis ranks an added
// well-damped mode first (the better single extension on held-out data, as it
// both shortens the lag and stands in for the dead time) and lists the delay:
// 2-3 samples on top of the sample of the zero-order hold (0.24-0.32 s of dead
// time in all), a significant gain of at least 5 points.
TEST_CASE("diagnosis of the hair dryer against a delay-free first-order prior finds the dead time",
          "[real][diagnose]") {
  const double dt = 0.08, K = 1.14028672, tau = 0.77988241;
  Eigen::MatrixXd c = read_columns(real_path("hair_dryer/dryer.dat"));
  REQUIRE(c.rows() == 1000);
  const Eigen::RowVectorXd mean = c.topRows(500).colwise().mean();
  c.rowwise() -= mean;
  const Dataset id = siso(c, -1, 0, 1, 0, 500, dt), val = siso(c, -1, 0, 1, 500, 500, dt);
  const DiagnosisResult d = run(continuous_model(Eigen::MatrixXd::Constant(1, 1, -1 / tau),
                                                 Eigen::MatrixXd::Constant(1, 1, K / tau),
                                                 Eigen::MatrixXd::Identity(1, 1), dt),
                                nullptr, id, val);
  INFO(describe(d));
  REQUIRE(d.status == Status::kSuccess);
  REQUIRE_FALSE(d.findings.empty());
  const std::string top = to_string(d.findings.front().cause);
  CHECK((top == "missing_mode" || top == "input_delay"));
  const Finding* delay = find(d, Cause::kInputDelay);
  REQUIRE(delay != nullptr);
  const double samples = delay->parameters.at("samples").at(0);
  CHECK(samples >= 2.0);
  CHECK(samples <= 3.0);
  CHECK(delay->rank_gain >= 5.0);
  CHECK(delay->p_value <= 1e-3);
}
