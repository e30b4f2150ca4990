// The Levenberg–Marquardt driver of the prediction-error refinement
// (core/okid/pem.hpp); the passes over the data are in pem_passes.cpp and
// pem_jacobian.cpp.

#include "core/okid/pem.hpp"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <memory>
#include <sstream>
#include <thread>

#include "core/model/checks.hpp"
#include "core/model/simulate.hpp"
#include "core/okid/pem_passes.hpp"

namespace loopid {

bool PemOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.at_least("max_iterations", max_iterations, 0);
  check.at_least("max_samples", max_samples, Eigen::Index{1});
  check.at_least("max_parameters", max_parameters, Eigen::Index{1});
  check.at_least("whole_record_steps", whole_record_steps, 0);
  check.at_least("relative_tolerance", relative_tolerance, 0.0);
  check.at_least("threads", threads, 0);
  return check.result(why);
}

namespace {

using namespace pem_detail;

/// Makes the predictor of `cur` stable enough to start from: its own, else
/// K = 0 for a stable A, else the steady-state Kalman gain of (A, C). `start`
/// says which; kUnstable (in `res`) when none is found.
Status stable_start(StateSpace* cur, std::string* start, PemResult* res) {
  *start = "from the initial model";
  if (predictor_radius(*cur) < 1.0) return Status::kSuccess;
  if (cur->is_stable(1e-6)) {
    // A stable plant can start from the output-error predictor (K = 0).
    cur->K.setZero();
    *start = "from the initial model with K = 0 (its A - K C was unstable)";
    return Status::kSuccess;
  }
  // Unstable A (a spurious ERA pole or an unstable plant): start from a
  // stabilising predictor, the steady-state Kalman gain of (A, C) for unit
  // state noise and output noise at the scale of C (any stabilising gain
  // will do as a start; the iterations then fit K with the rest).
  const Eigen::Index n = cur->order(), q = cur->num_outputs();
  const double c_scale = std::max(cur->C.squaredNorm() / static_cast<double>(q), 1e-12);
  Eigen::MatrixXd K;
  if (!kalman_gain(cur->A, cur->C, Eigen::MatrixXd::Identity(n, n), c_scale * Eigen::MatrixXd::Identity(q, q),
                   Eigen::MatrixXd::Zero(n, q), &K) ||
      !K.allFinite())
    return fail(res, Status::kUnstable,
                "not refined: A and the initial predictor A - K C are unstable and (A, C) has no stabilising "
                "Kalman gain");
  cur->K = K;
  if (!(predictor_radius(*cur) < 1.0))
    return fail(res, Status::kUnstable,
                "not refined: A and the initial predictor A - K C are unstable and the Kalman gain of (A, C) "
                "does not stabilise it");
  *start = "from the initial model with a stabilising Kalman gain (its A and A - K C were unstable)";
  return Status::kSuccess;
}

/// The cost over the whole record, taken as the mean over its two halves
/// (which can run on two threads): the first predicted from x̂(0) (the
/// window's estimate; the window is the record's start), the second from
/// x̂ = 0 at W samples before its first, those W run but not counted
/// (ρ^W ≤ 1e-8 with ρ the predictor's radius, at most the first half:
/// without the warm-up a slow predictor's restart transient biases the
/// whole-record optimum); and its gradient (θ without x̂(0)) by the adjoint pass.
class WholeRecord {
 public:
  WholeRecord(const Dataset& data, const Eigen::VectorXd& w, const DetrendInfo* op, const Layout& layout,
              const CancelToken* cancel)
      : data_(data), w_(w), op_(op), layout_(layout), cancel_(cancel), half_(data.samples() / 2) {}

  double cost(const StateSpace& model, const Eigen::VectorXd& x0, bool two_threads) const {
    if (!(predictor_radius(model) < 1.0)) return std::numeric_limits<double>::infinity();
    return over_halves(
        model, x0,
        [&](Eigen::Index begin, Eigen::Index count, int, const Eigen::VectorXd& start, Eigen::Index warm) {
          return cost_pass(model, start, data_, w_, op_, cancel_, begin, count, warm);
        },
        two_threads);
  }

  double gradient(const StateSpace& model, const Eigen::VectorXd& x0, Eigen::VectorXd* gradient,
                  bool two_threads) const {
    if (!(predictor_radius(model) < 1.0)) return std::numeric_limits<double>::infinity();
    Eigen::VectorXd parts[2];
    const double c = over_halves(
        model, x0,
        [&](Eigen::Index begin, Eigen::Index count, int part, const Eigen::VectorXd& start, Eigen::Index warm) {
          return adjoint_pass(model, data_, w_, op_, layout_, begin, count, &parts[part], cancel_, start, warm);
        },
        two_threads);
    if (std::isfinite(c)) *gradient = parts[0] + parts[1];
    return c;
  }

