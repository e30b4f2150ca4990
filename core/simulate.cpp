#include "core/simulate.hpp"

#include <cmath>
#include <functional>
#include <limits>

#include "core/status.hpp"

namespace loopid {

namespace {

Eigen::VectorXd initial(const Eigen::VectorXd& x0, Eigen::Index n) {
  if (x0.size() == 0) return Eigen::VectorXd::Zero(n);
  LOOPID_THROW_UNLESS(x0.size() == n, "x0 has " + std::to_string(x0.size()) + " entries, expected " + std::to_string(n));
  return x0;
}

// Least squares x0 for a response affine in x0: signal(x0) = base + Σ x0_j free_j.
Eigen::VectorXd fit_x0(const Eigen::MatrixXd& target, const Eigen::MatrixXd& base,
                       const std::vector<Eigen::MatrixXd>& free_responses) {
  const Eigen::Index n = static_cast<Eigen::Index>(free_responses.size());
  if (n == 0) return Eigen::VectorXd();
  const Eigen::Index len = target.size();
  Eigen::MatrixXd Phi(len, n);
  for (Eigen::Index j = 0; j < n; ++j) Phi.col(j) = free_responses[j].reshaped();
  Eigen::VectorXd rhs = (target - base).reshaped();
  // Guard against non-finite responses (diverging free runs).
  if (!Phi.allFinite() || !rhs.allFinite()) return Eigen::VectorXd::Zero(n);
  // Scale columns for conditioning.
  Eigen::VectorXd s = Phi.colwise().norm().transpose();
  for (Eigen::Index j = 0; j < n; ++j)
    if (!(s(j) > 0)) s(j) = 1.0;
  Eigen::MatrixXd Ps = Phi * s.cwiseInverse().asDiagonal();
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(Ps);
  qr.setThreshold(1e-10);
  Eigen::VectorXd x = qr.solve(rhs);
  return s.cwiseInverse().asDiagonal() * x;
}

}  // namespace

Eigen::MatrixXd simulate(const StateSpace& model, const Eigen::MatrixXd& u, const Eigen::VectorXd& x0) {
  LOOPID_THROW_UNLESS(u.rows() == model.num_inputs(),
                      "u has " + std::to_string(u.rows()) + " rows, the model " + std::to_string(model.num_inputs()) + " inputs");
  const Eigen::Index N = u.cols();
  Eigen::VectorXd x = initial(x0, model.order());
  Eigen::MatrixXd y(model.num_outputs(), N);
  for (Eigen::Index k = 0; k < N; ++k) {
    y.col(k).noalias() = model.C * x + model.D * u.col(k);
    x = model.A * x + model.B * u.col(k);
  }
  return y;
}

Eigen::MatrixXd predict(const StateSpace& model, const Eigen::MatrixXd& u, const Eigen::MatrixXd& y,
                        const Eigen::VectorXd& x0) {
  if (!model.has_kalman_gain()) return simulate(model, u, x0);
  LOOPID_THROW_UNLESS(u.cols() == y.cols(), "u and y lengths differ");
  const Eigen::Index N = u.cols();
  Eigen::VectorXd x = initial(x0, model.order());
  Eigen::MatrixXd yh(model.num_outputs(), N);
  for (Eigen::Index k = 0; k < N; ++k) {
    yh.col(k).noalias() = model.C * x + model.D * u.col(k);
    x = model.A * x + model.B * u.col(k) + model.K * (y.col(k) - yh.col(k));
  }
  return yh;
}

ClosedLoopSignals simulate_closed_loop(const StateSpace& plant, const Controller& controller, const Eigen::MatrixXd& r,
                                       const Eigen::VectorXd& x0, const Eigen::VectorXd& xc0) {
  LOOPID_THROW_UNLESS(!controller.empty(), "no controller to close the loop with");
  const int m = plant.num_inputs(), q = plant.num_outputs();
  LOOPID_THROW_UNLESS(controller.num_references == m && controller.num_outputs == q,
                      "controller is for " + std::to_string(controller.num_references) + " inputs and " +
                          std::to_string(controller.num_outputs) + " outputs, the plant has " + std::to_string(m) +
                          " and " + std::to_string(q));
  LOOPID_THROW_UNLESS(r.rows() == m, "r has " + std::to_string(r.rows()) + " rows, expected " + std::to_string(m));
  const Eigen::Index N = r.cols();
  ClosedLoopSignals out;
  out.y.setZero(q, N);
  out.u.setZero(m, N);
  Eigen::VectorXd x = initial(x0, plant.order());
  const double limit = 1e12;
  ControllerRunner runner(controller, N, xc0);
  const Eigen::MatrixXd& Dy = runner.y_feedthrough();
  const bool algebraic = (Dy.norm() > 0) && (plant.D.norm() > 0);
  Eigen::PartialPivLU<Eigen::MatrixXd> loop;
  if (algebraic) loop.compute(Eigen::MatrixXd::Identity(m, m) - Dy * plant.D);
  for (Eigen::Index k = 0; k < N; ++k) {
    // u = ff + Dy (C x + D u)  =>  (I − Dy D) u = ff + Dy C x.
    Eigen::VectorXd uk = runner.feedforward(r.col(k)) + Dy * (plant.C * x);
    if (algebraic) uk = loop.solve(uk);
    const Eigen::VectorXd yk = plant.C * x + plant.D * uk;
    out.u.col(k) = uk;
    out.y.col(k) = yk;
    runner.update(r.col(k), yk, uk);
    x = plant.A * x + plant.B * uk;
    if (!(x.cwiseAbs().maxCoeff() < limit)) {
      out.diverged = true;
      out.y.rightCols(N - k - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
      out.u.rightCols(N - k - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
      break;
    }
  }
  return out;
}

std::vector<Eigen::MatrixXd> free_responses(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, Eigen::Index samples) {
  const Eigen::Index n = A.rows();
  std::vector<Eigen::MatrixXd> free(n, Eigen::MatrixXd(C.rows(), samples));
  Eigen::MatrixXd X = Eigen::MatrixXd::Identity(n, n);  // A^k
  for (Eigen::Index k = 0; k < samples; ++k) {
    const Eigen::MatrixXd CX = C * X;
    for (Eigen::Index j = 0; j < n; ++j) free[j].col(k) = CX.col(j);
    X = A * X;
  }
  return free;
}

Eigen::VectorXd estimate_initial_state(const StateSpace& model, const Eigen::MatrixXd& u, const Eigen::MatrixXd& y) {
  return fit_x0(y, simulate(model, u), free_responses(model.A, model.C, u.cols()));
}

Eigen::VectorXd estimate_initial_state_predictor(const StateSpace& model, const Eigen::MatrixXd& u,
                                                 const Eigen::MatrixXd& y) {
  if (!model.has_kalman_gain()) return estimate_initial_state(model, u, y);
  return fit_x0(y, predict(model, u, y), free_responses(model.A - model.K * model.C, model.C, u.cols()));
}

Eigen::VectorXd estimate_initial_state_closed_loop(const StateSpace& plant, const Controller& controller,
                                                   const Eigen::MatrixXd& r, const Eigen::MatrixXd& y,
                                                   const Eigen::MatrixXd& u, double input_weight) {
  const Eigen::Index n = plant.order(), N = r.cols();
  const int q = plant.num_outputs(), m = plant.num_inputs();
  const bool use_u = input_weight > 0 && u.rows() == m && u.cols() == N;
  // Per-channel scaling so outputs and inputs count alike.
  Eigen::VectorXd sy(q), su(m);
  for (int i = 0; i < q; ++i) {
    const double s = std::sqrt((y.row(i).array() - y.row(i).mean()).square().mean());
    sy(i) = s > 0 ? 1.0 / s : 1.0;
  }
  for (int i = 0; i < m; ++i) {
    const double s = use_u ? std::sqrt((u.row(i).array() - u.row(i).mean()).square().mean()) : 1.0;
    su(i) = s > 0 ? input_weight / s : 1.0;
  }
  auto stack = [&](const ClosedLoopSignals& s) {
    Eigen::MatrixXd z(use_u ? q + m : q, N);
    z.topRows(q) = sy.asDiagonal() * s.y;
    if (use_u) z.bottomRows(m) = su.asDiagonal() * s.u;
    return z;
  };
  Eigen::MatrixXd target(use_u ? q + m : q, N);
  target.topRows(q) = sy.asDiagonal() * y;
  if (use_u) target.bottomRows(m) = su.asDiagonal() * u;
  const Eigen::MatrixXd base = stack(simulate_closed_loop(plant, controller, r));
  std::vector<Eigen::MatrixXd> free;
  const Eigen::MatrixXd zero_r = Eigen::MatrixXd::Zero(m, N);
  const Eigen::Index nc = controller.form == Controller::Form::kStateSpace ? controller.order() : 0;
  for (Eigen::Index j = 0; j < n + nc; ++j) {
    const Eigen::VectorXd e = Eigen::VectorXd::Unit(n + nc, j);
    free.push_back(stack(simulate_closed_loop(plant, controller, zero_r, e.head(n), nc > 0 ? Eigen::VectorXd(e.tail(nc)) : Eigen::VectorXd())));
  }
  return fit_x0(target, base, free);
}

std::vector<Eigen::MatrixXd> step_response(const StateSpace& model, int steps) {
  std::vector<Eigen::MatrixXd> out;
  for (int j = 0; j < model.num_inputs(); ++j) {
    Eigen::MatrixXd u = Eigen::MatrixXd::Zero(model.num_inputs(), steps);
    u.row(j).setOnes();
    out.push_back(simulate(model, u));
  }
  return out;
}

std::vector<Eigen::MatrixXd> closed_loop_step_response(const StateSpace& plant, const Controller& controller,
                                                       int steps) {
  std::vector<Eigen::MatrixXd> out;
  for (int j = 0; j < plant.num_inputs(); ++j) {
    Eigen::MatrixXd r = Eigen::MatrixXd::Zero(plant.num_inputs(), steps);
    r.row(j).setOnes();
    out.push_back(simulate_closed_loop(plant, controller, r).y);
  }
  return out;
}

}  // namespace loopid
