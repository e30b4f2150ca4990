#include "core/validate.hpp"

#include <cmath>
#include <limits>
#include <sstream>

#include "core/simulate.hpp"

namespace loopid {

const char* to_string(SimulationMode mode) {
  switch (mode) {
    case SimulationMode::kAuto: return "auto";
    case SimulationMode::kOpenLoop: return "open_loop";
    case SimulationMode::kClosedLoop: return "closed_loop";
  }
  return "unknown";
}

Eigen::VectorXd model_fit(const Eigen::MatrixXd& y, const Eigen::MatrixXd& yhat) {
  LOOPID_THROW_UNLESS(y.rows() == yhat.rows() && y.cols() == yhat.cols(), "y and yhat sizes differ");
  Eigen::VectorXd fit(y.rows());
  for (Eigen::Index i = 0; i < y.rows(); ++i) {
    const double den = (y.row(i).array() - y.row(i).mean()).matrix().norm();
    const double num = (y.row(i) - yhat.row(i)).norm();
    if (!std::isfinite(num)) {
      fit(i) = std::numeric_limits<double>::quiet_NaN();
    } else if (den > 0) {
      fit(i) = 100.0 * (1.0 - num / den);
    } else {
      fit(i) = num == 0 ? 100.0 : 0.0;
    }
  }
  return fit;
}

// Regularized upper incomplete gamma Q(a, x) (series / continued fraction).
static double gamma_q(double a, double x) {
  if (x <= 0) return 1.0;
  int sign = 0;
  const double lg = lgamma_r(a, &sign);  // reentrant: std::lgamma writes the global signgam
  if (x < a + 1.0) {
    double sum = 1.0 / a, term = sum;
    for (int n = 1; n < 10000; ++n) {
      term *= x / (a + n);
      sum += term;
      if (std::abs(term) < std::abs(sum) * 1e-15) break;
    }
    return std::max(0.0, 1.0 - sum * std::exp(-x + a * std::log(x) - lg));
  }
  const double tiny = 1e-300;
  double b = x + 1.0 - a, c = 1.0 / tiny, d = 1.0 / b, h = d;
  for (int i = 1; i < 10000; ++i) {
    const double an = -i * (i - a);
    b += 2.0;
    d = an * d + b;
    if (std::abs(d) < tiny) d = tiny;
    c = b + an / c;
    if (std::abs(c) < tiny) c = tiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < 1e-15) break;
  }
  return std::exp(-x + a * std::log(x) - lg) * h;
}

double chi_square_survival(double x, double dof) {
  if (!(dof > 0)) return std::numeric_limits<double>::quiet_NaN();
  return gamma_q(0.5 * dof, 0.5 * x);
}

ResidualAnalysis analyze_residuals(const Eigen::MatrixXd& e_in, const Eigen::MatrixXd& u_in, int max_lag) {
  ResidualAnalysis ra;
  const Eigen::Index q = e_in.rows(), m = u_in.rows(), N = e_in.cols();
  max_lag = static_cast<int>(std::max<Eigen::Index>(1, std::min<Eigen::Index>(max_lag, N / 4)));
  ra.max_lag = max_lag;
  ra.confidence_95 = 1.96 / std::sqrt(static_cast<double>(N));
  Eigen::MatrixXd e = e_in.colwise() - e_in.rowwise().mean();
  Eigen::MatrixXd u = u_in.colwise() - u_in.rowwise().mean();
  ra.autocorrelation.setZero(q, max_lag + 1);
  ra.whiteness_p_value.setZero(q);
  ra.independence_p_value.setZero(q);
  ra.cross_correlation.assign(q, std::vector<Eigen::VectorXd>(m, Eigen::VectorXd::Zero(2 * max_lag + 1)));
  const double Nd = static_cast<double>(N);
  for (Eigen::Index i = 0; i < q; ++i) {
    const double c0 = e.row(i).squaredNorm();
    double Q = 0.0;
    for (int L = 0; L <= max_lag; ++L) {
      const double c = c0 > 0 ? e.row(i).head(N - L).dot(e.row(i).tail(N - L)) / c0 : 0.0;
      ra.autocorrelation(i, L) = c;
      if (L > 0) Q += c * c / (Nd - L);
    }
    Q *= Nd * (Nd + 2.0);  // Ljung–Box
    ra.whiteness_p_value(i) = chi_square_survival(Q, max_lag);
    double S = 0.0;
    int dof = 0;
    for (Eigen::Index j = 0; j < m; ++j) {
      const double cu = u.row(j).squaredNorm();
      const double den = std::sqrt(c0 * cu);
      for (int L = -max_lag; L <= max_lag; ++L) {
        // R_eu(L) = Σ e(k) u(k − L): positive lags = residual after input.
        double c = 0.0;
        if (den > 0) {
          if (L >= 0) c = e.row(i).tail(N - L).dot(u.row(j).head(N - L)) / den;
          else c = e.row(i).head(N + L).dot(u.row(j).tail(N + L)) / den;
        }
        ra.cross_correlation[i][j](L + max_lag) = c;
        if (L >= 0) {
          S += c * c;
          ++dof;
        }
      }
    }
    ra.independence_p_value(i) = dof > 0 ? chi_square_survival(Nd * S, dof) : 1.0;
  }
  return ra;
}

