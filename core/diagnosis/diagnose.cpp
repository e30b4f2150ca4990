#include "core/diagnosis/diagnose.hpp"

#include <algorithm>
#include <cmath>
#include <complex>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <numeric>
#include <sstream>

#include "core/model/simulate.hpp"

namespace loopid {

const char* to_string(Cause cause) {
  switch (cause) {
    case Cause::kNone: return "none";
    case Cause::kMissingMode: return "missing_mode";
    case Cause::kInputDelay: return "input_delay";
    case Cause::kOutputOffset: return "output_offset";
    case Cause::kInputOffset: return "input_offset";
    case Cause::kGainError: return "gain_error";
    case Cause::kInputSaturation: return "input_saturation";
    case Cause::kFriction: return "friction";
    case Cause::kTimeVariation: return "time_variation";
    case Cause::kPeriodicDisturbance: return "periodic_disturbance";
  }
  return "none";
}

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

constexpr double kInf = std::numeric_limits<double>::infinity();
// Order of the AR whitening filter of the significance test: enough for the
// closed-loop noise response of a plant and an observer-based controller of
// a few states each.
constexpr int kWhiteningOrder = 20;

double sign(double v) { return v > 0 ? 1.0 : (v < 0 ? -1.0 : 0.0); }

Eigen::Index controller_states(const Controller* c) {
  return (c != nullptr && c->form == Controller::Form::kStateSpace) ? c->order() : 0;
}

// Disturbance coefficients that are part of the initial state z0.
bool has_disturbance(const ExtendedModel& m) { return m.disturbance_omega > 0 && !m.disturbance_known; }

// The input stage u_d → u_a at absolute sample kk, in place (the delay is
// handled by the caller).
struct InputStage {
  const ExtendedModel& m;
  void apply(Eigen::VectorXd& u, double velocity, Eigen::Index kk) const {
    const Eigen::Index n = u.size();
    if (m.input_offset.size() == n) u += m.input_offset;
    if (m.saturation.size() == n)
      for (Eigen::Index j = 0; j < n; ++j) u(j) = std::clamp(u(j), -m.saturation(j), m.saturation(j));
    if (m.friction.size() == n) u -= m.friction * sign(velocity);
    if (m.input_gain.size() == n) u.array() *= m.input_gain.array();
    if (m.change_sample >= 0 && kk >= m.change_sample && m.change_ratio.size() == n) u.array() *= m.change_ratio.array();
  }
};

}  // namespace