 private:
  // f(begin, count, part, start, warm-up) over the two halves, on two
  // threads when allowed: the mean weighted by their counted lengths.
  template <class F>
  double over_halves(const StateSpace& model, const Eigen::VectorXd& x0, const F& f, bool two_threads) const {
    const Eigen::Index total = data_.samples();
    const double rho = predictor_radius(model);
    Eigen::Index warm = half_;
    if (rho < 1.0 && rho > 0.0) warm = std::min<Eigen::Index>(half_, static_cast<Eigen::Index>(std::ceil(std::log(1e-8) / std::log(rho))));
    if (rho == 0.0) warm = std::min<Eigen::Index>(half_, model.order());
    const Eigen::VectorXd zero;
    double a = 0.0, b = 0.0;
    auto second = [&] { return f(half_ - warm, total - half_ + warm, 1, zero, warm); };
    if (two_threads) {
      std::exception_ptr error;
      std::thread other([&] {
        try {
          b = second();
        } catch (...) {
          error = std::current_exception();
        }
      });
      try {
        a = f(0, half_, 0, x0, 0);
      } catch (...) {
        other.join();
        throw;
      }
      other.join();
      if (error) std::rethrow_exception(error);
    } else {
      a = f(0, half_, 0, x0, 0);
      b = second();
    }
    return (a * static_cast<double>(half_) + b * static_cast<double>(total - half_)) / static_cast<double>(total);
  }

  const Dataset& data_;
  const Eigen::VectorXd& w_;
  const DetrendInfo* op_;
  const Layout& layout_;
  const CancelToken* cancel_;
  const Eigen::Index half_;
};

/// A value computed on a second thread from `start` on (joined by `get` or
/// the destructor), or on demand by `get` when it was not started.
class BackgroundValue {
 public:
  BackgroundValue() = default;
  BackgroundValue(const BackgroundValue&) = delete;
  BackgroundValue& operator=(const BackgroundValue&) = delete;
  ~BackgroundValue() {
    if (thread_.joinable()) thread_.join();
  }
  template <class F>
  void start(F f) {
    thread_ = std::thread([this, f] {
      try {
        value_ = f();
      } catch (...) {
        error_ = std::current_exception();
      }
    });
  }
  template <class F>
  double get(const F& f) {
    if (!thread_.joinable()) return f();
    thread_.join();
    if (error_) std::rethrow_exception(error_);
    return value_;
  }

