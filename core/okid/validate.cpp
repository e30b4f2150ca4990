#include "core/okid/validate.hpp"

#include "core/model/checks.hpp"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <sstream>
#include <thread>

#include "core/model/simulate.hpp"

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
  const Eigen::Index q = y.rows(), N = y.cols();
  // Column-major passes over both signals (one for the means, one for the
  // two sums of squares) instead of strided row operations.
  Eigen::VectorXd mean = Eigen::VectorXd::Zero(q), den2 = Eigen::VectorXd::Zero(q), num2 = Eigen::VectorXd::Zero(q);
  for (Eigen::Index k = 0; k < N; ++k) mean += y.col(k);
  if (N > 0) mean /= static_cast<double>(N);
  for (Eigen::Index k = 0; k < N; ++k)
    for (Eigen::Index i = 0; i < q; ++i) {
      const double d = y(i, k) - mean(i), e = y(i, k) - yhat(i, k);
      den2(i) += d * d;
      num2(i) += e * e;
    }
  Eigen::VectorXd fit(q);
  for (Eigen::Index i = 0; i < q; ++i) {
    const double den = std::sqrt(den2(i));
    const double num = std::sqrt(num2(i));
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

namespace {

using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

double dot(const double* a, const double* b, Eigen::Index n) {
  return Eigen::Map<const Eigen::VectorXd>(a, n).dot(Eigen::Map<const Eigen::VectorXd>(b, n));
}

/// Correlation analysis of e = y − yhat (yhat null: e = y) against u.
/// The samples are taken in blocks: each block, with the max_lag samples
/// before it, is copied mean-removed into a small buffer with one contiguous
/// row per channel, and every lagged product of the block is a vectorised dot
/// product on that buffer. O(N·q·(q+m)·lags) work, O(block·(q+m)) memory: no
/// N-sized copy of the residual or the input.
/// Records from this length on are split in two for the correlation sums
/// and the simulation / prediction passes (see `threads`).
constexpr Eigen::Index kSplitSamples = 65536;

ResidualAnalysis residual_correlations(const Eigen::MatrixXd& y, const Eigen::MatrixXd* yhat,
                                       const Eigen::MatrixXd& u, int max_lag, int threads = 1,
                                       const CancelToken* cancel = nullptr) {
  ResidualAnalysis ra;
  const Eigen::Index q = y.rows(), m = u.rows(), N = y.cols();
  LOOPID_THROW_UNLESS(yhat == nullptr || (yhat->rows() == q && yhat->cols() == N), "y and yhat sizes differ");
  LOOPID_THROW_UNLESS(m == 0 || u.cols() == N, "residual and input lengths differ");
  max_lag = static_cast<int>(std::max<Eigen::Index>(1, std::min<Eigen::Index>(max_lag, N / 4)));
  ra.max_lag = max_lag;
  ra.confidence_95 = 1.96 / std::sqrt(static_cast<double>(N));
  const Eigen::Index Lm = max_lag;

  Eigen::VectorXd e_mean = Eigen::VectorXd::Zero(q), u_mean = Eigen::VectorXd::Zero(m);
  for (Eigen::Index k = 0; k < N; ++k) {
    e_mean += y.col(k);
    if (yhat) e_mean -= yhat->col(k);
    if (m > 0) u_mean += u.col(k);
  }
  if (N > 0) {
    e_mean /= static_cast<double>(N);
    u_mean /= static_cast<double>(N);
  }

  // Sums over k: auto(i, L) = Σ e_i(k) e_i(k−L); pos[i·m+j](L) = Σ e_i(k) u_j(k−L);
  // neg[i·m+j](L) = Σ u_j(k) e_i(k−L) (the cross-correlation at lag −L).
  // Over a long record the samples are cut into two fixed halves summed
  // separately (on two threads when allowed) and added in order: the same
  // result for any thread count.
  struct Sums {
    Eigen::MatrixXd auto_sum, pos, neg;
    Eigen::VectorXd uu;
  };
  auto sums_over = [&](Eigen::Index first, Eigen::Index last, Sums* out) {
    out->auto_sum = Eigen::MatrixXd::Zero(q, Lm + 1);
    out->pos = Eigen::MatrixXd::Zero(q * m, Lm + 1);
    out->neg = Eigen::MatrixXd::Zero(q * m, Lm + 1);
    out->uu = Eigen::VectorXd::Zero(m);
    const Eigen::Index block = 4096;
    RowMajor buf(q + m, block + Lm);  // column c holds sample k0 − Lm + c
    CancelPoller poller(cancel, "residual correlations");
    const double sample_units = static_cast<double>(q + 2 * m + (Lm + 1) * q * (1 + 2 * m));
    for (Eigen::Index k0 = first; k0 < last; k0 += block) {
      const Eigen::Index k1 = std::min(last, k0 + block);
      poller.work(sample_units * static_cast<double>(k1 - k0 + Lm));
      const Eigen::Index off = k0 - Lm;
      for (Eigen::Index s = std::max<Eigen::Index>(0, off); s < k1; ++s) {
        const Eigen::Index c = s - off;
        for (Eigen::Index i = 0; i < q; ++i) buf(i, c) = y(i, s) - (yhat ? (*yhat)(i, s) : 0.0) - e_mean(i);
        for (Eigen::Index j = 0; j < m; ++j) buf(q + j, c) = u(j, s) - u_mean(j);
      }
      auto at = [&](Eigen::Index row, Eigen::Index sample) { return buf.data() + row * buf.cols() + (sample - off); };
      for (Eigen::Index j = 0; j < m; ++j) out->uu(j) += dot(at(q + j, k0), at(q + j, k0), k1 - k0);
      for (Eigen::Index L = 0; L <= Lm; ++L) {
        const Eigen::Index start = std::max(k0, L);
        const Eigen::Index len = k1 - start;
        if (len <= 0) continue;
        for (Eigen::Index i = 0; i < q; ++i) {
          out->auto_sum(i, L) += dot(at(i, start), at(i, start - L), len);
          for (Eigen::Index j = 0; j < m; ++j) {
            out->pos(i * m + j, L) += dot(at(i, start), at(q + j, start - L), len);
            if (L > 0) out->neg(i * m + j, L) += dot(at(q + j, start), at(i, start - L), len);
          }
        }
      }
    }
  };
  Sums total, second;
  const Eigen::Index cut = N >= kSplitSamples ? N / 2 : N;
  if (cut < N && threads != 1) {
    std::exception_ptr worker_error;  // Cancelled, from a checkpoint of the worker
    std::thread worker([&] {
      try {
        sums_over(cut, N, &second);
      } catch (...) {
        worker_error = std::current_exception();
      }
    });
    try {
      sums_over(0, cut, &total);
    } catch (...) {
      worker.join();
      throw;
    }
    worker.join();
    if (worker_error) std::rethrow_exception(worker_error);
  } else {
    sums_over(0, cut, &total);
    if (cut < N) sums_over(cut, N, &second);
  }
  if (cut < N) {
    total.auto_sum += second.auto_sum;
    total.pos += second.pos;
    total.neg += second.neg;
    total.uu += second.uu;
  }
  const Eigen::MatrixXd& auto_sum = total.auto_sum;
  const Eigen::MatrixXd& pos = total.pos;
  const Eigen::MatrixXd& neg = total.neg;
  const Eigen::VectorXd& uu = total.uu;

  ra.autocorrelation.setZero(q, Lm + 1);
  ra.whiteness_p_value.setZero(q);
  ra.independence_p_value.setZero(q);
  ra.cross_correlation.assign(q, std::vector<Eigen::VectorXd>(m, Eigen::VectorXd::Zero(2 * Lm + 1)));
  const double Nd = static_cast<double>(N);
  for (Eigen::Index i = 0; i < q; ++i) {
    const double c0 = auto_sum(i, 0);
    double Q = 0.0;
    for (Eigen::Index L = 0; L <= Lm; ++L) {
      const double c = c0 > 0 ? auto_sum(i, L) / c0 : 0.0;
      ra.autocorrelation(i, L) = c;
      if (L > 0) Q += c * c / (Nd - static_cast<double>(L));
    }
    Q *= Nd * (Nd + 2.0);  // Ljung–Box
    ra.whiteness_p_value(i) = chi_square_survival(Q, static_cast<double>(Lm));
    double S = 0.0;
    int dof = 0;
    for (Eigen::Index j = 0; j < m; ++j) {
      const double den = std::sqrt(c0 * uu(j));
      for (Eigen::Index L = -Lm; L <= Lm; ++L) {
        // R_eu(L) = Σ e(k) u(k − L): positive lags = residual after input.
        double c = 0.0;
        if (den > 0) c = (L >= 0 ? pos(i * m + j, L) : neg(i * m + j, -L)) / den;
        ra.cross_correlation[i][j](L + Lm) = c;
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

}  // namespace

ResidualAnalysis analyze_residuals(const Eigen::MatrixXd& e, const Eigen::MatrixXd& u, int max_lag,
                                   const CancelToken* cancel) {
  return residual_correlations(e, nullptr, u, max_lag, 1, cancel);
}

bool ValidationOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.that(simulation == SimulationMode::kAuto || simulation == SimulationMode::kOpenLoop ||
                 simulation == SimulationMode::kClosedLoop,
             "simulation", static_cast<int>(simulation), "auto, open_loop or closed_loop");
  check.at_least("max_lag", max_lag, 1);
  check.that(std::isfinite(closed_loop_input_weight) && closed_loop_input_weight >= 0, "closed_loop_input_weight",
             closed_loop_input_weight, "finite and >= 0");
  check.at_least("threads", threads, 0);
  return check.result(why);
}

SimulationChoice choose_simulation(SimulationMode requested, bool stable, const Controller* controller,
                                   bool have_reference, const SimulationWording& wording) {
  SimulationChoice c;
  const bool have_controller = controller != nullptr && !controller->empty();
  const std::string the = "the " + wording.noun + " is ";
  if (requested == SimulationMode::kAuto) {
    if (stable) {
      c.mode = SimulationMode::kOpenLoop;
      c.reason = the + "stable: free run driven by the measured input u";
    } else if (have_controller && have_reference) {
      c.mode = SimulationMode::kClosedLoop;
      c.reason = the + "unstable" + wording.closing + controller->origin +
                 " controller, driven by the measured reference r";
    } else {
      c.mode = SimulationMode::kOpenLoop;
      c.reason = the + "unstable" + wording.no_loop;
    }
  } else if (requested == SimulationMode::kClosedLoop) {
    if (!have_controller || !have_reference) {
      c.status = Status::kInvalidInput;
      c.message = wording.missing;
      return c;
    }
    c.mode = SimulationMode::kClosedLoop;
    c.reason = "closed loop requested: " + controller->origin + " controller driven by r";
  } else {
    c.mode = SimulationMode::kOpenLoop;
    c.reason = "open loop requested: free run driven by u";
  }
  return c;
}

SimulatedResponse simulate_as_validation(const StateSpace& model, const Dataset& data, const Controller* controller,
                                         SimulationMode mode, double input_weight, const CancelToken* cancel) {
  SimulatedResponse out;
  if (mode == SimulationMode::kClosedLoop) {
    LOOPID_THROW_UNLESS(controller != nullptr && !controller->empty(), "a closed-loop simulation needs a controller");
    Eigen::MatrixXd derived_r;
    if (!data.has_reference()) derived_r = data.reference();
    const Eigen::MatrixXd& r = data.has_reference() ? data.r : derived_r;
    const Eigen::VectorXd z0 =
        estimate_initial_state_closed_loop(model, *controller, r, data.y, data.u, input_weight, cancel);
    const Eigen::Index n = model.order();
    out.x0 = z0.head(n);
    if (z0.size() > n) out.xc0 = z0.tail(z0.size() - n);
    ClosedLoopSignals s = simulate_closed_loop(model, *controller, r, out.x0, out.xc0, cancel);
    out.y = std::move(s.y);
    out.u = std::move(s.u);
    out.diverged = s.diverged;
    return out;
  }
  out.x0 = estimate_initial_state(model, data.u, data.y, cancel);
  out.y = simulate(model, data.u, out.x0, cancel);
  out.diverged = !out.y.allFinite();
  return out;
}

ValidationResult validate(const StateSpace& model, const Dataset& data, const Controller* controller,
                          const ValidationOptions& options, const CancelToken* cancel) {
  ValidationResult v;
  model.check_consistent();
  data.check_consistent();
  LOOPID_THROW_UNLESS(data.num_inputs() == model.num_inputs() && data.num_outputs() == model.num_outputs(),
                      "data has " + std::to_string(data.num_inputs()) + " inputs and " +
                          std::to_string(data.num_outputs()) + " outputs, the model " +
                          std::to_string(model.num_inputs()) + " and " + std::to_string(model.num_outputs()));
  std::string why;
  if (!options.is_valid(&why)) {
    v.status = Status::kInvalidInput;
    v.message = why;
    return v;
  }
  // r is the measured reference, or u − u_f (formed only when the loop is closed).
  const Eigen::Index r_rows = data.has_reference() || data.has_feedback() ? data.u.rows() : 0;
  const SimulationChoice choice =
      choose_simulation(options.simulation, model.is_stable(1e-6), controller, r_rows == model.num_inputs());
  if (choice.status != Status::kSuccess) {
    v.status = choice.status;
    v.message = choice.message;
    return v;
  }
  const SimulationMode mode = choice.mode;
  v.simulation_reason = choice.reason;
  v.simulation = mode;
  if (mode == SimulationMode::kClosedLoop) {
    v.controller_origin = controller->origin;
    SimulatedResponse s = simulate_as_validation(model, data, controller, mode, options.closed_loop_input_weight, cancel);
    v.x0 = std::move(s.x0);
    v.simulated_y = std::move(s.y);
    v.simulated_u = std::move(s.u);
    v.input_fit_percent = model_fit(data.u, v.simulated_u);
    if (s.diverged) v.message = "closed-loop simulation diverged";
  }
  // The one-step predictor is independent of the simulation: on a long
  // record (and when allowed) it runs on a second thread.
  const bool parallel = options.threads != 1 && data.samples() >= kSplitSamples && model.has_kalman_gain() &&
                        std::thread::hardware_concurrency() >= 2;
  auto run_predictor = [&] {
    const Eigen::VectorXd xp = estimate_initial_state_predictor(model, data.u, data.y, cancel);
    v.predicted_y = predict(model, data.u, data.y, xp, cancel);
  };
  std::thread predictor;
  std::exception_ptr predictor_error;
  if (parallel)
    predictor = std::thread([&] {
      try {
        run_predictor();
      } catch (...) {
        predictor_error = std::current_exception();
      }
    });
  if (mode != SimulationMode::kClosedLoop) {
    try {
      SimulatedResponse s = simulate_as_validation(model, data, nullptr, mode, 0.0, cancel);
      v.x0 = std::move(s.x0);
      v.simulated_y = std::move(s.y);
    } catch (...) {
      if (predictor.joinable()) predictor.join();
      throw;
    }
    if (!v.simulated_y.allFinite()) v.message = "free-run simulation diverged";
  }
  if (predictor.joinable()) {
    predictor.join();
    if (predictor_error) std::rethrow_exception(predictor_error);
  } else if (model.has_kalman_gain()) {
    run_predictor();
  }
  v.fit_percent = model_fit(data.y, v.simulated_y);
  // Residuals e = y − ŷ of the one-step predictor (or of the simulation),
  // analysed without forming e (y is finite, so e is where ŷ is).
  const Eigen::MatrixXd* yhat = &v.simulated_y;
  if (model.has_kalman_gain()) {
    v.prediction_fit_percent = model_fit(data.y, v.predicted_y);
    yhat = &v.predicted_y;
  }
  if (yhat->allFinite() && data.y.allFinite())
    v.residuals = residual_correlations(data.y, yhat, data.u, options.max_lag, parallel ? 0 : 1, cancel);
  v.status = Status::kSuccess;
  return v;
}

}  // namespace loopid
