// The extended model (core/diagnosis/diagnose.hpp): its linear part as one
// state-space model, its simulator, and the initial-state least squares every
// candidate is costed with (core/diagnosis/evaluation.hpp).

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <numeric>

#include "core/diagnosis/evaluation.hpp"
#include "core/diagnosis/noise_expectation.hpp"
#include "core/model/simulate.hpp"

namespace loopid {

using diagnosis::controller_states;
using diagnosis::expected_clip;
using diagnosis::expected_dead_zone;
using diagnosis::expected_sign;
using diagnosis::has_disturbance;

StateSpace ExtendedModel::linear_model() const {
  StateSpace out = plant;
  const Eigen::Index n = plant.order(), m = plant.num_inputs(), q = plant.num_outputs();
  Eigen::MatrixXd B = plant.B, D = plant.D;
  if (input_gain.size() == m) {
    B = B * input_gain.asDiagonal();
    D = D * input_gain.asDiagonal();
  }
  out.K.resize(0, 0);
  out.F.resize(0, 0);
  Eigen::Index nd = 0;
  for (Eigen::Index j = 0; j < m; ++j) nd += std::max(0, input_delay(j));
  if (nd == 0) {
    out.B = B;
    out.D = D;
    return out;
  }
  // A shift register per delayed input j: s_1+ = u_j, s_{i+1}+ = s_i; the
  // plant sees s_{d_j} (an undelayed input enters B and D directly).
  const Eigen::Index N = n + nd;
  out.A = Eigen::MatrixXd::Zero(N, N);
  out.B = Eigen::MatrixXd::Zero(N, m);
  out.C = Eigen::MatrixXd::Zero(q, N);
  out.D = Eigen::MatrixXd::Zero(q, m);
  out.A.topLeftCorner(n, n) = plant.A;
  out.C.leftCols(n) = plant.C;
  Eigen::Index next = n;
  for (Eigen::Index j = 0; j < m; ++j) {
    const int dj = std::max(0, input_delay(j));
    if (dj == 0) {
      out.B.block(0, j, n, 1) = B.col(j);
      out.D.col(j) = D.col(j);
      continue;
    }
    out.B(next, j) = 1.0;
    for (int i = 1; i < dj; ++i) out.A(next + i, next + i - 1) = 1.0;
    const Eigen::Index last = next + dj - 1;
    out.A.block(0, last, n, 1) = B.col(j);
    out.C.col(last) = D.col(j);
    next += dj;
  }
  return out;
}

namespace {

// The input stage u_d → u_a at absolute sample kk, in place (the delay is
// handled by the caller).
struct InputStage {
  const ExtendedModel& m;
  void apply(Eigen::VectorXd& u, double velocity, Eigen::Index kk) const {
    const Eigen::Index n = u.size();
    if (m.input_offset.size() == n) u += m.input_offset;
    const bool noisy = m.input_noise.size() == n;
    if (m.saturation.size() == n)
      for (Eigen::Index j = 0; j < n; ++j)
        u(j) = expected_clip(u(j), -m.saturation(j), m.saturation(j), noisy ? m.input_noise(j) : 0.0);
    if (m.dead_zone.size() == n)
      for (Eigen::Index j = 0; j < n; ++j) u(j) = expected_dead_zone(u(j), m.dead_zone(j), noisy ? m.input_noise(j) : 0.0);
    if (m.friction.size() == n) u -= m.friction * expected_sign(velocity, m.velocity_noise);
    if (m.input_gain.size() == n) u.array() *= m.input_gain.array();
    if (m.change_sample >= 0 && kk >= m.change_sample && m.change_ratio.size() == n) u.array() *= m.change_ratio.array();
  }
};

}  // namespace

ExtendedSignals simulate_extended(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                                  const Eigen::VectorXd& z0, Eigen::Index sample_offset, const CancelToken* cancel) {
  const StateSpace& P = model.plant;
  const Eigen::Index n = P.order(), m = P.num_inputs(), q = P.num_outputs(), N = data.samples();
  const bool closed = controller != nullptr && !controller->empty();
  const Eigen::Index nc = closed ? controller_states(controller) : 0;
  const Eigen::Index nd = has_disturbance(model) ? 2 * q : 0;
  LOOPID_THROW_UNLESS(z0.size() == 0 || z0.size() == n + nc + nd,
                      "initial state has " + std::to_string(z0.size()) + " entries, expected " +
                          std::to_string(n + nc + nd));
  Eigen::VectorXd x = z0.size() ? Eigen::VectorXd(z0.head(n)) : Eigen::VectorXd::Zero(n);
  Eigen::MatrixXd dist = Eigen::MatrixXd::Zero(q, 2);
  const bool disturbance = model.disturbance_omega > 0;
  if (disturbance && model.disturbance_known && model.disturbance_amplitude.rows() == q &&
      model.disturbance_amplitude.cols() == 2)
    dist = model.disturbance_amplitude;
  if (nd > 0 && z0.size()) {
    dist.col(0) = z0.segment(n + nc, q);
    dist.col(1) = z0.segment(n + nc + q, q);
  }
  Eigen::MatrixXd r;
  if (closed) {
    r = data.reference();
    LOOPID_THROW_UNLESS(r.rows() == m && r.cols() == N, "closed-loop simulation needs the reference r");
  }
  ExtendedSignals out;
  out.y.setZero(q, N);
  out.u.setZero(m, N);
  const InputStage stage{model};
  const bool friction = model.friction.size() == m && model.velocity_output >= 0 && model.velocity_output < q;
  const Eigen::Index vj = friction ? model.velocity_output : 0;
  const bool measured_velocity = friction && model.velocity_measured && data.y.rows() == q;
  const Eigen::VectorXd yoff = model.output_offset.size() == q ? model.output_offset : Eigen::VectorXd::Zero(q);
  const bool clips = model.output_low.size() == q && model.output_high.size() == q;
  // The measured output: clipped by the sensor's range.
  const bool noisy_output = clips && model.output_noise.size() == q;
  auto measure = [&](Eigen::VectorXd& y) {
    if (!clips) return;
    for (Eigen::Index i = 0; i < q; ++i)
      y(i) = expected_clip(y(i), model.output_low(i), model.output_high(i), noisy_output ? model.output_noise(i) : 0.0);
  };
  const Eigen::Index span = measured_velocity ? std::max(0, model.velocity_span) : 0;
  double cx_prev = 0.0;
  std::unique_ptr<ControllerRunner> runner;
  if (closed)
    runner = std::make_unique<ControllerRunner>(
        *controller, N, nc > 0 && z0.size() ? Eigen::VectorXd(z0.segment(n, nc)) : Eigen::VectorXd());
  const Eigen::MatrixXd Dy = closed ? runner->y_feedthrough() : Eigen::MatrixXd();
  const bool has_D = P.D.size() > 0 && P.D.cwiseAbs().maxCoeff() > 0;
  const bool has_Dy = closed && Dy.size() > 0 && Dy.cwiseAbs().maxCoeff() > 0;
  Eigen::VectorXi dj(m);
  for (Eigen::Index j = 0; j < m; ++j) dj(j) = std::max(0, model.input_delay(j));
  const bool any_delay = m > 0 && dj.maxCoeff() > 0;
  // Every input delayed: y(k) does not depend on the current command.
  const bool all_delayed = m > 0 && dj.minCoeff() > 0;
  const bool algebraic = closed && !all_delayed && has_Dy && has_D;
  const double limit = 1e12;
  Eigen::VectorXd cx(q), extra(q), ua(m), ucmd(m), yk(q), ff(m), next(m), xn(n);
  CancelPoller poller(cancel, "extended-model simulation");
  const double step_units = closed ? closed_loop_step_units(n, m, q, *controller)
                                   : closed_loop_step_units(n, m, q, Controller());
  CancelStride stride(poller, step_units + static_cast<double>(algebraic ? 50 * q * m : 0));
  for (Eigen::Index k = 0; k < N; ++k) {
    stride.at(k);
    const Eigen::Index kk = k + sample_offset;
    cx.noalias() = P.C * x;
    double v = 0.0;
    if (measured_velocity) {
      // Causal: the measurement up to k only (a later sample would let the
      // extension predict the noise).
      const Eigen::Index h = std::max<Eigen::Index>(1, span);
      v = k == 0 ? 0.0 : data.y(vj, k) - data.y(vj, std::max<Eigen::Index>(0, k - h));
    } else if (friction) {
      v = model.velocity_is_output ? cx(vj) : (k == 0 ? 0.0 : cx(vj) - cx_prev);
      cx_prev = cx(vj);
    }
    extra = yoff;
    if (disturbance) {
      const double w = model.disturbance_omega * static_cast<double>(kk);
      extra += dist.col(0) * std::cos(w) + dist.col(1) * std::sin(w);
    }
    // u_d: the delayed command (zero before the record: the rig at rest).
    auto delayed_into = [&](const Eigen::VectorXd& now, Eigen::VectorXd& dst) {
      if (!any_delay) {
        dst = now;
        return;
      }
      dst.resize(m);
      for (Eigen::Index j = 0; j < m; ++j)
        dst(j) = dj(j) == 0 ? now(j) : (k >= dj(j) ? out.u(j, k - dj(j)) : 0.0);
    };
    if (!closed) {
      ucmd = data.u.col(k);
      delayed_into(ucmd, ua);
      stage.apply(ua, v, kk);
      yk = cx + extra;
      if (has_D) yk.noalias() += P.D * ua;
      measure(yk);
    } else {
      runner->feedforward_into(r.col(k).data(), ff);
      if (!algebraic) {
        if (all_delayed) {
          // y does not depend on the current command.
          delayed_into(ff, ua);
          stage.apply(ua, v, kk);
          yk = cx + extra;
          if (has_D) yk.noalias() += P.D * ua;
          measure(yk);
          ucmd = ff;
          if (has_Dy) ucmd.noalias() += Dy * yk;
        } else {
          // D = 0 or Dy = 0: no algebraic loop.
          yk = cx + extra;
          if (has_Dy) measure(yk);  // final: Dy ≠ 0 means D = 0 here
          ucmd = ff;
          if (has_Dy) ucmd.noalias() += Dy * yk;
          delayed_into(ucmd, ua);
          stage.apply(ua, v, kk);
          if (has_D) yk.noalias() += P.D * ua;
          if (!has_Dy) measure(yk);
        }
      } else {
        ucmd = ff + Dy * (cx + extra);
        for (int it = 0; it < 50; ++it) {
          delayed_into(ucmd, ua);
          stage.apply(ua, v, kk);
          yk = cx + P.D * ua + extra;
          measure(yk);
          next = ff + Dy * yk;
          const double change = (next - ucmd).norm();
          ucmd = next;
          if (!(change > 1e-13 * (1.0 + ucmd.norm()))) break;
        }
        delayed_into(ucmd, ua);
        stage.apply(ua, v, kk);
        yk = cx + P.D * ua + extra;
        measure(yk);
      }
      runner->update(r.col(k), yk, ucmd);
    }
    out.u.col(k) = ucmd;
    out.y.col(k) = yk;
    xn.noalias() = P.A * x;
    xn.noalias() += P.B * ua;
    x.swap(xn);
    if (!(x.cwiseAbs().maxCoeff() < limit)) {
      out.diverged = true;
      out.y.rightCols(N - k - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
      out.u.rightCols(N - k - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
      break;
    }
  }
  return out;
}

}  // namespace loopid