 private:
  std::thread thread_;
  double value_ = 0.0;
  std::exception_ptr error_;
};

/// The iterate: the model and x̂(0) (θ packed), the Gauss–Newton matrix H,
/// gradient g (and the Jacobian's storage) of the last linearisation, the
/// cost at the model and the damping λ.
struct Iterate {
  StateSpace model;
  Eigen::VectorXd x0, theta, g, we;
  Eigen::MatrixXd H, jt;
  StateSpace lin_model;  ///< where H, jt, we were computed
  Eigen::VectorXd lin_x0;
  double cost = 0.0, lambda = 1e-3;
};

/// Levenberg–Marquardt on the window `d` from the linearisation in `it`:
/// up to 8 damped steps per iteration (λ × 4 after a rejected one, ÷ 3 after
/// an accepted one), stopping when the cost falls by less than the relative
/// tolerance or no step lowers it.
void levenberg_marquardt(const Dataset& d, const Eigen::VectorXd& w, const Layout& layout, const PemOptions& options,
                         const CancelToken* cancel, Iterate* it, PemResult* res) {
  const Eigen::MatrixXd& H = it->H;
  StateSpace trial = it->model;
  Eigen::VectorXd trial_x0 = it->x0;
  for (int iter = 0; iter < options.max_iterations; ++iter) {
    check_cancel(cancel);
    const Eigen::VectorXd diag = H.diagonal().cwiseMax(1e-12 * std::max(H.diagonal().maxCoeff(), 1e-300));
    bool accepted = false;
    double new_cost = it->cost;
    for (int attempt = 0; attempt < 8 && !accepted; ++attempt) {
      Eigen::MatrixXd M = H;
      M.diagonal() += it->lambda * diag;
      const Eigen::VectorXd step = M.ldlt().solve(-it->g);
      if (!step.allFinite()) {
        it->lambda *= 10;
        continue;
      }
      unpack(it->theta + step, layout, &trial, &trial_x0);
      new_cost = prediction_cost(trial, trial_x0, d, w, nullptr, cancel);
      if (new_cost < it->cost) {
        accepted = true;
        it->theta += step;
        it->lambda = std::max(it->lambda / 3.0, 1e-9);
      } else {
        it->lambda *= 4.0;
      }
    }
    res->iterations = iter + 1;
    if (!accepted) break;
    const double drop = (it->cost - new_cost) / it->cost;
    unpack(it->theta, layout, &it->model, &it->x0);
    if (drop < options.relative_tolerance || iter + 1 == options.max_iterations) {
      it->cost = new_cost;  // the last step: its cost, no Jacobian needed
      break;
    }
    it->cost = predictor_pass(it->model, it->x0, d, w, 0, &layout, &it->H, &it->g, cancel, options.threads, &it->jt,
                              &it->we);
    it->lin_model = it->model;
    it->lin_x0 = it->x0;
  }
}

/// Gauss–Newton steps on the whole record from the window's result: its
/// gradient from the adjoint pass, its curvature that of the window (JᵀJ over
/// the N window samples, scaled to the record's length; x̂(0) left out, the
/// record being predicted from x̂ = 0). The window's estimate has the window's
/// statistical error; these steps take it towards the whole record's. `c1`
/// and `grad` enter at the window result and leave at the last accepted
/// step; returns the steps taken.
int whole_record_steps(const WholeRecord& whole, Eigen::Index window, Eigen::Index samples, const Layout& layout,
                       const PemOptions& options, const CancelToken* cancel, Iterate* it, double* c1,
                       Eigen::VectorXd* grad) {
  const bool two = options.threads != 1;
  const Eigen::Index P0 = layout.x0;
  Eigen::MatrixXd Hr = it->H.topLeftCorner(P0, P0) * (static_cast<double>(samples) / static_cast<double>(window));
  const Eigen::VectorXd diag = Hr.diagonal().cwiseMax(1e-12 * std::max(Hr.diagonal().maxCoeff(), 1e-300));
  StateSpace trial = it->model;
  Eigen::VectorXd trial_x0 = it->x0;
  int taken = 0;
  double mu = it->lambda;
  for (int step_i = 0; step_i < options.whole_record_steps; ++step_i) {
    const bool last = step_i + 1 == options.whole_record_steps;
    bool ok = false;
    for (int attempt = 0; attempt < 3 && !ok; ++attempt) {
      check_cancel(cancel);
      Eigen::MatrixXd M = Hr;
      M.diagonal() += mu * diag;
      Eigen::VectorXd t = pack(it->model, it->x0, layout);
      t.head(P0) += M.ldlt().solve(-*grad);
      if (!t.allFinite()) break;
      unpack(t, layout, &trial, &trial_x0);
      Eigen::VectorXd next_grad;
      const double c2 = last ? whole.cost(trial, trial_x0, two) : whole.gradient(trial, trial_x0, &next_grad, two);
      if (c2 < *c1) {
        ok = true;
        it->model = trial;
        it->x0 = trial_x0;
        *c1 = c2;
        *grad = next_grad;
        ++taken;
        mu = std::max(mu / 3.0, 1e-9);
      } else {
        mu *= 10.0;
      }
    }
    if (!ok) break;
  }
  return taken;
}

/// Fitted on the first N samples only: whether the result predicts the whole
/// record better than the start model too (x̂(0) = 0 for both; its transient
/// is negligible over a record this long), after the whole-record steps.
/// Appends the costs to `note`.
bool better_on_whole_record(const WholeRecord& whole, BackgroundValue* start_cost, const StateSpace& start_model,
                            const Eigen::VectorXd& start_x0,
                            Eigen::Index window, Eigen::Index samples, const Layout& layout,
                            const PemOptions& options, const CancelToken* cancel, Iterate* it,
                            std::ostringstream* note) {
  const bool two = options.threads != 1;
  Eigen::VectorXd grad;
  double c1 = options.whole_record_steps > 0 ? whole.gradient(it->model, it->x0, &grad, two)
                                              : whole.cost(it->model, it->x0, two);
  const double c0 = start_cost->get([&] { return whole.cost(start_model, start_x0, false); });
  *note << "; on all " << samples << " samples " << c0 << " -> " << c1;
  // The steps start from the window result even when it predicts the
  // record worse than the start model: they may still bring it below.
  if (std::isfinite(c1) && grad.size() == layout.x0 && grad.allFinite()) {
    const int taken = whole_record_steps(whole, window, samples, layout, options, cancel, it, &c1, &grad);
    *note << ", " << c1 << " after " << taken << " Gauss-Newton step" << (taken == 1 ? "" : "s") << " on all samples";
  }
  return c1 < c0;
}

}  // namespace

