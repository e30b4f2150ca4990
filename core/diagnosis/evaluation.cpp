// The simulation error of an extended model with its initial state fitted by
// least squares (core/diagnosis/evaluation.hpp), and `evaluate_extended`.

#include <numeric>

#include "core/diagnosis/evaluation.hpp"
#include "core/model/pivoted_qr.hpp"
#include "core/model/simulate.hpp"

namespace loopid {
namespace diagnosis {

Scaling::Scaling(const Dataset& d, bool closed) : with_u(closed) {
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

Eigen::VectorXd Scaling::stack(const Eigen::MatrixXd& y, const Eigen::MatrixXd& u) const {
  const Eigen::Index q = y.rows(), m = with_u ? u.rows() : 0, N = y.cols();
  Eigen::MatrixXd z(q + m, N);
  z.topRows(q) = sy.asDiagonal() * y;
  if (m) z.bottomRows(m) = su.asDiagonal() * u;
  return z.reshaped();
}

namespace {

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

// Columns j of the initial-state regressor (scaled, stacked responses to a
// unit initial value of entry j of z0): exact superposition for a linear
// model, the linearisation about the zero state for a nonlinear one.
Eigen::MatrixXd initial_state_columns(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                                      Eigen::Index offset, const Scaling& sc, const std::vector<Eigen::Index>& index,
                                      const CancelToken* cancel) {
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
        if (fr.empty()) fr = free_responses(model.plant.A, model.plant.C, N, cancel);
        Phi.col(static_cast<Eigen::Index>(c)) = sc.stack(fr[static_cast<size_t>(j)], zero_u);
      } else {
        const Eigen::Index d = j - n - nc, ch = d % q;
        const bool is_sin = d >= q;
        Eigen::MatrixXd s = Eigen::MatrixXd::Zero(q, N);
        CancelPoller(cancel, "disturbance column").work(static_cast<double>(N * (q + 8)));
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
    const ExtendedSignals s =
        simulate_extended(h, zero, controller, Eigen::VectorXd::Unit(nz, index[c]), offset, cancel);
    Phi.col(static_cast<Eigen::Index>(c)) = sc.stack(s.y, s.u);
  }
  return Phi;
}

}  // namespace

StateBasis state_basis(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                       Eigen::Index offset, const CancelToken* cancel) {
  const bool closed = controller != nullptr && !controller->empty();
  const Scaling sc(data, closed);
  StateBasis b;
  b.states = model.plant.order() + (closed ? controller_states(controller) : 0);
  std::vector<Eigen::Index> index(static_cast<size_t>(b.states));
  std::iota(index.begin(), index.end(), Eigen::Index{0});
  b.Phi = initial_state_columns(model, data, controller, offset, sc, index, cancel);
  return b;
}

Evaluation evaluate(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                    Eigen::Index offset, bool at_rest, const StateBasis* basis, const CancelToken* cancel) {
  const bool closed = controller != nullptr && !controller->empty();
  const Scaling sc(data, closed);
  const Eigen::Index n = model.plant.order(), q = data.num_outputs();
  const Eigen::Index nc = closed ? controller_states(controller) : 0;
  const Eigen::Index nd = has_disturbance(model) ? 2 * q : 0;
  const Eigen::Index nz = n + nc + nd;
  const Eigen::VectorXd target = sc.stack(data.y, data.u);
  Evaluation ev;
  ExtendedSignals base = simulate_extended(model, data, controller, Eigen::VectorXd(), offset, cancel);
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
    const Eigen::MatrixXd cols = initial_state_columns(model, data, controller, offset, sc, computed, cancel);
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
      CancellableQR qr(Phi * s.cwiseInverse().asDiagonal(), cancel);
      qr.setThreshold(1e-10);
      const Eigen::VectorXd zf = s.cwiseInverse().asDiagonal() * qr.solve(rhs);
      for (Eigen::Index c = 0; c < nf; ++c) z(free_index[static_cast<size_t>(c)]) = zf(c);
    }
  }
  ExtendedSignals sim = simulate_extended(model, data, controller, z, offset, cancel);
  if (sim.diverged || !sim.y.allFinite()) return fail();
  ev.fit.z0 = z;
  ev.residual = target - sc.stack(sim.y, sim.u);
  ev.fit.cost = ev.residual.squaredNorm();
  ev.fit.fit_percent = model_fit(data.y, sim.y);
  if (closed) ev.fit.input_fit_percent = model_fit(data.u, sim.u);
  ev.fit.signals = std::move(sim);
  return ev;
}

}  // namespace diagnosis

ExtendedFit evaluate_extended(const ExtendedModel& model, const Dataset& data, const Controller* controller,
                              Eigen::Index sample_offset, bool x0_at_rest, const CancelToken* cancel) {
  return diagnosis::evaluate(model, data, controller, sample_offset, x0_at_rest, nullptr, cancel).fit;
}

}  // namespace loopid