ValidationResult validate(const StateSpace& model, const Dataset& data, const Controller* controller,
                          const ValidationOptions& options) {
  ValidationResult v;
  model.check_consistent();
  data.check_consistent();
  LOOPID_THROW_UNLESS(data.num_inputs() == model.num_inputs() && data.num_outputs() == model.num_outputs(),
                      "data has " + std::to_string(data.num_inputs()) + " inputs and " +
                          std::to_string(data.num_outputs()) + " outputs, the model " +
                          std::to_string(model.num_inputs()) + " and " + std::to_string(model.num_outputs()));
  const bool stable = model.is_stable(1e-6);
  const bool have_controller = controller != nullptr && !controller->empty();
  const Eigen::MatrixXd r = data.reference();
  const bool have_r = r.rows() == model.num_inputs();
  SimulationMode mode = options.simulation;
  if (mode == SimulationMode::kAuto) {
    if (stable) {
      mode = SimulationMode::kOpenLoop;
      v.simulation_reason = "the model is stable: free run driven by the measured input u";
    } else if (have_controller && have_r) {
      mode = SimulationMode::kClosedLoop;
      v.simulation_reason =
          "the model is unstable (or integrating) in open loop: the loop is closed with the " + controller->origin +
          " controller, driven by the measured reference r";
    } else {
      mode = SimulationMode::kOpenLoop;
      v.simulation_reason = "the model is unstable in open loop but no controller and reference are available: "
                            "free run (expect divergence)";
    }
  } else if (mode == SimulationMode::kClosedLoop) {
    if (!have_controller || !have_r) {
      v.status = Status::kInvalidInput;
      v.message = "closed-loop simulation needs a controller (given or identified by OCID) and the reference r";
      return v;
    }
    v.simulation_reason = "closed loop requested: " + controller->origin + " controller driven by r";
  } else {
    v.simulation_reason = "open loop requested: free run driven by u";
  }
  v.simulation = mode;
  if (mode == SimulationMode::kClosedLoop) {
    v.controller_origin = controller->origin;
    const Eigen::VectorXd z0 = estimate_initial_state_closed_loop(model, *controller, r, data.y, data.u,
                                                                  options.closed_loop_input_weight);
    const Eigen::Index n = model.order();
    v.x0 = z0.head(n);
    ClosedLoopSignals s = simulate_closed_loop(model, *controller, r, v.x0,
                                               z0.size() > n ? Eigen::VectorXd(z0.tail(z0.size() - n)) : Eigen::VectorXd());
    v.simulated_y = s.y;
    v.simulated_u = s.u;
    v.input_fit_percent = model_fit(data.u, s.u);
    if (s.diverged) v.message = "closed-loop simulation diverged";
  } else {
    v.x0 = estimate_initial_state(model, data.u, data.y);
    v.simulated_y = simulate(model, data.u, v.x0);
    if (!v.simulated_y.allFinite()) v.message = "free-run simulation diverged";
  }
  v.fit_percent = model_fit(data.y, v.simulated_y);
  Eigen::MatrixXd e;
  if (model.has_kalman_gain()) {
    const Eigen::VectorXd xp = estimate_initial_state_predictor(model, data.u, data.y);
    v.predicted_y = predict(model, data.u, data.y, xp);
    v.prediction_fit_percent = model_fit(data.y, v.predicted_y);
    e = data.y - v.predicted_y;
  } else {
    e = data.y - v.simulated_y;
  }
  if (e.allFinite()) v.residuals = analyze_residuals(e, data.u, options.max_lag);
  v.status = Status::kSuccess;
  return v;
}

}  // namespace loopid