ExtendedSignals simulate_extended(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                                  const Eigen::VectorXd& z0, Eigen::Index sample_offset) {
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
  for (Eigen::Index k = 0; k < N; ++k) {
    const Eigen::Index kk = k + sample_offset;
    cx.noalias() = P.C * x;
    double v = 0.0;
    if (measured_velocity) {
      v = k == 0 ? 0.0 : data.y(vj, k) - data.y(vj, k - 1);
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
    } else {
      ff = runner->feedforward(r.col(k));
      if (!algebraic) {
        if (all_delayed) {
          // y does not depend on the current command.
          delayed_into(ff, ua);
          stage.apply(ua, v, kk);
          yk = cx + extra;
          if (has_D) yk.noalias() += P.D * ua;
          ucmd = ff;
          if (has_Dy) ucmd.noalias() += Dy * yk;
        } else {
          // D = 0 or Dy = 0: no algebraic loop.
          yk = cx + extra;
          ucmd = ff;
          if (has_Dy) ucmd.noalias() += Dy * yk;
          delayed_into(ucmd, ua);
          stage.apply(ua, v, kk);
          if (has_D) yk.noalias() += P.D * ua;
        }
      } else {
        ucmd = ff + Dy * (cx + extra);
        for (int it = 0; it < 50; ++it) {
          delayed_into(ucmd, ua);
          stage.apply(ua, v, kk);
          next = ff + Dy * (cx + P.D * ua + extra);
          const double change = (next - ucmd).norm();
          ucmd = next;
          if (!(change > 1e-13 * (1.0 + ucmd.norm()))) break;
        }
        delayed_into(ucmd, ua);
        stage.apply(ua, v, kk);
        yk = cx + P.D * ua + extra;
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

namespace {

double channel_std(const Eigen::RowVectorXd& s) {
  const double mu = s.mean();
  return std::sqrt((s.array() - mu).square().mean());
}

// Scaled, stacked signals: y rows scaled by 1/std(measured y), then (closed
// loop) u rows by 1/std(measured u).
struct Scaling {
  Eigen::VectorXd sy, su;
  bool with_u = false;
  Scaling(const Dataset& d, bool closed) : with_u(closed) {
    sy.resize(d.num_outputs());
    for (int i = 0; i < d.num_outputs(); ++i) {
      const double s = channel_std(d.y.row(i));
      sy(i) = s > 0 ? 1.0 / s : 1.0;
    }
    su.resize(closed ? d.num_inputs() : 0);
    for (Eigen::Index i = 0; i < su.size(); ++i) {
      const double s = channel_std(d.u.row(i));
      su(i) = s > 0 ? 1.0 / s : 1.0;
    }
  }
  Eigen::VectorXd stack(const Eigen::MatrixXd& y, const Eigen::MatrixXd& u) const {
    const Eigen::Index q = y.rows(), m = with_u ? u.rows() : 0, N = y.cols();
    Eigen::MatrixXd z(q + m, N);
    z.topRows(q) = sy.asDiagonal() * y;
    if (m) z.bottomRows(m) = su.asDiagonal() * u;
    return z.reshaped();
  }
};

// The homogeneous part of a model: the response to its initial state alone.
ExtendedModel homogeneous(const ExtendedModel& m) {
  ExtendedModel h;
  h.plant = m.plant;
  h.delay = m.delay;
  h.input_delays = m.input_delays;
  h.input_gain = m.input_gain;
  h.change_sample = m.change_sample;
  h.change_ratio = m.change_ratio;
  if (!m.disturbance_known) h.disturbance_omega = m.disturbance_omega;
  return h;
}

struct Evaluation {
  ExtendedFit fit;
  Eigen::VectorXd residual;  ///< scaled stacked target − simulation
};

// Columns j of the initial-state regressor (scaled, stacked responses to a
// unit initial value of entry j of z0): exact superposition for a linear
// model, the linearisation about the zero state for a nonlinear one.
Eigen::MatrixXd initial_state_columns(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                                      Eigen::Index offset, const Scaling& sc, const std::vector<Eigen::Index>& index) {
  const bool closed = controller != nullptr && !controller->empty();
  const Eigen::Index n = model.plant.order(), q = data.num_outputs(), N = data.samples();
  const Eigen::Index nc = closed ? controller_states(controller) : 0;
  const Eigen::Index nz = n + nc + (has_disturbance(model) ? 2 * q : 0);
  const Eigen::Index rows = (q + (closed ? data.num_inputs() : 0)) * N;
  Eigen::MatrixXd Phi(rows, static_cast<Eigen::Index>(index.size()));
  if (!closed) {
    std::vector<Eigen::MatrixXd> fr;
    const Eigen::MatrixXd zero_u = Eigen::MatrixXd::Zero(data.num_inputs(), N);
    for (size_t c = 0; c < index.size(); ++c) {
      const Eigen::Index j = index[c];
      if (j < n) {
        if (fr.empty()) fr = free_responses(model.plant.A, model.plant.C, N);
        Phi.col(static_cast<Eigen::Index>(c)) = sc.stack(fr[static_cast<size_t>(j)], zero_u);
      } else {
        const Eigen::Index d = j - n - nc, ch = d % q;
        const bool is_sin = d >= q;
        Eigen::MatrixXd s = Eigen::MatrixXd::Zero(q, N);
        for (Eigen::Index k = 0; k < N; ++k) {
          const double w = model.disturbance_omega * static_cast<double>(k + offset);
          s(ch, k) = is_sin ? std::sin(w) : std::cos(w);
        }
        Phi.col(static_cast<Eigen::Index>(c)) = sc.stack(s, zero_u);
      }
    }
    return Phi;
  }
  const ExtendedModel h = homogeneous(model);
  Dataset zero = data;
  zero.u.setZero();
  zero.y.setZero();
  zero.r = Eigen::MatrixXd::Zero(data.num_inputs(), N);
  zero.uf.resize(0, N);
  for (size_t c = 0; c < index.size(); ++c) {
    const ExtendedSignals s = simulate_extended(h, zero, controller, Eigen::VectorXd::Unit(nz, index[c]), offset);
    Phi.col(static_cast<Eigen::Index>(c)) = sc.stack(s.y, s.u);
  }
  return Phi;
}

// Plant and controller columns of the initial-state regressor, computed once
// for a family (its linear part changes little with θ; used for the fit only,
// the reported validation fits use the exact columns).
struct StateBasis {
  Eigen::MatrixXd Phi;
  Eigen::Index states = -1;
};

StateBasis state_basis(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                       Eigen::Index offset) {
  const bool closed = controller != nullptr && !controller->empty();
  const Scaling sc(data, closed);
  StateBasis b;
  b.states = model.plant.order() + (closed ? controller_states(controller) : 0);
  std::vector<Eigen::Index> index(static_cast<size_t>(b.states));
  std::iota(index.begin(), index.end(), Eigen::Index{0});
  b.Phi = initial_state_columns(model, data, controller, offset, sc, index);
  return b;
}

Evaluation evaluate(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                    Eigen::Index offset, bool at_rest, const StateBasis* basis = nullptr) {
  const bool closed = controller != nullptr && !controller->empty();
  const Scaling sc(data, closed);
  const Eigen::Index n = model.plant.order(), q = data.num_outputs();
  const Eigen::Index nc = closed ? controller_states(controller) : 0;
  const Eigen::Index nd = has_disturbance(model) ? 2 * q : 0;
  const Eigen::Index nz = n + nc + nd;
  const Eigen::VectorXd target = sc.stack(data.y, data.u);
  Evaluation ev;
  ExtendedSignals base = simulate_extended(model, data, controller, Eigen::VectorXd(), offset);
  Eigen::VectorXd z = Eigen::VectorXd::Zero(nz);
  auto fail = [&]() {
    ev.fit.z0 = z;
    ev.fit.signals = base;
    ev.fit.cost = kInf;
    ev.fit.fit_percent = Eigen::VectorXd::Constant(q, -kInf);
    if (closed) ev.fit.input_fit_percent = Eigen::VectorXd::Constant(data.num_inputs(), -kInf);
    ev.residual = Eigen::VectorXd::Constant(target.size(), 1e6);
    return ev;
  };
  if (base.diverged || !base.y.allFinite()) return fail();
  const bool use_basis = basis != nullptr && basis->states == n + nc && !at_rest && basis->Phi.rows() == target.size();
  std::vector<Eigen::Index> free_index, computed;
  for (Eigen::Index j = 0; j < nz; ++j) {
    if (at_rest && j < n + nc) continue;
    free_index.push_back(j);
    if (!(use_basis && j < n + nc)) computed.push_back(j);
  }
  const Eigen::Index nf = static_cast<Eigen::Index>(free_index.size());
  if (nf > 0) {
    Eigen::MatrixXd Phi(target.size(), nf);
    const Eigen::MatrixXd cols = initial_state_columns(model, data, controller, offset, sc, computed);
    Eigen::Index next = 0;
    for (Eigen::Index c = 0; c < nf; ++c) {
      const Eigen::Index j = free_index[static_cast<size_t>(c)];
      Phi.col(c) = (use_basis && j < n + nc) ? Eigen::VectorXd(basis->Phi.col(j)) : Eigen::VectorXd(cols.col(next++));
    }
    const Eigen::VectorXd rhs = target - sc.stack(base.y, base.u);
    if (Phi.allFinite() && rhs.allFinite()) {
      Eigen::VectorXd s = Phi.colwise().norm().transpose();
      for (Eigen::Index j = 0; j < nf; ++j)
        if (!(s(j) > 0)) s(j) = 1.0;
      Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(Phi * s.cwiseInverse().asDiagonal());
      qr.setThreshold(1e-10);
      const Eigen::VectorXd zf = s.cwiseInverse().asDiagonal() * qr.solve(rhs);
      for (Eigen::Index c = 0; c < nf; ++c) z(free_index[static_cast<size_t>(c)]) = zf(c);
    }
  }
  ExtendedSignals sim = simulate_extended(model, data, controller, z, offset);
  if (sim.diverged || !sim.y.allFinite()) return fail();
  ev.fit.z0 = z;
  ev.residual = target - sc.stack(sim.y, sim.u);
  ev.fit.cost = ev.residual.squaredNorm();
  ev.fit.fit_percent = model_fit(data.y, sim.y);
  if (closed) ev.fit.input_fit_percent = model_fit(data.u, sim.u);
  ev.fit.signals = std::move(sim);
  return ev;
}

}  // namespace

ExtendedFit evaluate_extended(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                              Eigen::Index sample_offset, bool x0_at_rest) {
  return evaluate(model, data, controller, sample_offset, x0_at_rest).fit;
}

namespace {

// ---------------------------------------------------------------------------
// Candidate families: θ ↦ ExtendedModel, fitted by Levenberg–Marquardt with
// forward-difference Jacobians (the initial state re-fitted at every point:
// variable projection).

struct Family {
  Cause cause = Cause::kNone;
  Eigen::VectorXd theta0;
  Eigen::VectorXd typical;  ///< scale of each parameter (finite-difference steps)
  std::function<ExtendedModel(const Eigen::VectorXd&)> make;
};

struct Fitted {
  Eigen::VectorXd theta;
  ExtendedModel model;
  double cost = kInf;
};

struct Context {
  const Dataset& ident;
  const Dataset& valid;
  Eigen::Index valid_offset;
  const Controller* controller;  ///< null in open loop
  const DiagnosisOptions& options;
  const CancelToken* cancel;
};

Fitted fit_family(const Family& f, const Context& cx, int max_iterations, const StateBasis* shared = nullptr) {
  Fitted best;
  best.theta = f.theta0;
  best.model = f.make(best.theta);
  StateBasis own;
  if (shared == nullptr) own = state_basis(best.model, cx.ident, cx.controller, 0);
  const StateBasis* basis = shared != nullptr ? shared : &own;
  Evaluation ev = evaluate(best.model, cx.ident, cx.controller, 0, false, basis);
  best.cost = ev.fit.cost;
  const Eigen::Index P = f.theta0.size();
  if (P == 0 || !std::isfinite(best.cost)) return best;
  double lambda = 1e-3;
  Eigen::VectorXd r = ev.residual;
  for (int it = 0; it < max_iterations; ++it) {
    if (cx.cancel != nullptr && cx.cancel->cancelled()) throw Cancelled();
    Eigen::MatrixXd J(r.size(), P);
    for (Eigen::Index i = 0; i < P; ++i) {
      Eigen::VectorXd th = best.theta;
      const double h = 1e-5 * std::max(std::abs(th(i)), f.typical(i));
      th(i) += h;
      const Evaluation e = evaluate(f.make(th), cx.ident, cx.controller, 0, false, basis);
      J.col(i) = (r - e.residual) / h;  // d(simulation)/dθ
    }
    const Eigen::MatrixXd JtJ = J.transpose() * J;
    const Eigen::VectorXd g = J.transpose() * r;
    bool improved = false;
    for (int tries = 0; tries < 8 && !improved; ++tries) {
      Eigen::MatrixXd Aug = JtJ;
      for (Eigen::Index i = 0; i < P; ++i) Aug(i, i) += lambda * std::max(JtJ(i, i), 1e-12);
      const Eigen::VectorXd step = Aug.ldlt().solve(g);
      if (!step.allFinite()) break;
      const Eigen::VectorXd th = best.theta + step;
      ExtendedModel mdl = f.make(th);
      Evaluation e = evaluate(mdl, cx.ident, cx.controller, 0, false, basis);
      if (e.fit.cost < best.cost) {
        const double rel = (best.cost - e.fit.cost) / best.cost;
        best.theta = th;
        best.model = std::move(mdl);
        best.cost = e.fit.cost;
        r = e.residual;
        lambda = std::max(lambda / 4, 1e-9);
        improved = true;
        if (rel < 1e-7) return best;
      } else {
        lambda *= 8;
      }
    }
    if (!improved) break;
  }
  return best;
}

// ---------------------------------------------------------------------------
// Residual analysis for starting values and evidence.

struct Spectrum {
  double omega = 0.0;      ///< rad/sample of the largest line
  double over_floor_db = 0.0;
  double peak_width = 0.0; ///< bins where power is above half the peak
};

// Periodogram of the rows of e (summed, each normalised), by a direct DFT on
// a grid of `bins` frequencies in (0, π); returns the largest line and its
// height over the median floor.
Spectrum largest_line(const Eigen::MatrixXd& e, int bins) {
  const Eigen::Index N = e.cols();
  Spectrum s;
  if (N < 16) return s;
  std::vector<double> power(static_cast<size_t>(bins), 0.0);
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd row = e.row(i).array() - e.row(i).mean();
    const double var = row.squaredNorm();
    if (!(var > 0)) continue;
    for (int b = 0; b < bins; ++b) {
      const double w = M_PI * (b + 1.0) / (bins + 1.0);
      // Goertzel recursion: |Σ e_k e^{−iwk}|².
      double s1 = 0, s2 = 0;
      const double c = 2 * std::cos(w);
      for (Eigen::Index k = 0; k < N; ++k) {
        const double s0 = row(k) + c * s1 - s2;
        s2 = s1;
        s1 = s0;
      }
      power[static_cast<size_t>(b)] += (s1 * s1 + s2 * s2 - c * s1 * s2) / var;
    }
  }
  std::vector<double> sorted = power;
  std::nth_element(sorted.begin(), sorted.begin() + bins / 2, sorted.end());
  const double floor = std::max(sorted[static_cast<size_t>(bins / 2)], 1e-300);
  const auto it = std::max_element(power.begin(), power.end());
  const int b = static_cast<int>(it - power.begin());
  s.omega = M_PI * (b + 1.0) / (bins + 1.0);
  s.over_floor_db = 10 * std::log10(*it / floor);
  int width = 0;
  for (double p : power)
    if (p > 0.5 * *it) ++width;
  s.peak_width = width;
  return s;
}

// Golden-section refinement of a scalar on [a, b].
double golden(const std::function<double(double)>& f, double a, double b, int iterations) {
  const double g = (std::sqrt(5.0) - 1) / 2;
  double c = b - g * (b - a), d = a + g * (b - a);
  double fc = f(c), fd = f(d);
  for (int i = 0; i < iterations; ++i) {
    if (fc < fd) {
      b = d;
      d = c;
      fd = fc;
      c = b - g * (b - a);
      fc = f(c);
    } else {
      a = c;
      c = d;
      fc = fd;
      d = a + g * (b - a);
      fd = f(d);
    }
  }
  return fc < fd ? c : d;
}

std::string fmt(double v, int prec = 3) {
  std::ostringstream o;
  o.precision(prec);
  o << v;
  return o.str();
}

std::string hz(double omega, double dt) { return fmt(omega / (2 * M_PI * dt), 4) + " Hz"; }

std::vector<double> to_vec(const Eigen::VectorXd& v) { return std::vector<double>(v.data(), v.data() + v.size()); }

// The real 2-state block of the pair λ, λ̄ as [σ ω; −ω σ] (or [Re λ] for a real pole).
Eigen::MatrixXd mode_block(std::complex<double> lambda, bool pair) {
  if (!pair) return Eigen::MatrixXd::Constant(1, 1, lambda.real());
  Eigen::MatrixXd A(2, 2);
  A << lambda.real(), std::abs(lambda.imag()), -std::abs(lambda.imag()), lambda.real();
  return A;
}

// Appends a parallel block (Am, Bm, Cm) to the plant.
StateSpace add_parallel(const StateSpace& p, const Eigen::MatrixXd& Am, const Eigen::MatrixXd& Bm,
                        const Eigen::MatrixXd& Cm) {
  StateSpace out = p;
  const Eigen::Index n = p.order(), k = Am.rows();
  out.A = Eigen::MatrixXd::Zero(n + k, n + k);
  out.A.topLeftCorner(n, n) = p.A;
  out.A.bottomRightCorner(k, k) = Am;
  out.B.resize(n + k, p.num_inputs());
  out.B << p.B, Bm;
  out.C.resize(p.num_outputs(), n + k);
  out.C << p.C, Cm;
  out.K.resize(0, 0);
  out.F.resize(0, 0);
  return out;
}

// The block of `model` for the eigenvalue nearest λ in real modal
// coordinates: (Bm, Cm) such that Cm (zI − Am)^{−1} Bm is that mode's part of
// the transfer function.
bool modal_part(const StateSpace& model, std::complex<double> lambda, Eigen::MatrixXd* Bm, Eigen::MatrixXd* Cm) {
  Eigen::EigenSolver<Eigen::MatrixXd> es(model.A);
  if (es.info() != Eigen::Success) return false;
  const Eigen::VectorXcd ev = es.eigenvalues();
  Eigen::Index best = 0;
  for (Eigen::Index i = 1; i < ev.size(); ++i)
    if (std::abs(ev(i) - lambda) < std::abs(ev(best) - lambda)) best = i;
  const Eigen::MatrixXcd V = es.eigenvectors();
  const Eigen::MatrixXcd W = V.inverse();  // rows: left eigenvectors
  const std::complex<double> l = ev(best);
  const Eigen::VectorXcd v = V.col(best);
  const Eigen::RowVectorXcd w = W.row(best);
  const Eigen::VectorXcd c = model.C.cast<std::complex<double>>() * v;   // q
  const Eigen::RowVectorXcd b = w * model.B.cast<std::complex<double>>();  // m
  if (l.imag() == 0.0) {
    *Cm = c.real();
    *Bm = b.real();
    return true;
  }
  // Pair λ, λ̄ with residue R = c b: R/(z−λ) + R̄/(z−λ̄) realised on the basis
  // x = [Re ξ; Im ξ] with ξ+ = λ ξ + b u: Am = [σ −ω'; ω' σ] for λ = σ + iω'.
  // mode_block uses ω = |Im λ|; take the conjugate member with Im λ > 0 ... then
  // Re/Im of ξ obey [Re; Im]+ = [σ −ω; ω σ][Re; Im] + [Re b; Im b] u, y = 2 Re(c ξ).
  std::complex<double> lp = l;
  Eigen::VectorXcd cp = c;
  Eigen::RowVectorXcd bp = b;
  if (l.imag() < 0) {
    lp = std::conj(l);
    cp = c.conjugate();
    bp = b.conjugate();
  }
  // Our block is [σ ω; −ω σ] = transpose; use the basis [Re ξ; −Im ξ].
  Bm->resize(2, model.num_inputs());
  Bm->row(0) = bp.real();
  Bm->row(1) = -bp.imag();
  Cm->resize(model.num_outputs(), 2);
  Cm->col(0) = 2 * cp.real();
  Cm->col(1) = 2 * cp.imag();
  return true;
}


double mean_or(const Eigen::VectorXd& v, double fallback) {
  double s = 0;
  int n = 0;
  for (Eigen::Index i = 0; i < v.size(); ++i)
    if (std::isfinite(v(i))) {
      s += v(i);
      ++n;
    }
  return n ? s / n : fallback;
}


// Integrated autocorrelation time of each row of a residual (q×N), averaged
// with the rows' energies as weights: 1 + 2 Σ ρ(l) over the initial positive
// run of the autocorrelation (lags up to N/10). N/τ is the number of
// effectively independent samples of the residual.
double correlation_time(const Eigen::MatrixXd& e) {
  const Eigen::Index N = e.cols();
  if (N < 8) return 1.0;
  const Eigen::Index L = std::max<Eigen::Index>(1, N / 10);
  double weighted = 0, weight = 0;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd r = e.row(i).array() - e.row(i).mean();
    const double c0 = r.squaredNorm();
    if (!(c0 > 0) || !std::isfinite(c0)) continue;
    double tau = 1.0;
    for (Eigen::Index l = 1; l < L; ++l) {
      const double rho = r.head(N - l).dot(r.tail(N - l)) / c0;
      if (!(rho > 0)) break;
      tau += 2 * rho;
    }
    weighted += tau * c0;
    weight += c0;
  }
  return weight > 0 ? weighted / weight : 1.0;
}

// Whitening filters of the rows of a residual (rows × N): per row the AR(p)
// prediction-error filter a(q) = 1 + a_1 q⁻¹ + … + a_p q⁻ᵖ by Yule–Walker
// (Levinson–Durbin on the biased autocorrelation, so a(q) is minimum phase),
// scaled by the inverse innovation standard deviation. Row i of the result is
// the filtered row of `e` from sample p on.
struct Whitening {
  std::vector<Eigen::VectorXd> a;  ///< per row: 1, a_1 … a_p, times 1/σ
  int order = 0;
  Eigen::MatrixXd apply(const Eigen::MatrixXd& e) const {
    const Eigen::Index N = e.cols();
    Eigen::MatrixXd w = Eigen::MatrixXd::Zero(e.rows(), std::max<Eigen::Index>(0, N - order));
    for (Eigen::Index i = 0; i < e.rows(); ++i)
      for (int l = 0; l <= order; ++l)
        w.row(i) += a[static_cast<size_t>(i)](l) * e.row(i).segment(order - l, N - order);
    return w;
  }
};

Whitening whitening(const Eigen::MatrixXd& e, int order) {
  Whitening wf;
  const Eigen::Index N = e.cols();
  wf.order = static_cast<int>(std::clamp<Eigen::Index>(order, 0, N / 4));
  const int p = wf.order;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd x = e.row(i).array() - e.row(i).mean();
    Eigen::VectorXd r(p + 1);
    for (int l = 0; l <= p; ++l) r(l) = x.head(N - l).dot(x.tail(N - l)) / static_cast<double>(N);
    Eigen::VectorXd a = Eigen::VectorXd::Zero(p + 1);
    a(0) = 1.0;
    double err = r(0);
    for (int k = 1; k <= p && err > 1e-14 * r(0); ++k) {
      double acc = r(k);
      for (int l = 1; l < k; ++l) acc += a(l) * r(k - l);
      const double kappa = -acc / err;
      const Eigen::VectorXd prev = a;
      for (int l = 1; l < k; ++l) a(l) = prev(l) + kappa * prev(k - l);
      a(k) = kappa;
      err *= (1 - kappa * kappa);
    }
    const double sigma = std::sqrt(std::max(err, 0.0));
    wf.a.push_back(sigma > 0 && std::isfinite(sigma) ? Eigen::VectorXd(a / sigma) : Eigen::VectorXd::Zero(p + 1));
  }
  return wf;
}

struct Candidate {
  Cause cause;
  ExtendedModel model;
  double ident_cost;
  std::map<std::string, std::vector<double>> parameters;
  std::string velocity_from;
  std::string evidence;
};

}  // namespace

DiagnosisResult diagnose(const StateSpace& baseline, const std::string& baseline_name, const Dataset& identification,
                         const Dataset& validation, Eigen::Index validation_offset, const Controller* controller,
                         const StateSpace* identified, const DiagnosisOptions& options, const CancelToken* cancel) {
  DiagnosisResult res;
  res.baseline = baseline_name;
  baseline.check_consistent();
  identification.check_consistent();
  validation.check_consistent();
  const int m = baseline.num_inputs(), q = baseline.num_outputs();
  LOOPID_THROW_UNLESS(identification.num_inputs() == m && identification.num_outputs() == q &&
                          validation.num_inputs() == m && validation.num_outputs() == q,
                      "data and baseline model dimensions differ");
  const double dt = identification.dt > 0 ? identification.dt : 1.0;
  const Eigen::Index N = identification.samples();
  auto check = [&]() {
    if (cancel != nullptr && cancel->cancelled()) throw Cancelled();
  };

  // Simulation mode, as validation decides it.
  const bool stable = baseline.is_stable(1e-6);
  const bool have_ctrl = controller != nullptr && !controller->empty();
  const bool have_r = identification.reference().rows() == m && validation.reference().rows() == m;
  SimulationMode mode = options.simulation;
  if (mode == SimulationMode::kAuto) {
    if (stable) {
      mode = SimulationMode::kOpenLoop;
      res.simulation_reason = "the baseline is stable: free run driven by the measured input u";
    } else if (have_ctrl && have_r) {
      mode = SimulationMode::kClosedLoop;
      res.simulation_reason = "the baseline is unstable in open loop: loop closed with the " + controller->origin +
                              " controller, driven by the measured reference r";
    } else {
      mode = SimulationMode::kOpenLoop;
      res.simulation_reason = "the baseline is unstable in open loop and no controller/reference is known: free run";
    }
  } else if (mode == SimulationMode::kClosedLoop) {
    if (!have_ctrl || !have_r) {
      res.status = Status::kInvalidInput;
      res.message = "closed-loop diagnosis needs a controller and the reference r";
      return res;
    }
    res.simulation_reason = "closed loop requested: " + controller->origin + " controller driven by r";
  } else {
    res.simulation_reason = "open loop requested: free run driven by u";
  }
  res.simulation = mode;
  const bool closed = mode == SimulationMode::kClosedLoop;
  const Controller* ctrl = closed ? controller : nullptr;
  const Context cx{identification, validation, validation_offset, ctrl, options, cancel};

  ExtendedModel base;
  base.plant = baseline;
  base.plant.K.resize(0, 0);
  base.plant.F.resize(0, 0);
  const StateBasis base_basis = state_basis(base, identification, ctrl, 0);
  const Evaluation before_id = evaluate(base, identification, ctrl, 0, false, &base_basis);
  const ExtendedFit before_val = evaluate_extended(base, validation, ctrl, validation_offset);
  res.fit_percent_before = before_val.fit_percent;
  res.input_fit_percent_before = before_val.input_fit_percent;
  check();

  // ---- residual analysis of the baseline on the identification data ----
  const Eigen::MatrixXd ey = identification.y - before_id.fit.signals.y;
  Eigen::MatrixXd eall = ey;
  if (closed) {
    const Eigen::MatrixXd eu = identification.u - before_id.fit.signals.u;
    eall.resize(q + m, N);
    eall.topRows(q) = ey;
    eall.bottomRows(m) = eu;
  }
  const bool residual_finite = eall.allFinite();
  ResidualAnalysis ra;
  if (residual_finite) ra = analyze_residuals(ey, identification.u, options.max_lag);
  Spectrum line;
  if (residual_finite) line = largest_line(eall, static_cast<int>(std::min<Eigen::Index>(N / 2, 1500)));
  {
    std::ostringstream o;
    for (int i = 0; i < q && residual_finite; ++i) {
      const double mu = ey.row(i).mean(), sd = channel_std(ey.row(i));
      double tau = 1.0;
      for (int k = 1; k < ra.autocorrelation.cols(); ++k) tau += 2 * std::max(0.0, ra.autocorrelation(i, k));
      const double se = sd * std::sqrt(tau / static_cast<double>(N));
      o << (i ? "; " : "") << identification.output_names.at(static_cast<size_t>(i)) << " residual mean "
        << fmt(mu) << " (" << fmt(se > 0 ? std::abs(mu) / se : 0.0, 2) << " standard errors), whiteness p = "
        << fmt(ra.whiteness_p_value(i), 2) << ", independence from u p = " << fmt(ra.independence_p_value(i), 2);
    }
    res.residual_summary = o.str();
  }
  auto out_name = [&](Eigen::Index i) { return identification.output_names.at(static_cast<size_t>(i)); };
  auto in_name = [&](Eigen::Index j) { return identification.input_names.at(static_cast<size_t>(j)); };
  Eigen::VectorXd ustd(m), ystd(q), umax(m);
  for (int j = 0; j < m; ++j) {
    ustd(j) = std::max(channel_std(identification.u.row(j)), 1e-12);
    umax(j) = std::max(identification.u.row(j).cwiseAbs().maxCoeff(), 1e-12);
  }
  for (int i = 0; i < q; ++i) ystd(i) = std::max(channel_std(identification.y.row(i)), 1e-12);

  std::vector<Candidate> candidates;
  const int iters = options.max_iterations;
  auto vec_list = [&](const Eigen::VectorXd& v) {
    std::ostringstream o;
    for (Eigen::Index i = 0; i < v.size(); ++i) o << (i ? ", " : "") << fmt(v(i));
    return o.str();
  };

  // ---- offsets and gain (linear in θ in open loop: LM converges in a step) ----
  // One vector-valued part of the baseline, set by `field`, fitted from θ0.
  auto fit_part = [&](Cause cause, Eigen::VectorXd ExtendedModel::*field, const Eigen::VectorXd& theta0,
                      const Eigen::VectorXd& typical) {
    Family f;
    f.cause = cause;
    f.theta0 = theta0;
    f.typical = typical;
    f.make = [&base, field](const Eigen::VectorXd& th) {
      ExtendedModel e = base;
      e.*field = th;
      return e;
    };
    return fit_family(f, cx, iters, &base_basis);
  };
  {
    const Fitted r = fit_part(Cause::kOutputOffset, &ExtendedModel::output_offset,
                              residual_finite ? Eigen::VectorXd(ey.rowwise().mean()) : Eigen::VectorXd::Zero(q), ystd);
    candidates.push_back({Cause::kOutputOffset, r.model, r.cost, {{"offset", to_vec(r.theta)}}, "",
                          "fitted output offset [" + vec_list(r.theta) + "]"});
  }
  check();
  {
    const Fitted r = fit_part(Cause::kInputOffset, &ExtendedModel::input_offset, Eigen::VectorXd::Zero(m), ustd);
    candidates.push_back({Cause::kInputOffset, r.model, r.cost, {{"offset", to_vec(r.theta)}}, "",
                          "fitted input offset [" + vec_list(r.theta) + "]"});
  }
  check();
  {
    const Fitted r = fit_part(Cause::kGainError, &ExtendedModel::input_gain, Eigen::VectorXd::Ones(m),
                              Eigen::VectorXd::Ones(m));
    std::ostringstream ev;
    ev << "fitted gain ratio (measured/model) [" << vec_list(r.theta) << "] per input";
    if (residual_finite) {
      for (int i = 0; i < q; ++i) {
        const Eigen::RowVectorXd s = before_id.fit.signals.y.row(i).array() - before_id.fit.signals.y.row(i).mean();
        const double den = s.squaredNorm();
        if (den > 0)
          ev << "; " << out_name(i) << " residual regressed on the simulated output: slope "
             << fmt(ey.row(i).dot(s) / den);
      }
    }
    candidates.push_back({Cause::kGainError, r.model, r.cost, {{"ratio", to_vec(r.theta)}}, "", ev.str()});
  }
  check();

  // ---- input delay: one delay per input on the integer grid 0..max_delay.
  // The simulation error is multimodal in the delays (a lightly damped plant
  // fits nearly as well one period of its mode further on). The delay common
  // to every input is searched exhaustively; with several inputs, each delay
  // is then refined by coordinate descent (each input's delay on the whole
  // grid with the others fixed, until none changes) from each of the three
  // best local minima of the common-delay cost, so that every basin the
  // common line sees is explored, not three neighbours of one. A point of the
  // grid is costed once however many descents pass through it ----
  {
    std::map<std::vector<int>, double> costed;
    auto delay_cost = [&](const Eigen::VectorXi& d) {
      const std::vector<int> key(d.data(), d.data() + d.size());
      const auto it = costed.find(key);
      if (it != costed.end()) return it->second;
      ExtendedModel e = base;
      e.delay = d.minCoeff();
      if (m > 1) e.input_delays = d;
      const double c = evaluate(e, identification, ctrl, 0, false, &base_basis).fit.cost;
      costed.emplace(key, c);
      return c;
    };
    const int max_d = static_cast<int>(std::min<Eigen::Index>(options.max_delay, N / 4 - 1));
    double best = kInf;
    Eigen::VectorXi best_d = Eigen::VectorXi::Zero(m);
    // The best delay common to every input (for the evidence, and the starts).
    std::vector<double> line(static_cast<size_t>(std::max(max_d + 1, 1)), kInf);
    for (int d = 1; d <= max_d; ++d) {
      line[static_cast<size_t>(d)] = delay_cost(Eigen::VectorXi::Constant(m, d));
      check();
    }
    for (int d = 1; d <= max_d; ++d)
      if (line[static_cast<size_t>(d)] < best) {
        best = line[static_cast<size_t>(d)];
        best_d.setConstant(d);
      }
    const double common_cost = best;
    if (m > 1 && max_d >= 1) {
      // Starts: the local minima of the common-delay cost, best first, then
      // (when there are fewer than three) the best remaining delays.
      std::vector<std::pair<double, int>> minima, rest;
      for (int d = 1; d <= max_d; ++d) {
        const double c = line[static_cast<size_t>(d)];
        const bool left = d == 1 || c <= line[static_cast<size_t>(d - 1)];
        const bool right = d == max_d || c <= line[static_cast<size_t>(d + 1)];
        (left && right ? minima : rest).push_back({c, d});
      }
      std::sort(minima.begin(), minima.end());
      std::sort(rest.begin(), rest.end());
      const size_t local_minima = minima.size();
      minima.insert(minima.end(), rest.begin(), rest.end());
      for (size_t s = 0; s < minima.size() && s < 3; ++s) {
        Eigen::VectorXi at = Eigen::VectorXi::Constant(m, minima[s].second);
        double at_cost = minima[s].first;
        for (int sweep = 0; sweep < 4; ++sweep) {
          bool changed = false;
          for (int j = 0; j < m; ++j)
            for (int d = 0; d <= max_d; ++d) {
              Eigen::VectorXi trial = at;
              trial(j) = d;
              if (d == at(j) || trial.maxCoeff() == 0) continue;
              const double c = delay_cost(trial);
              check();
              if (c < at_cost) {
                at = trial;
                at_cost = c;
                changed = true;
              }
            }
          if (!changed) break;
        }
        if (at_cost < best) {
          best = at_cost;
          best_d = at;
        }
      }
      // The descents above move a delay anywhere on its grid, so they can
      // jump to another basin; each local minimum of the common line is also
      // descended within its own basin, one sample of one or every input at a
      // time, which finds per-input delays close to a common one.
      for (size_t s = 0; s < local_minima; ++s) {
        Eigen::VectorXi at = Eigen::VectorXi::Constant(m, minima[s].second);
        double at_cost = minima[s].first;
        for (bool moved = true; moved;) {
          moved = false;
          Eigen::VectorXi next = at;
          double next_cost = at_cost;
          for (int j = -1; j < m; ++j)
            for (int step = -1; step <= 1; step += 2) {
              Eigen::VectorXi trial = at;
              if (j < 0)
                trial.array() += step;
              else
                trial(j) += step;
              if (trial.minCoeff() < 0 || trial.maxCoeff() > max_d || trial.maxCoeff() == 0) continue;
              const double c = delay_cost(trial);
              check();
              if (c < next_cost) {
                next = trial;
                next_cost = c;
              }
            }
          if (next_cost < at_cost) {
            at = next;
            at_cost = next_cost;
            moved = true;
          }
        }
        if (at_cost < best) {
          best = at_cost;
          best_d = at;
        }
      }
    }
    if (best_d.maxCoeff() > 0) {
      ExtendedModel e = base;
      e.delay = best_d.minCoeff();
      if (m > 1) e.input_delays = best_d;
      std::ostringstream ev;
      if (residual_finite) {
        // Per input, the lag of the largest residual cross-correlation.
        for (int j = 0; j < m; ++j) {
          double peak = 0;
          int lag = 0;
          Eigen::Index pi = 0;
          for (int i = 0; i < q; ++i)
            for (int L = 0; L <= ra.max_lag; ++L) {
              const double c =
                  std::abs(ra.cross_correlation[static_cast<size_t>(i)][static_cast<size_t>(j)](L + ra.max_lag));
              if (c > peak) {
                peak = c;
                lag = L;
                pi = i;
              }
            }
          ev << "residual of " << out_name(pi) << " cross-correlated with " << in_name(j) << ": peak at lag " << lag
             << " (" << fmt(peak, 2) << ", band " << fmt(ra.confidence_95, 2) << "); ";
        }
      }
      std::vector<double> samples(static_cast<size_t>(m)), seconds(static_cast<size_t>(m));
      for (int j = 0; j < m; ++j) {
        samples[static_cast<size_t>(j)] = best_d(j);
        seconds[static_cast<size_t>(j)] = best_d(j) * dt;
      }
      if (m == 1 || !e.per_input_delay()) {
        ev << "simulation error smallest with a delay of " << best_d(0) << " samples";
      } else {
        ev << "simulation error smallest with one delay per input [";
        for (int j = 0; j < m; ++j) ev << (j ? ", " : "") << in_name(j) << ": " << best_d(j);
        ev << "] samples (" << fmt(100 * (1 - best / common_cost), 3)
           << " % below the best delay common to every input)";
      }
      ev << " (" << fmt(100 * (1 - best / before_id.fit.cost), 3) << " % below the baseline's)";
      candidates.push_back({Cause::kInputDelay, e, best, {{"samples", samples}, {"seconds", seconds}}, "", ev.str()});
    }
  }
  check();

  // ---- input saturation: grid on the fraction of max|u|, then LM ----
  {
    double best = kInf, best_frac = 1.0;
    for (double frac : {0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95}) {
      ExtendedModel e = base;
      e.saturation = umax * frac;
      const double c = evaluate(e, identification, ctrl, 0, false, &base_basis).fit.cost;
      if (c < best) {
        best = c;
        best_frac = frac;
      }
      check();
    }
    Family f;
    f.cause = Cause::kInputSaturation;
    f.theta0 = umax * best_frac;
    f.typical = ustd;
    f.make = [&](const Eigen::VectorXd& th) {
      ExtendedModel e = base;
      e.saturation = th.cwiseAbs();
      return e;
    };
    const Fitted r = fit_family(f, cx, iters, &base_basis);
    const Eigen::VectorXd lim = r.theta.cwiseAbs();
    std::ostringstream ev;
    ev << "fitted limit [" << vec_list(lim) << "]";
    for (int j = 0; j < m; ++j) {
      const double clipped =
          (identification.u.row(j).array().abs() > lim(j)).cast<double>().mean() * 100.0;
      ev << "; commanded |" << in_name(j) << "| exceeds it on " << fmt(clipped, 3) << " % of the samples (max "
         << fmt(umax(j)) << ")";
    }
    candidates.push_back({Cause::kInputSaturation, r.model, r.cost, {{"limit", to_vec(lim)}}, "", ev.str()});
  }
  check();

  // ---- Coulomb friction: the motion from each output's difference ----
  {
    Fitted best;
    int best_j = -1;
    bool best_measured = false;
    for (int j = 0; j < q; ++j)
      for (bool measured : {true, false}) {
        Family f;
        f.cause = Cause::kFriction;
        f.theta0 = Eigen::VectorXd::Zero(m);
        f.typical = ustd;
        f.make = [&, j, measured](const Eigen::VectorXd& th) {
          ExtendedModel e = base;
          e.friction = th.cwiseAbs();
          e.velocity_output = j;
          e.velocity_measured = measured;
          return e;
        };
        Fitted r = fit_family(f, cx, iters, &base_basis);
        if (r.cost < best.cost) {
          best = std::move(r);
          best_j = j;
          best_measured = measured;
        }
        check();
      }
    if (best_j >= 0) {
      const Eigen::VectorXd level = best.theta.cwiseAbs();
      std::ostringstream ev;
      ev << "fitted Coulomb level [" << vec_list(level) << "] opposing the motion of " << out_name(best_j) << " (its "
         << (best_measured ? "measured" : "simulated") << " sample difference)";
      if (residual_finite) {
        const Eigen::RowVectorXd& ys = before_id.fit.signals.y.row(best_j);
        Eigen::RowVectorXd sg(N);
        sg(0) = 0;
        for (Eigen::Index k = 1; k < N; ++k) sg(k) = sign(ys(k) - ys(k - 1));
        const Eigen::RowVectorXd e0 = ey.row(best_j).array() - ey.row(best_j).mean();
        const double den = std::sqrt(e0.squaredNorm() * sg.squaredNorm());
        if (den > 0) ev << "; residual correlation with the sign of the motion " << fmt(e0.dot(sg) / den, 2);
      }
      candidates.push_back({Cause::kFriction, best.model, best.cost, {{"level", to_vec(level)}},
                            out_name(best_j) + (best_measured ? " difference (measured)" : " difference (simulated)"),
                            ev.str()});
    }
  }
  check();

  // ---- time variation: a gain change at a sample (grid, then refine) ----
  if (N >= 40) {
    auto family_at = [&](Eigen::Index c, const Eigen::VectorXd& theta0) {
      Family f;
      f.cause = Cause::kTimeVariation;
      f.theta0 = theta0;
      f.typical = Eigen::VectorXd::Ones(m);
      f.make = [&, c](const Eigen::VectorXd& th) {
        ExtendedModel e = base;
        e.change_sample = c;
        e.change_ratio = th;
        return e;
      };
      return f;
    };
    const Eigen::VectorXd ones = Eigen::VectorXd::Ones(m);
    const int G = std::max(4, options.change_grid);
    const double lo = 0.05 * static_cast<double>(N), hi = 0.95 * static_cast<double>(N);
    const double spacing = (hi - lo) / (G - 1);
    // Coarse grid, three Levenberg–Marquardt steps from ratio 1 at each point
    // (in closed loop the cost is not quadratic in the ratio, so one step can
    // misjudge a point); the three best points are fitted to convergence.
    std::vector<std::pair<double, Eigen::Index>> coarse;
    for (int g = 0; g < G; ++g) {
      const Eigen::Index c = static_cast<Eigen::Index>(std::lround(lo + g * spacing));
      coarse.push_back({fit_family(family_at(c, ones), cx, 3, &base_basis).cost, c});
      check();
    }
    std::sort(coarse.begin(), coarse.end());
    Fitted best;
    Eigen::Index best_c = -1;
    for (size_t i = 0; i < coarse.size() && i < 3; ++i) {
      Fitted r = fit_family(family_at(coarse[i].second, ones), cx, iters, &base_basis);
      if (r.cost < best.cost) {
        best = std::move(r);
        best_c = coarse[i].second;
      }
      check();
    }
    // Refine the change time on a finer grid around the best coarse one,
    // starting each point from the best ratio.
    const Eigen::Index c0 = best_c;
    const Eigen::VectorXd theta_c0 = best.theta;
    for (int g = -4; g <= 4; ++g) {
      if (g == 0) continue;
      const Eigen::Index c = c0 + static_cast<Eigen::Index>(std::lround(g * spacing / 4.0));
      if (c <= 1 || c >= N - 1) continue;
      Fitted r = fit_family(family_at(c, theta_c0), cx, 2, &base_basis);
      if (r.cost < best.cost) {
        best = std::move(r);
        best_c = c;
      }
    }
    if (best_c != c0) best = fit_family(family_at(best_c, best.theta), cx, iters, &base_basis);
    std::ostringstream ev;
    ev << "plant gain after t = " << fmt(identification.t0 + best_c * dt, 5) << " s (sample " << best_c << ") is ["
       << vec_list(best.theta) << "]x the gain before";
    candidates.push_back({Cause::kTimeVariation, best.model, best.cost,
                          {{"change_time_s", {identification.t0 + best_c * dt}},
                           {"change_sample", {static_cast<double>(best_c)}},
                           {"ratio", to_vec(best.theta)}},
                          "", ev.str()});
  }
  check();

  // ---- periodic disturbance: the largest residual line, frequency refined ----
  if (residual_finite && line.omega > 0) {
    auto make = [&](double w) {
      ExtendedModel e = base;
      e.disturbance_omega = w;
      return e;
    };
    const double dw = 2 * M_PI / static_cast<double>(N);
    const double w = golden([&](double om) { return evaluate(make(om), identification, ctrl, 0, false, &base_basis).fit.cost; },
                            std::max(line.omega - 1.5 * dw, 1e-6), std::min(line.omega + 1.5 * dw, M_PI - 1e-6), 24);
    ExtendedModel e = make(w);
    const Evaluation ev_id = evaluate(e, identification, ctrl, 0, false, &base_basis);
    const Eigen::Index n = e.plant.order(), nc = closed ? controller_states(ctrl) : 0;
    Eigen::MatrixXd a(q, 2);
    a.col(0) = ev_id.fit.z0.segment(n + nc, q);
    a.col(1) = ev_id.fit.z0.segment(n + nc + q, q);
    e.disturbance_amplitude = a;
    const Eigen::VectorXd amp = a.rowwise().norm();
    // Nearest model mode, to tell a line from a resonance.
    double nearest = kInf;
    for (const Mode& md : modes(baseline))
      nearest = std::min(nearest, std::abs(std::abs(std::arg(md.eigenvalue)) - w));
    std::ostringstream ev;
    ev << "residual spectrum line at " << hz(w, dt) << ", " << fmt(line.over_floor_db, 3) << " dB over the floor ("
       << line.peak_width << " bin" << (line.peak_width == 1 ? "" : "s") << " above half its height)";
    if (std::isfinite(nearest)) ev << ", nearest model mode " << fmt(nearest / (2 * M_PI * dt), 3) << " Hz away";
    ev << "; amplitude [" << vec_list(amp) << "]";
    candidates.push_back({Cause::kPeriodicDisturbance, e, ev_id.fit.cost,
                          {{"frequency_hz", {w / (2 * M_PI * dt)}}, {"amplitude", to_vec(amp)}}, "", ev.str()});
  }
  check();

  // ---- missing mode: modes of the identified model the baseline lacks, and
  // a lightly damped mode at the residual line ----
  {
    struct Seed {
      std::complex<double> lambda;
      Eigen::MatrixXd Bm, Cm;
      std::string origin;
    };
    std::vector<Seed> seeds;
    const std::vector<Mode> bm = modes(baseline);
    auto distance = [&](std::complex<double> l) {
      double d = kInf;
      for (const Mode& md : bm) d = std::min(d, std::abs(md.eigenvalue - l));
      return d;
    };
    if (identified != nullptr && identified->order() > 0) {
      std::vector<std::pair<double, std::complex<double>>> unmatched;
      for (const Mode& md : modes(*identified)) {
        if (md.eigenvalue.imag() < 0) continue;
        const double d = distance(md.eigenvalue);
        if (d > 0.02) unmatched.push_back({d, md.eigenvalue});
      }
      std::sort(unmatched.begin(), unmatched.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
      for (size_t i = 0; i < unmatched.size() && i < 3; ++i) {
        Seed s;
        s.lambda = unmatched[i].second;
        if (!modal_part(*identified, s.lambda, &s.Bm, &s.Cm)) continue;
        s.origin = "the identified model has a mode the baseline lacks";
        seeds.push_back(std::move(s));
      }
    }
    for (double zeta : {0.02, 0.08}) {
      if (!(residual_finite && line.omega > 0)) break;
      Seed s;
      s.lambda = std::polar(std::exp(-zeta * line.omega), line.omega);
      s.Bm = Eigen::MatrixXd::Zero(2, m);
      s.Cm = Eigen::MatrixXd::Zero(q, 2);
      s.Cm.col(0).setOnes();
      s.Bm.row(0) = (0.1 * ystd.mean() / ustd.array()).matrix().transpose();
      s.origin = "residual spectrum line";
      seeds.push_back(std::move(s));
    }
    Fitted best;
    const Seed* best_seed = nullptr;
    for (const Seed& s : seeds) {
      const bool real = s.Bm.rows() == 1;
      Family f;
      f.cause = Cause::kMissingMode;
      const Eigen::Index nb = s.Bm.size();
      f.theta0.resize((real ? 1 : 2) + nb);
      f.typical.resize(f.theta0.size());
      if (real) {
        f.theta0(0) = s.lambda.real();
        f.typical(0) = 0.1;
      } else {
        f.theta0(0) = std::log(std::abs(s.lambda));
        f.theta0(1) = std::arg(s.lambda);
        f.typical(0) = 0.01;
        f.typical(1) = 0.01;
      }

      f.theta0.tail(nb) = s.Bm.reshaped();
      f.typical.tail(nb).setConstant(std::max(s.Bm.cwiseAbs().maxCoeff(), 1e-6));
      const Eigen::MatrixXd Cm = s.Cm;
      f.make = [&, real, nb, Cm](const Eigen::VectorXd& th) {
        ExtendedModel e = base;
        const std::complex<double> l = real ? std::complex<double>(th(0), 0.0) : std::polar(std::exp(th(0)), th(1));
        const Eigen::MatrixXd Bm = th.tail(nb).reshaped(real ? 1 : 2, m);
        e.plant = add_parallel(base.plant, mode_block(l, !real), Bm, Cm);
        return e;
      };
      Fitted r = fit_family(f, cx, iters);
      if (r.cost < best.cost) {
        best = std::move(r);
        best_seed = &s;
      }
      check();
    }
    if (best_seed != nullptr) {
      const bool real = best_seed->Bm.rows() == 1;
      const std::complex<double> l =
          real ? std::complex<double>(best.theta(0), 0.0) : std::polar(std::exp(best.theta(0)), best.theta(1));
      StateSpace one;
      one.dt = dt;
      one.A = mode_block(l, !real);
      one.B = Eigen::MatrixXd::Zero(one.A.rows(), 1);
      one.C = Eigen::MatrixXd::Zero(1, one.A.rows());
      one.D = Eigen::MatrixXd::Zero(1, 1);
      const std::vector<Mode> mm = modes(one);
      const Mode& md = mm.back();
      std::ostringstream ev;
      ev << best_seed->origin << ": " << fmt(md.frequency_hz, 4) << " Hz, damping ratio " << fmt(md.damping_ratio, 3)
         << " (|z| = " << fmt(std::abs(l), 4) << ")";
      double nearest = kInf;
      const Mode* nm = nullptr;
      for (const Mode& b : bm)
        if (std::abs(b.eigenvalue - l) < nearest) {
          nearest = std::abs(b.eigenvalue - l);
          nm = &b;
        }
      if (nm != nullptr)
        ev << "; nearest baseline mode " << fmt(nm->frequency_hz, 4) << " Hz, damping ratio "
           << fmt(nm->damping_ratio, 3);
      if (residual_finite && line.omega > 0)
        ev << "; residual spectrum peak at " << hz(line.omega, dt) << " (" << fmt(line.over_floor_db, 3)
           << " dB over the floor)";
      candidates.push_back({Cause::kMissingMode, best.model, best.cost,
                            {{"frequency_hz", {md.frequency_hz}}, {"damping_ratio", {md.damping_ratio}}}, "",
                            ev.str()});
    }
  }
  check();

  // Parameters an extension adds (the integer and grid-searched ones count as one).
  auto parameter_count = [&](Cause cause) {
    switch (cause) {
      case Cause::kNone: return 0;
      case Cause::kInputDelay: return m;  // one delay per input (grid-searched)
      case Cause::kOutputOffset: return q;
      case Cause::kInputOffset: return m;
      case Cause::kGainError: return m;
      case Cause::kInputSaturation: return m;
      case Cause::kFriction: return m + 1;
      case Cause::kPeriodicDisturbance: return 1 + 2 * q;
      case Cause::kTimeVariation: return m + 1;
      case Cause::kMissingMode: return 2 + 2 * m;
    }
    return 0;
  };

  // ---- evaluate every candidate on the validation data ----
  const double before_cost = before_val.cost;
  const Eigen::Index rows = q + (closed ? m : 0);
  for (const Candidate& c : candidates) {
    Finding f;
    {
      // Significance on the identification data: the cost reduction against
      // what fitting k parameters to the noise explains. The residual is
      // coloured (in a closed-loop simulation it is the loop's response to the
      // noise, often dominated by low frequencies), so both residuals are first
      // passed through the whitening filter of the extended model's residual
      // (AR prediction-error filter per channel, unit innovation variance):
      // the reduction is then weighted by how much noise there is at the
      // frequencies where the extension acts, as in a likelihood-ratio test on
      // the innovations. Under "no effect", (J_before − J_after)·N'/(τ·J_after)
      // of the whitened residuals (N' samples, τ their remaining correlation
      // time, ≈ 1) is at most about χ²_k: the extension was fitted to the
      // unweighted cost, so its whitened reduction is no larger than the
      // optimum of the whitened cost, and channels that are correlated with
      // each other count once (the ratio of sums, not the sum of ratios).
      const Evaluation e_id = evaluate(c.model, identification, ctrl, 0, false);
      const int k = parameter_count(c.cause);
      if (std::isfinite(e_id.fit.cost) && e_id.fit.cost > 0 && std::isfinite(before_id.fit.cost) && k > 0) {
        const Eigen::MatrixXd after = e_id.residual.reshaped(rows, N);
        const Whitening wf = whitening(after, kWhiteningOrder);
        const Eigen::MatrixXd wa = wf.apply(after), wb = wf.apply(before_id.residual.reshaped(rows, N));
        const double ja = wa.squaredNorm(), jb = wb.squaredNorm();
        const double tau = correlation_time(wa);
        const double n_eff = static_cast<double>(wa.cols());
        const double chi2 = ja > 0 && std::isfinite(jb) ? (jb - ja) * n_eff / (tau * ja) : 0.0;
        f.p_value = chi2 > 0 ? chi_square_survival(chi2, k) : 1.0;
        f.significance = "χ² = " + fmt(chi2, 3) + " for " + std::to_string(k) + " parameter" + (k == 1 ? "" : "s") +
                         " on the residuals whitened by an AR(" + std::to_string(wf.order) + ") filter (" +
                         fmt(n_eff / tau, 3) + " effective samples, correlation time " + fmt(tau, 3) +
                         "), p = " + fmt(f.p_value, 2);
      } else if (!std::isfinite(before_id.fit.cost) && std::isfinite(e_id.fit.cost)) {
        f.p_value = 0.0;  // the baseline diverges, the extension does not
        f.significance = "the baseline's simulation diverges on the identification data, the extension's does not";
      }
    }
    f.cause = c.cause;
    f.model = c.model;
    f.parameters = c.parameters;
    f.velocity_from = c.velocity_from;
    f.identification_cost = c.ident_cost;
    ExtendedModel on_validation = c.model;
    if (on_validation.disturbance_omega > 0 && options.validation_continues) on_validation.disturbance_known = true;
    f.model = on_validation;
    const ExtendedFit v = evaluate_extended(on_validation, validation, ctrl, validation_offset);
    f.fit_percent_after = v.fit_percent;
    f.input_fit_percent_after = v.input_fit_percent;
    f.gain_percent.resize(q);
    for (int i = 0; i < q; ++i) {
      double g = v.fit_percent(i) - res.fit_percent_before(i);
      if (closed && v.input_fit_percent.size() == m) {
        const double gu = (m == q) ? v.input_fit_percent(i) - res.input_fit_percent_before(i)
                                   : (v.input_fit_percent - res.input_fit_percent_before).maxCoeff();
        if (std::isfinite(gu)) g = std::isfinite(g) ? std::max(g, gu) : gu;
      }
      f.gain_percent(i) = g;
    }
    f.score = std::isfinite(before_cost) && before_cost > 0 ? std::clamp(1.0 - v.cost / before_cost, 0.0, 1.0)
                                                            : (std::isfinite(v.cost) ? 1.0 : 0.0);
    f.rank_gain = mean_or(f.gain_percent, 100.0 * f.score);
    if (!std::isfinite(f.rank_gain)) f.rank_gain = std::isfinite(v.cost) ? 100.0 * f.score : -kInf;
    f.evidence = c.evidence;
    res.findings.push_back(std::move(f));
  }
  std::stable_sort(res.findings.begin(), res.findings.end(),
                   [](const Finding& a, const Finding& b) { return a.rank_gain > b.rank_gain; });

  // ---- parsimony: among findings whose gains tie (within 0.5 point or 3 %),
  // the one with fewer parameters comes first (a change at the first sample
  // is a gain error, a mode that only rescales is a gain error, ...) ----
  auto complexity = [&](const Finding& f) { return parameter_count(f.cause); };

  for (size_t i = 0; i + 1 < res.findings.size(); ++i) {
    // Within the tie band of finding i, move the simplest to position i.
    const double band = std::max(0.5, 0.03 * std::abs(res.findings[i].rank_gain));
    size_t pick = i;
    for (size_t k = i + 1; k < res.findings.size(); ++k)
      if (res.findings[k].rank_gain >= res.findings[i].rank_gain - band &&
          complexity(res.findings[k]) < complexity(res.findings[pick]))
        pick = k;
    if (pick != i) std::rotate(res.findings.begin() + static_cast<std::ptrdiff_t>(i),
                               res.findings.begin() + static_cast<std::ptrdiff_t>(pick),
                               res.findings.begin() + static_cast<std::ptrdiff_t>(pick) + 1);
  }

  // ---- input vs output offset: equivalent in steady state ----
  {
    auto find = [&](Cause c) -> Finding* {
      for (Finding& f : res.findings)
        if (f.cause == c) return &f;
      return nullptr;
    };
    Finding* fo = find(Cause::kOutputOffset);
    Finding* fi = find(Cause::kInputOffset);
    if (fo != nullptr && fi != nullptr) {
      const double top = std::max(fo->rank_gain, fi->rank_gain);
      if (top >= options.min_gain_percent && std::abs(fo->rank_gain - fi->rank_gain) <= 0.15 * top + 0.2) {
        // The start transient tells them apart when the rig started at rest.
        // Compare the fits over the start transient (five time constants of
        // the slowest baseline mode) with the state at rest, and require the
        // winner's at-rest fit to be nearly as good as with its state free
        // (its excess a quarter of the other's at most: the rig did start at rest).
        double slowest = 0.0;
        for (const Mode& md : modes(baseline)) slowest = std::max(slowest, std::abs(md.eigenvalue));
        const Eigen::Index T = std::clamp<Eigen::Index>(
            static_cast<Eigen::Index>(5.0 / std::max(1e-3, 1.0 - std::min(slowest, 0.999))), 20, N / 4);
        const Scaling sc(identification, closed);
        auto window_cost = [&](const ExtendedFit& fit) {
          if (!std::isfinite(fit.cost)) return kInf;
          const Dataset w = identification.segment(0, T);
          const Eigen::VectorXd e =
              sc.stack(w.y, w.u) - sc.stack(fit.signals.y.leftCols(T), fit.signals.u.leftCols(T));
          return e.squaredNorm();
        };
        const double co = window_cost(evaluate_extended(fo->model, identification, ctrl, 0, true));
        const double ci = window_cost(evaluate_extended(fi->model, identification, ctrl, 0, true));
        const double lo = std::min(co, ci), hi = std::max(co, ci);
        const ExtendedModel& lo_model = co < ci ? fo->model : fi->model;
        const double lo_free = window_cost(evaluate_extended(lo_model, identification, ctrl, 0, false));
        std::string note;
        Cause winner = fo->rank_gain >= fi->rank_gain ? Cause::kOutputOffset : Cause::kInputOffset;
        // Decisive when the at-rest error difference is well above what the
        // noise of the window explains (per-sample variance lo/T).
        const double noise = lo / static_cast<double>(T);
        if (std::isfinite(lo) && hi - lo > 6.0 * noise * std::sqrt(static_cast<double>(T)) &&
            lo - lo_free < 0.25 * (hi - lo_free)) {
          winner = co < ci ? Cause::kOutputOffset : Cause::kInputOffset;
          note = std::string("input and output offsets fit equally with the initial state free; started at rest, the ") +
                 (winner == Cause::kOutputOffset ? "output" : "input") + " offset explains the start transient (first " + std::to_string(T) + " samples, error " +
                 fmt(hi / lo, 3) + "x smaller than the other)";
        } else if (std::isfinite(lo) && hi > lo && lo - lo_free < 0.25 * (hi - lo_free)) {
          // Consistent with a start at rest but not decisive: the start
          // transient is the only part of the record that tells them apart
          // (their gains agree by the equivalence), so it orders them.
          winner = co < ci ? Cause::kOutputOffset : Cause::kInputOffset;
          note = std::string("input and output offsets are nearly equivalent on these data: started at rest, the ") +
                 (winner == Cause::kOutputOffset ? "output" : "input") + " offset fits the start transient better (first " +
                 std::to_string(T) + " samples, error " + fmt(hi / lo, 3) +
                 "x smaller, but within what the noise of that window explains): both are listed";
        } else {
          note = "input and output offsets are equivalent on these data (steady state; the start transient does not "
                 "tell them apart: at-rest errors over the first " + std::to_string(T) + " samples " + fmt(co, 3) +
                 " (output offset) and " + fmt(ci, 3) + " (input offset), " + fmt(lo_free, 3) +
                 " with the state free): both are listed";
        }
        fo->evidence += "; " + note;
        fi->evidence += "; " + note;
        // Put the winner first among the two.
        auto io = std::find_if(res.findings.begin(), res.findings.end(), [&](const Finding& f) { return f.cause == Cause::kOutputOffset; });
        auto ii = std::find_if(res.findings.begin(), res.findings.end(), [&](const Finding& f) { return f.cause == Cause::kInputOffset; });
        auto first = std::min(io, ii), second = std::max(io, ii);
        if (first->cause != winner) std::iter_swap(first, second);
      }
    }
  }

  // ---- keep what gains; `none` when nothing does ----
  std::vector<Finding> kept;
  for (Finding& f : res.findings)
    if (f.rank_gain >= options.min_gain_percent && f.p_value <= options.max_p_value) {
      if (!f.significance.empty()) f.evidence += "; significance on the identification data: " + f.significance;
      kept.push_back(std::move(f));
    }
  if (kept.empty()) {
    Finding none;
    none.cause = Cause::kNone;
    none.model = base;
    none.fit_percent_after = res.fit_percent_before;
    none.input_fit_percent_after = res.input_fit_percent_before;
    none.gain_percent = Eigen::VectorXd::Zero(q);
    double best = 0;
    std::string best_name;
    const Finding* best_f = nullptr;
    for (const Finding& f : res.findings)
      if (f.rank_gain > best || best_name.empty()) {
        best = f.rank_gain;
        best_name = to_string(f.cause);
        best_f = &f;
      }
    std::string best_note;
    if (!best_name.empty()) {
      best_note = " (best: " + best_name + ", " + fmt(best, 2) + " points";
      // A gain above the threshold that is not significant: say so.
      if (best_f != nullptr && best >= options.min_gain_percent && !best_f->significance.empty())
        best_note += ", not significant on the identification data: " + best_f->significance;
      best_note += ")";
    }
    bool white = residual_finite;
    for (Eigen::Index i = 0; residual_finite && i < ra.whiteness_p_value.size(); ++i)
      white = white && ra.whiteness_p_value(i) >= 0.01 && ra.independence_p_value(i) >= 0.01;
    none.score = 1.0;
    none.evidence = (white ? std::string("residual white and independent of the input: ")
                           : std::string("no cause of the vocabulary explains the residual (coloured noise?): ")) +
                    res.residual_summary + "; no extension gains " + fmt(options.min_gain_percent) +
                    " fit-percent point on the validation data with p <= " + fmt(options.max_p_value, 2) +
                    " on the identification data" + best_note;
    kept.push_back(std::move(none));
  }
  res.findings = std::move(kept);
  res.extended_model = res.findings.front().model;
  res.fit_percent_after = res.findings.front().fit_percent_after;
  res.input_fit_percent_after = res.findings.front().input_fit_percent_after;
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
