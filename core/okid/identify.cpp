#include "core/okid/identify.hpp"

#include <chrono>
#include <cmath>
#include <limits>
#include <sstream>

#include "core/okid/pem.hpp"
#include "core/model/simulate.hpp"

namespace loopid {

const char* to_string(Method method) {
  switch (method) {
    case Method::kAuto: return "auto";
    case Method::kOkid: return "okid";
    case Method::kOcid: return "ocid";
    case Method::kRecursive: return "recursive";
    case Method::kFrequency: return "frequency";
  }
  return "unknown";
}

bool parse_method(const std::string& name, Method* method) {
  for (Method m : {Method::kAuto, Method::kOkid, Method::kOcid, Method::kRecursive, Method::kFrequency})
    if (name == to_string(m)) {
      *method = m;
      return true;
    }
  return false;
}

const char* to_string(Refinement r) {
  switch (r) {
    case Refinement::kAuto: return "auto";
    case Refinement::kOn: return "on";
    case Refinement::kOff: return "off";
  }
  return "unknown";
}

bool parse_refinement(const std::string& name, Refinement* r) {
  for (Refinement x : {Refinement::kAuto, Refinement::kOn, Refinement::kOff})
    if (name == to_string(x)) {
      *r = x;
      return true;
    }
  return false;
}

bool IdentifyOptions::is_valid(std::string* why) const {
  std::string a, e;
  const bool ok_a = arx.is_valid(&a), ok_e = era.is_valid(&e);
  std::ostringstream s;
  s << a << e;
  if (controller_horizon < 0) s << "controller_horizon must be >= 0; ";
  if (validation.max_lag < 1) s << "validation.max_lag must be >= 1; ";
  std::string pw;
  if (!pem.is_valid(&pw)) s << "pem: " << pw;
  if (why) *why = s.str();
  return ok_a && ok_e && s.str().empty();
}

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// F = −[W_1 … W_L] [B, AB, …, A^{L−1}B]^+ (least squares); returns the relative residual.
double controller_gain_from_markov(const MarkovParameters& mp, const Eigen::MatrixXd& A, const Eigen::MatrixXd& B,
                                   int L, Eigen::MatrixXd* F) {
  const Eigen::Index n = A.rows(), m = B.cols();
  Eigen::MatrixXd ctrb(n, m * L), W(m, m * L);
  Eigen::MatrixXd AkB = B;
  for (int k = 1; k <= L; ++k) {
    ctrb.middleCols((k - 1) * m, m) = AkB;
    W.middleCols((k - 1) * m, m) = mp.controller[k];
    AkB = A * AkB;
  }
  // Solve ctrbᵀ Fᵀ = −Wᵀ.
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(ctrb.transpose());
  *F = qr.solve(Eigen::MatrixXd(-W.transpose())).transpose();
  const double wn = W.norm();
  return wn > 0 ? (W + (*F) * ctrb).norm() / wn : 0.0;
}

}  // namespace