PemResult refine_prediction_error(const Dataset& data, StateSpace* model, const PemOptions& options,
                                  const CancelToken* cancel, const DetrendInfo* operating_point,
                                  bool estimate_feedthrough) {
  PemResult res;
  if (!check_options(options, &res)) return res;
  model->check_consistent();
  LOOPID_THROW_UNLESS(model->has_kalman_gain(), "the prediction-error refinement needs a Kalman gain K");
  LOOPID_THROW_UNLESS(data.num_inputs() == model->num_inputs() && data.num_outputs() == model->num_outputs(),
                      "the data have " + std::to_string(data.num_inputs()) + " inputs and " +
                          std::to_string(data.num_outputs()) + " outputs, the model " +
                          std::to_string(model->num_inputs()) + " and " + std::to_string(model->num_outputs()));
  const Eigen::Index N = std::min(data.samples(), options.max_samples);
  const Dataset d = head(data, N, operating_point);
  res.samples = N;
  Iterate it;
  it.model = *model;
  std::string start;
  if (stable_start(&it.model, &start, &res) != Status::kSuccess) return res;
  const Layout layout(model->order(), model->num_inputs(), model->num_outputs(), estimate_feedthrough);
  if (layout.total > options.max_parameters) {
    std::ostringstream s;
    s << "not refined: " << layout.total << " parameters exceed max_parameters = " << options.max_parameters
      << " (an iteration costs O(samples x order x parameters))";
    fail(&res, Status::kNotRun, s.str());
    return res;
  }
  if (N < 4 * layout.total) {
    fail(&res, Status::kNotEnoughData, "too few samples for the prediction-error refinement");
    return res;
  }
  it.x0 = Eigen::VectorXd::Zero(it.model.order());
  const Eigen::VectorXd w = output_weights(it.model, d, N, cancel);
  const StateSpace start_model = it.model;
  it.theta = pack(it.model, it.x0, layout);
  it.cost = predictor_pass(it.model, it.x0, d, w, 0, &layout, &it.H, &it.g, cancel, options.threads, &it.jt, &it.we);
  it.lin_model = it.model;
  it.lin_x0 = it.x0;
  res.cost_before = it.cost;
  if (!std::isfinite(it.cost)) {
    fail(&res, Status::kUnstable, "the initial one-step prediction error is not finite");
    return res;
  }
  // On a longer record the result is judged by the cost over the whole
  // record; the start model's is computed beside the iterations when allowed.
  const bool judge_whole = data.samples() > N;
  const WholeRecord whole(data, w, operating_point, layout, cancel);
  BackgroundValue start_cost;
  // The start model's x̂(0) on the window, so both are judged from their own.
  const Eigen::VectorXd start_x0 =
      judge_whole ? estimate_initial_state_predictor(start_model, d.u, d.y, cancel) : Eigen::VectorXd();
  if (judge_whole && options.threads != 1)
    start_cost.start([&] { return whole.cost(start_model, start_x0, false); });
  levenberg_marquardt(d, w, layout, options, cancel, &it, &res);
  res.cost_after = it.cost;
  res.status = Status::kSuccess;
  bool better = it.cost < res.cost_before;
  std::ostringstream full;
  if (better && judge_whole)
    better = better_on_whole_record(whole, &start_cost, start_model, start_x0, N, data.samples(), layout, options, cancel, &it,
                                    &full);
  if (better) {
    it.model.F = model->F;
    *model = it.model;
    res.applied = true;
    if (options.keep_linearisation) {
      auto lin = std::make_shared<PemLinearisation>();
      lin->model = std::move(it.lin_model);
      lin->x0 = std::move(it.lin_x0);
      lin->weights = w;
      lin->weighted_errors = std::move(it.we);
      lin->H = std::move(it.H);
      lin->jt = std::move(it.jt);
      lin->samples = N;
      lin->with_feedthrough = estimate_feedthrough;
      res.linearisation = std::move(lin);
    }
  }
  std::ostringstream s;
  s << "one-step prediction cost " << res.cost_before << " -> " << res.cost_after << " (weighted, " << N
    << " samples, x0 estimated, " << res.iterations << " Levenberg-Marquardt iterations " << start << ")";
  s << full.str();
  if (!res.applied) s << "; kept the initial model";
  res.message = s.str();
  return res;
}

}  // namespace loopid