IdentifyResult identify(const Dataset& identification, const Dataset* validation, const IdentifyOptions& options,
                        const StateSpace* prior, const Controller* prior_controller, const CancelToken* cancel) {
  const auto t_start = Clock::now();
  IdentifyResult res;
  std::string why;
  if (!options.is_valid(&why)) {
    res.status = Status::kInvalidInput;
    res.message = why;
    return res;
  }
  if (options.method == Method::kRecursive || options.method == Method::kFrequency) {
    res.status = Status::kInvalidInput;
    res.message = std::string("identify() runs the OKID/OCID chain; method ") + to_string(options.method) +
                  " has its own entry point (core/methods/recursive.hpp, core/methods/frequency.hpp)";
    return res;
  }
  try {
    identification.check_consistent();
    const bool closed_loop_signals = identification.has_reference() || identification.has_feedback();
    Method method = options.method;
    if (method == Method::kAuto) {
      method = closed_loop_signals ? Method::kOcid : Method::kOkid;
      res.method_reason = closed_loop_signals
                              ? "auto: a reference or feedback signal is present, so the controller is identified too (OCID)"
                              : "auto: no reference or feedback signal, so OKID";
    } else {
      res.method_reason = "given";
    }
    if (method == Method::kOcid && !closed_loop_signals) {
      res.status = Status::kInvalidInput;
      res.message = "method ocid needs a reference r (with u) or a measured feedback signal u_f";
      return res;
    }
    res.method = method;
    if (prior) {
      prior->check_consistent();
      LOOPID_THROW_UNLESS(prior->num_inputs() == identification.num_inputs() &&
                              prior->num_outputs() == identification.num_outputs(),
                          "prior model has " + std::to_string(prior->num_inputs()) + " inputs and " +
                              std::to_string(prior->num_outputs()) + " outputs, the data " +
                              std::to_string(identification.num_inputs()) + " and " +
                              std::to_string(identification.num_outputs()));
      LOOPID_THROW_UNLESS(std::abs(prior->dt - identification.dt) <= 1e-6 * identification.dt,
                          "prior model dt = " + std::to_string(prior->dt) + " differs from the data dt = " +
                              std::to_string(identification.dt));
    }

    // 1. Detrend: the channel means, which the ARX removes as it reads the
    // record (no detrended copy).
    auto t = Clock::now();
    const Dataset& id = identification;
    if (options.detrend) {
      res.detrend = channel_means(id);
    } else {
      res.detrend.u_mean = Eigen::VectorXd::Zero(id.num_inputs());
      res.detrend.y_mean = Eigen::VectorXd::Zero(id.num_outputs());
      res.detrend.r_mean = Eigen::VectorXd::Zero(id.r.rows());
      res.detrend.uf_mean = Eigen::VectorXd::Zero(id.uf.rows());
    }
    res.timings_ms["detrend"] = ms_since(t);

    ArxOptions ao = options.arx;
    ao.feedback_regression = method == Method::kOcid;
    ao.estimate_feedthrough = options.estimate_feedthrough && options.arx.estimate_feedthrough;
    const int m = id.num_inputs(), q = id.num_outputs();
    int p = 0, count = 0;
    StateSpace& model = res.model;
    std::string p_refinement;
    for (int pass = 0;; ++pass) {
      // 2. Observer (/controller) ARX.
      t = Clock::now();
      res.arx = fit_arx(id, ao, cancel, &res.detrend);
      res.timings_ms["arx"] = ms_since(t);
      if (res.arx.status != Status::kSuccess) {
        res.status = res.arx.status;
        res.message = res.arx.message;
        return res;
      }
      check_cancel(cancel);

      // Operating point (equilibrium of the affine ARX) in physical units.
      {
        const int mm = id.num_inputs(), qq = id.num_outputs();
        Eigen::MatrixXd sum_beta = Eigen::MatrixXd::Zero(qq, qq);
        for (const auto& b : res.arx.beta) sum_beta += b;
        Eigen::VectorXd yc = Eigen::VectorXd::Zero(qq);
        Eigen::FullPivLU<Eigen::MatrixXd> lu(Eigen::MatrixXd::Identity(qq, qq) - sum_beta);
        if (lu.isInvertible() && res.arx.offset.size() == qq) yc = lu.solve(res.arx.offset);
        if (!yc.allFinite()) yc.setZero();
        res.operating_point = res.detrend;
        res.operating_point.y_mean = res.detrend.y_mean + yc;
        if (res.arx.has_feedback && res.arx.feedback_offset.size() == mm) {
          Eigen::MatrixXd sum_c = Eigen::MatrixXd::Zero(mm, qq);
          for (const auto& c : res.arx.c) sum_c += c;
          const Eigen::VectorXd uf0 = sum_c * yc + res.arx.feedback_offset;
          if (res.operating_point.r_mean.size() == mm) res.operating_point.r_mean = res.detrend.r_mean - uf0;
          if (res.operating_point.uf_mean.size() == mm) res.operating_point.uf_mean = res.detrend.uf_mean + uf0;
        }
      }

      // 3. Markov parameters.
      t = Clock::now();
      p = res.arx.markov_order;
      // Markov parameters up to k = p are estimated; beyond p the recursion only
      // extrapolates the ARX (and grows with an unstable plant), so the Hankel
      // matrix uses k ≤ p unless the candidate orders need more blocks
      // (α q > n_max, β (m+q) > n_max), as with a minimal p on noise-free data.
      const int q_out = identification.num_outputs(), w_in = identification.num_inputs() + q_out;
      const int n_cap = std::min(options.era.order > 0 ? options.era.order : options.era.max_order, p * q_out);
      const int blocks_needed = std::max((n_cap + q_out) / q_out, (n_cap + w_in) / w_in);
      count = std::max({2 * p + 1, 2 * blocks_needed + 1, 2 * options.era.max_order + 4});
      res.markov = recover_markov(res.arx, count);
      res.timings_ms["markov"] = ms_since(t);

      // 4. ERA on [Y_k Z_k].
      t = Clock::now();
      std::vector<Eigen::MatrixXd> stacked(count + 1);
      for (int k = 0; k <= count; ++k) {
        stacked[k].resize(q, m + q);
        stacked[k] << res.markov.system[k], res.markov.kalman[k];
      }
      EraOptions eo = options.era;
      // The ARX-implied Markov sequence has McMillan degree ≤ p·q: its last
      // Hankel gap is structural, not the plant's, unless p was limited by the
      // regressor's rank (noise-free data, minimal deadbeat observer).
      // Keep the candidates to at most half of it, so the plant order sits well
      // inside the ARX-implied one.
      if (!res.arx.rank_limited) eo.max_order = std::max(1, std::min(eo.max_order, (p * q) / 2));
      // Order from the Hankel singular values of the system Markov parameters
      // alone (the deterministic part: the Kalman part's HSV carry the noise
      // model and blur the gap); realisation of that order from [Y Z].
      std::vector<Eigen::MatrixXd> system_blocks(res.markov.system.begin(), res.markov.system.end());
      res.era_system = era(system_blocks, eo);
      if (res.era_system.status != Status::kSuccess) {
        res.status = res.era_system.status;
        res.message = res.era_system.message;
        return res;
      }
      EraOptions es = eo;
      es.order = res.era_system.order;
      res.era = era(stacked, es);
      if (res.era.status != Status::kSuccess) {
        res.status = res.era.status;
        res.message = res.era.message;
        return res;
      }
      res.era.order_rule = options.era.order > 0
                               ? std::string("given")
                               : "Hankel singular values of the system Markov parameters: " + res.era_system.order_rule;
      res.era.candidates = res.era_system.candidates;
      res.timings_ms["era"] = ms_since(t);
      check_cancel(cancel);
      model.dt = id.dt;
      model.A = res.era.A;
      model.B = res.era.Bw.leftCols(m);
      model.K = res.era.Bw.rightCols(q);
      model.C = res.era.C;
      model.D = res.arx.D;
      // MATH.md: p must make the Kalman predictor's transient Ā^p negligible.
      // A prediction-error criterion does not see that truncation when the
      // predictor is slow (little process noise, lightly damped or unstable
      // plants), so with an automatic p the predictor A − KC of the model just
      // found sets a floor p ≥ log(1e-2)/log ρ(A − KC), and the chain runs
      // again (at most twice).
      if (options.arx.markov_order > 0 || res.arx.rank_limited || pass >= 2) break;
      const double rho = (model.A - model.K * model.C).eigenvalues().cwiseAbs().maxCoeff();
      const double spp = ao.samples_per_parameter;
      const int p_data = static_cast<int>(std::floor((static_cast<double>(id.samples()) - spp * (m + 1)) /
                                                     (1.0 + spp * (m + q))));
      if (!(rho < 1.0) || rho <= 0.0) break;
      const int p_needed = std::min(p_data, static_cast<int>(std::ceil(std::log(1e-2) / std::log(rho))));
      if (p_needed <= p) break;
      std::ostringstream why;
      why << "; raised from p = " << p << " because the predictor radius rho(A - KC) = " << rho
          << " needs p >= " << p_needed << " for rho^p <= 1e-2";
      if (p_needed == p_data) why << " (capped by the data length)";
      p_refinement += why.str();
      ao.min_markov_order = p_needed;
      ao.max_markov_order = std::max(ao.max_markov_order, p_needed);
    }
    res.arx.markov_order_rule += p_refinement;
    const int n = model.order();

    // 4b. Open-loop data (OKID): refit B and D (and x0) to the simulation error
    // with A and C fixed. The output is linear in them, the fit is consistent
    // when u is independent of the noise (no feedback), and it puts the model's
    // free-run error, not only its Markov parameters, at the least-squares
    // optimum. Under feedback this would be biased, so OCID keeps the ERA B, D.
    // The refit as a function of the model (it also follows the refinement below).
    auto refit_input_matrices = [&](StateSpace* fit) {
      const Dataset idop = remove_means(identification, res.operating_point);
      const Eigen::Index N = idop.samples();
      const int nx = fit->order();
      std::vector<Eigen::MatrixXd> cols;
      StateSpace unit = *fit;
      unit.D.setZero();
      for (int j = 0; j < m; ++j) {
        for (int i = 0; i < nx; ++i) {
          unit.B.setZero();
          unit.B(i, j) = 1.0;
          cols.push_back(simulate(unit, idop.u));
        }
      }
      if (options.estimate_feedthrough) {
        for (int j = 0; j < m; ++j)
          for (int i = 0; i < q; ++i) {
            Eigen::MatrixXd c = Eigen::MatrixXd::Zero(q, N);
            c.row(i) = idop.u.row(j);
            cols.push_back(c);
          }
      }
      // Free response from x0.
      for (auto& c : free_responses(fit->A, fit->C, N)) cols.push_back(std::move(c));
      Eigen::MatrixXd Phi(q * N, static_cast<Eigen::Index>(cols.size()));
      for (size_t c = 0; c < cols.size(); ++c) Phi.col(static_cast<Eigen::Index>(c)) = cols[c].reshaped();
      Eigen::VectorXd target = idop.y.reshaped();
      // Each output's error relative to its own size (the criterion the
      // choice below uses, and the one a fit percentage per output scores).
      Eigen::VectorXd rel = Eigen::VectorXd::Ones(q);
      for (int i = 0; i < q; ++i) {
        const double norm = idop.y.row(i).norm();
        if (norm > 0 && std::isfinite(norm)) rel(i) = 1.0 / norm;
      }
      for (Eigen::Index k = 0; k < N; ++k) {
        Phi.middleRows(k * q, q) = rel.asDiagonal() * Phi.middleRows(k * q, q);
        target.segment(k * q, q) = rel.asDiagonal() * target.segment(k * q, q);
      }
      // A slightly unstable ERA pole (a lightly damped mode estimated at
      // |z| > 1) is still fine for a least-squares fit over this record as long
      // as the free response stays bounded.
      const double radius = fit->poles().cwiseAbs().maxCoeff();
      const bool bounded = std::log(std::max(radius, 1e-300)) * static_cast<double>(N) < std::log(1e6);
      if (!Phi.allFinite() || !bounded) return false;
      Eigen::VectorXd sc = Phi.colwise().norm().transpose();
      for (Eigen::Index i = 0; i < sc.size(); ++i)
        if (!(sc(i) > 0)) sc(i) = 1.0;
      Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(Phi * sc.cwiseInverse().asDiagonal());
      qr.setThreshold(1e-10);
      const Eigen::VectorXd theta = sc.cwiseInverse().asDiagonal() * qr.solve(target);
      if (!theta.allFinite()) return false;
      Eigen::Index at = 0;
      for (int j = 0; j < m; ++j)
        for (int i = 0; i < nx; ++i) fit->B(i, j) = theta(at++);
      if (options.estimate_feedthrough)
        for (int j = 0; j < m; ++j)
          for (int i = 0; i < q; ++i) fit->D(i, j) = theta(at++);
      return true;
    };
    const bool refit = method == Method::kOkid && options.refit_input_matrices;
    if (refit) res.input_matrices_refit = refit_input_matrices(&model);

    // 4b. Prediction-error refinement of (A, B, C, D, K) from the ERA model.
    if (options.refine != Refinement::kOff) {
      t = Clock::now();
      PemOptions po = options.pem;
      po.estimate_feedthrough = po.estimate_feedthrough && ao.estimate_feedthrough;
      const StateSpace era_model = model;
      res.refinement = refine_prediction_error(identification, &model, po, cancel, &res.operating_point);
      // B and D of the refined model refitted to the simulation error as well.
      if (res.refinement.applied && refit && refit_input_matrices(&model))
        res.refinement.message += "; B, D then refitted to the simulation error";
      if (res.refinement.applied && method == Method::kOkid && options.refine == Refinement::kAuto) {
        // Open-loop data: the simulation error is a consistent criterion too,
        // and the one the B, D refit above minimised; keep the refined model
        // only when it also simulates the identification data better (mean
        // over outputs of the squared relative error, x0 estimated).
        const Dataset idop = remove_means(identification, res.operating_point);
        ValidationOptions vo = options.validation;
        vo.simulation = SimulationMode::kOpenLoop;
        auto simulation_cost = [&](const StateSpace& s) {
          const ValidationResult v = validate(s, idop, nullptr, vo);
          if (v.status != Status::kSuccess || v.fit_percent.size() == 0) return std::numeric_limits<double>::infinity();
          const double c = (1.0 - v.fit_percent.array() / 100.0).square().mean();
          return std::isfinite(c) ? c : std::numeric_limits<double>::infinity();
        };
        const double c0 = simulation_cost(era_model), c1 = simulation_cost(model);
        std::ostringstream s;
        s << "; simulation error on the identification data " << c0 << " -> " << c1;
        if (!(c1 < c0)) {
          model = era_model;
          res.refinement.applied = false;
          s << ": kept the initial model (open-loop data, auto)";
        }
        res.refinement.message += s.str();
      }
      res.timings_ms["refine"] = ms_since(t);
    }

    // 5. Controller gain from the controller Markov parameters.
    if (method == Method::kOcid) {
      int L = options.controller_horizon > 0 ? options.controller_horizon : std::min(p, 2 * n + 10);
      L = std::max(L, (n + m - 1) / m);
      L = std::min(L, count);
      res.controller_fit_residual = controller_gain_from_markov(res.markov, model.A, model.B, L, &model.F);
      std::ostringstream s;
      s << "least squares F = -[W_1 .. W_" << L << "] [B, AB, .., A^" << L - 1
        << " B]^+ from the controller Markov parameters (relative residual " << res.controller_fit_residual
        << "); the joint realisation of [[Y Z],[W X]] was not used because it holds only when the rig's "
           "estimator is the Kalman filter";
      res.controller_route = s.str();
      res.identified_controller = arx_controller(res.arx.d, res.arx.c);
    }
    res.modes = modes(model);

    // 6. Validation of the identified model and of the prior, the same way.
    t = Clock::now();
    const Controller* loop_controller = nullptr;
    if (prior_controller != nullptr && !prior_controller->empty()) loop_controller = prior_controller;
    else if (!res.identified_controller.empty()) loop_controller = &res.identified_controller;
    res.has_prior = prior != nullptr;
    if (validation != nullptr) {
      validation->check_consistent();
      LOOPID_THROW_UNLESS(validation->num_inputs() == m && validation->num_outputs() == q,
                          "validation data has " + std::to_string(validation->num_inputs()) + " inputs and " +
                              std::to_string(validation->num_outputs()) + " outputs, the identification data " +
                              std::to_string(m) + " and " + std::to_string(q));
      const Dataset val = remove_means(*validation, res.operating_point);
      res.has_validation = true;
      res.validation = validate(model, val, loop_controller, options.validation);
      check_cancel(cancel);
      if (prior) {
        ValidationOptions vo = options.validation;
        // The prior is simulated the same way as the identified model.
        if (vo.simulation == SimulationMode::kAuto) vo.simulation = res.validation.simulation;
        if (vo.simulation == SimulationMode::kClosedLoop && loop_controller == nullptr) vo.simulation = SimulationMode::kOpenLoop;
        res.prior_validation = validate(*prior, val, loop_controller, vo);
      }
    } else {
      const int steps = 200;
      const bool closed = !model.is_stable(1e-6) && loop_controller != nullptr;
      res.step_closed_loop = closed;
      res.step_identified = closed ? closed_loop_step_response(model, *loop_controller, steps) : step_response(model, steps);
      if (prior) res.step_prior = closed ? closed_loop_step_response(*prior, *loop_controller, steps) : step_response(*prior, steps);
    }
    res.timings_ms["validation"] = ms_since(t);
    res.status = Status::kSuccess;
  } catch (const Cancelled&) {
    res.status = Status::kCancelled;
    res.message = "cancelled";
  }
  res.timings_ms["total"] = ms_since(t_start);
  return res;
}

}  // namespace loopid
