// estimate_uncertainty of core/okid/pipeline.hpp: the covariance of the
// identified model propagated to what the result reports, and the order
// bootstrap (core/okid/uncertainty.hpp).

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <sstream>

#include "core/model/simulate.hpp"
#include "core/okid/pem_passes.hpp"
#include "core/okid/pipeline.hpp"

namespace loopid {

namespace {

Eigen::VectorXd flat(const std::vector<Eigen::MatrixXd>& seq) {
  Eigen::Index size = 0;
  for (const auto& M : seq) size += M.size();
  Eigen::VectorXd v(size);
  Eigen::Index at = 0;
  for (const auto& M : seq) {
    v.segment(at, M.size()) = M.reshaped();
    at += M.size();
  }
  return v;
}

/// Standard deviations of a sequence of matrices from the covariance of its flattening.
std::vector<Eigen::MatrixXd> stds_like(const std::vector<Eigen::MatrixXd>& seq, const Eigen::MatrixXd& cov) {
  std::vector<Eigen::MatrixXd> out;
  Eigen::Index at = 0;
  for (const auto& M : seq) {
    Eigen::MatrixXd s(M.rows(), M.cols());
    for (Eigen::Index k = 0; k < M.size(); ++k, ++at) s.reshaped()(k) = std::sqrt(std::max(0.0, cov(at, at)));
    out.push_back(std::move(s));
  }
  return out;
}

/// The model's Markov parameters D, CB, CAB, … (count + 1 of them).
std::vector<Eigen::MatrixXd> model_markov(const StateSpace& s, int count) {
  std::vector<Eigen::MatrixXd> out{s.D};
  Eigen::MatrixXd AkB = s.B;
  for (int k = 1; k <= count; ++k) {
    out.push_back(s.C * AkB);
    AkB = s.A * AkB;
  }
  return out;
}

/// The validation band: the identified model's simulation on the first
/// samples of the validation data, ± 1.96 std from forward differences along
/// each direction (x0 refitted for each, as validation fits it).
void validation_band(const IdentifyResult& res, const Dataset& validation, const Controller* controller,
                     const IdentifyOptions& options, const CancelToken* cancel, ModelUncertainty* u) {
  const ValidationResult& v = res.validation;
  if (v.status != Status::kSuccess || v.simulated_y.cols() == 0 || !v.simulated_y.allFinite()) return;
  const Dataset val = remove_means(validation, res.operating_point);
  const Eigen::Index N = std::min(val.samples(), options.uncertainty.band_samples);
  Dataset head = val;
  head.u = val.u.leftCols(N);
  head.y = val.y.leftCols(N);
  if (head.r.cols() > 0) head.r = val.r.leftCols(N);
  if (head.uf.cols() > 0) head.uf = val.uf.leftCols(N);
  const ParameterCovariance& cov = u->covariance;
  const double w = options.validation.closed_loop_input_weight;
  const SimulatedResponse base = simulate_as_validation(cov.model, head, controller, v.simulation, w, cancel);
  // Each direction simulated from the base's fitted initial state (a plain
  // simulation, no least squares per direction: the initial transient's own
  // uncertainty is left out of the band).
  Eigen::MatrixXd r;
  if (v.simulation == SimulationMode::kClosedLoop) r = head.has_reference() ? head.r : head.reference();
  auto simulated = [&](const StateSpace& s) -> Eigen::MatrixXd {
    if (v.simulation != SimulationMode::kClosedLoop) return simulate(s, head.u, base.x0, cancel);
    ClosedLoopSignals cl = simulate_closed_loop(s, *controller, r, base.x0, base.xc0, cancel);
    return cl.diverged ? Eigen::MatrixXd() : cl.y;
  };
  const Eigen::MatrixXd y0 = simulated(cov.model);
  if (y0.size() == 0 || !y0.allFinite()) return;
  Eigen::MatrixXd var = Eigen::MatrixXd::Zero(y0.rows(), N);
  constexpr double h = 1e-3;
  // The largest change per unit of parameter along a determined direction,
  // to judge the undetermined ones by (ParameterCovariance::undetermined_rows).
  Eigen::MatrixXd per_unit = Eigen::MatrixXd::Zero(y0.rows(), N);
  for (Eigen::Index j = 0; j < cov.directions(); ++j) {
    check_cancel(cancel, "validation band");
    const Eigen::MatrixXd y = simulated(cov.along(j, h));
    if (y.size() != y0.size() || !y.allFinite()) return;
    const Eigen::MatrixXd d = (y - y0) / h;
    var += d.cwiseAbs2();
    const double norm = cov.factor.col(j).norm();
    if (norm > 0) per_unit = per_unit.cwiseMax(d.cwiseAbs() / norm);
  }
  const double e = cov.undetermined_step();
  for (Eigen::Index k = 0; k < cov.undetermined.cols(); ++k) {
    check_cancel(cancel, "validation band");
    const Eigen::MatrixXd y = simulated(cov.moved(e * cov.undetermined.col(k)));
    if (y.size() != y0.size()) return;
    const Eigen::ArrayXXd moved = ((y - y0) / e).cwiseAbs().array();
    var = (moved <= 1e-3 * per_unit.array()).select(var, std::numeric_limits<double>::infinity());
  }
  const Eigen::MatrixXd half = 1.959963984540054 * var.cwiseSqrt();
  u->band_low = v.simulated_y.leftCols(N) - half;
  u->band_high = v.simulated_y.leftCols(N) + half;
}

void propagate_model(const IdentifyResult& res, const Dataset* validation, const Controller* controller,
                     const IdentifyOptions& options, const CancelToken* cancel, ModelUncertainty* u) {
  const ParameterCovariance& cov = u->covariance;
  const StateSpace& model = cov.model;
  u->modes = mode_uncertainty(cov, res.modes);
  check_cancel(cancel, "mode uncertainty");
  const Eigen::MatrixXd IA = Eigen::MatrixXd::Identity(model.order(), model.order()) - model.A;
  if (Eigen::FullPivLU<Eigen::MatrixXd>(IA).isInvertible()) {
    Eigen::VectorXd value;
    const Eigen::MatrixXd c = propagate(cov, [](const StateSpace& s) { return Eigen::VectorXd(s.dc_gain().reshaped()); },
                                        &value);
    u->has_dc_gain = true;
    u->dc_gain = value.reshaped(model.num_outputs(), model.num_inputs());
    u->dc_gain_std = c.diagonal().cwiseMax(0.0).cwiseSqrt().reshaped(model.num_outputs(), model.num_inputs());
  }
  const int count = std::max<int>(1, std::min<int>(100, static_cast<int>(res.markov.system.size()) - 1));
  // The step response as the result shows it without validation data: of a
  // stable model the running sum of its Markov parameters, so one sensitivity
  // serves both; of an unstable one the closed loop's, simulated.
  const int steps = 200;
  const bool stable = model.is_stable(1e-6), closed = !stable && controller != nullptr;
  const int terms = stable ? std::max(count, steps - 1) : count;
  const Eigen::Index qm = model.num_outputs() * model.num_inputs();
  const Eigen::MatrixXd J = sensitivity(cov, [terms](const StateSpace& s) { return flat(model_markov(s, terms)); });
  const Eigen::MatrixXd Jm = J.topRows((count + 1) * qm);
  u->markov_std = stds_like(model_markov(model, count), Jm * Jm.transpose());
  check_cancel(cancel, "Markov parameter uncertainty");
  u->frequency_response = frequency_response_band(cov, bode_grid(model.dt, options.uncertainty.frequency_points));
  check_cancel(cancel, "frequency response uncertainty");
  u->step_closed_loop = closed;
  if (stable) {
    for (Eigen::Index j = 0; j < model.num_inputs(); ++j) {
      Eigen::MatrixXd s(model.num_outputs(), steps);
      for (Eigen::Index i = 0; i < model.num_outputs(); ++i) {
        Eigen::RowVectorXd run = Eigen::RowVectorXd::Zero(J.cols());
        for (int k = 0; k < steps; ++k) {
          run += J.row(k * qm + j * model.num_outputs() + i);
          s(i, k) = run.norm();
        }
      }
      u->step_std.push_back(std::move(s));
    }
  } else if (closed) {
    auto step = [&](const StateSpace& s) { return closed_loop_step_response(s, *controller, steps); };
    u->step_std = stds_like(step(model), propagate(cov, [&](const StateSpace& s) { return flat(step(s)); }));
  }
  if (validation != nullptr && res.has_validation) validation_band(res, *validation, controller, options, cancel, u);
}

/// The singular values of H, largest first, from the eigenvalues of its Gram
/// matrix (a quarter of the SVD's time at the bootstrap's sizes). Their
/// absolute error is about sqrt(eps)·σ_1, so the SVD is taken instead when a
/// value the order rule compares (the first max_order + 1) lies below
/// 1e-5·σ_1 and above the rule's floor.
Eigen::VectorXd order_singular_values(const Eigen::MatrixXd& H, int max_order, double rank_tolerance) {
  const Eigen::MatrixXd G = H.rows() <= H.cols() ? Eigen::MatrixXd(H * H.transpose())
                                                  : Eigen::MatrixXd(H.transpose() * H);
  const Eigen::VectorXd ev = Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(G, Eigen::EigenvaluesOnly).eigenvalues();
  const Eigen::VectorXd sv = ev.reverse().cwiseMax(0.0).cwiseSqrt();
  const Eigen::Index last = std::min<Eigen::Index>(max_order, sv.size() - 1);
  if (sv.size() == 0 || rank_tolerance >= 1e-5 || sv(last) >= 1e-5 * sv(0)) return sv;
  return Eigen::BDCSVD<Eigen::MatrixXd>(H).singularValues();
}

/// The parametric bootstrap of the order choice (OrderUncertainty).
OrderUncertainty order_bootstrap(const IdentifyResult& res, const IdentifyOptions& options, int markov_count,
                                 const CancelToken* cancel) {
  OrderUncertainty o;
  o.chosen = res.era_system.order;
  o.method = "parametric bootstrap of the ARX coefficients";
  const ArxResult& arx = res.arx;
  if (options.era.order > 0) {
    o.reason = "the order was given";
    return o;
  }
  if (options.uncertainty.order_draws <= 0 || markov_count <= 0) {
    o.reason = "not run (order_draws = 0)";
    return o;
  }
  if (arx.coefficient_root.size() == 0 || arx.rank_limited) {
    o.reason = "the ARX regressor lost rank (noise-free data): the Markov parameters, and the order, are exact";
    return o;
  }
  const Eigen::Index len = arx.coefficient_root.rows();
  const int q = arx.num_outputs;
  Eigen::LLT<Eigen::MatrixXd> ce(arx.residual_covariance);
  if (ce.info() != Eigen::Success) {
    o.reason = "the ARX residual covariance is not positive definite";
    return o;
  }
  const Eigen::MatrixXd Ce = ce.matrixL();
  const EraOptions eo = candidate_era_options(options.era, arx);
  const int m = arx.num_inputs, alpha = res.era_system.block_rows, beta = res.era_system.block_columns;
  const double rho = res.era_system.discount > 0 ? res.era_system.discount : 1.0;
  if (alpha < 1 || beta < 1 || alpha + beta + 1 > markov_count) {
    o.reason = "the Hankel matrix of the order choice is not available";
    return o;
  }
  std::mt19937_64 rng(options.uncertainty.seed);
  std::normal_distribution<double> normal;
  const Eigen::Index lead = std::min<Eigen::Index>(res.era_system.hankel_singular_values.size(), 2 * o.chosen + 2);
  Eigen::VectorXd sum = Eigen::VectorXd::Zero(lead), sum2 = Eigen::VectorXd::Zero(lead);
  int valid = 0;
  for (int b = 0; b < options.uncertainty.order_draws; ++b) {
    check_cancel(cancel, "order bootstrap");
    Eigen::MatrixXd Z(len, q);
    for (Eigen::Index i = 0; i < Z.size(); ++i) Z.data()[i] = normal(rng);
    const ArxResult draw = perturbed_arx(arx, arx.coefficient_root * Z * Ce.transpose());
    const MarkovParameters mp = recover_markov(draw, markov_count);
    // The Hankel matrix of the same size and discount as the chosen one; its
    // singular values alone (no realisation) decide the order.
    Eigen::MatrixXd H0(q * alpha, m * beta);
    for (int i = 0; i < alpha; ++i)
      for (int l = 0; l < beta; ++l)
        H0.block(i * q, l * m, q, m) = mp.system[static_cast<size_t>(i + l + 1)] * std::pow(rho, -(i + l + 1));
    if (!H0.allFinite()) continue;
    const Eigen::VectorXd sv = order_singular_values(H0, eo.max_order, eo.rank_tolerance);
    const int order = select_order(sv, eo.max_order, eo.rank_tolerance, nullptr, nullptr);
    ++valid;
    ++o.counts[order];
    const Eigen::Index k = std::min<Eigen::Index>(lead, sv.size());
    sum.head(k) += sv.head(k);
    sum2.head(k) += sv.head(k).cwiseAbs2();
  }
  o.draws = valid;
  if (valid < 2) {
    o.reason = "the ERA failed on the bootstrap draws";
    return o;
  }
  o.frequency = static_cast<double>(o.counts[o.chosen]) / valid;
  const Eigen::VectorXd mean = sum / valid;
  o.hsv_std = ((sum2 / valid - mean.cwiseAbs2()).cwiseMax(0.0) * (valid / (valid - 1.0))).cwiseSqrt();
  o.status = Status::kSuccess;
  std::ostringstream s;
  s << valid << " draws of the ARX coefficients from their least-squares covariance; order " << o.chosen
    << " chosen in " << o.counts[o.chosen];
  o.reason = s.str();
  return o;
}

/// [C; CA; …; CA^k] (k + 1 blocks).
Eigen::MatrixXd observability(const StateSpace& s, int blocks) {
  const Eigen::Index n = s.order(), q = s.num_outputs();
  Eigen::MatrixXd O(q * blocks, n);
  Eigen::MatrixXd CAk = s.C;
  for (int k = 0; k < blocks; ++k) {
    O.middleRows(k * q, q) = CAk;
    CAk = CAk * s.A;
  }
  return O;
}

/// The covariance of the ERA model where the refinement did not run
/// (CovarianceForm::kBootstrap): the ARX coefficients drawn from their
/// least-squares covariance as in the order bootstrap, each draw's Markov
/// parameters realised at the chosen order with the same Hankel size and
/// discount rule (`realize`), the draw brought to the model's basis by
/// T = O_d⁺ O (observability matrices over n + 1 blocks), its deviation
/// restricted to the basis-free directions; the factor is the centred
/// deviations over √(draws − 1).
ParameterCovariance bootstrap_covariance(const IdentifyResult& res, const Dataset& identification,
                                         const IdentifyOptions& options, int markov_count,
                                         const CancelToken* cancel) {
  ParameterCovariance out;
  out.form = CovarianceForm::kBootstrap;
  out.model = res.model;
  out.with_feedthrough = options.estimate_feedthrough;
  const StateSpace& model = res.model;
  const Eigen::Index n = model.order(), q = model.num_outputs();
  const pem_detail::Layout l(n, model.num_inputs(), q, out.with_feedthrough);
  out.parameters = l.total;
  out.samples = out.window = identification.samples();
  out.x0 = Eigen::VectorXd::Zero(n);
  const ArxResult& arx = res.arx;
  const int draws = options.uncertainty.model_draws;
  auto fail_with = [&](Status st, const std::string& why) {
    out.status = st;
    out.message = why;
    return out;
  };
  if (draws < 2 || markov_count <= 0) return fail_with(Status::kNotRun, "not run (model_draws = 0)");
  if (!model.has_kalman_gain() || n < 1) return fail_with(Status::kInvalidInput, "the model has no Kalman gain");
  if (arx.coefficient_root.size() == 0 || arx.rank_limited)
    return fail_with(Status::kRankDeficient,
                     "the ARX regressor lost rank (noise-free data): the model is exact to the data's precision");
  Eigen::LLT<Eigen::MatrixXd> ce(arx.residual_covariance);
  if (ce.info() != Eigen::Success) return fail_with(Status::kRankDeficient, "the ARX residual covariance is singular");
  const Eigen::MatrixXd Ce = ce.matrixL();
  IdentifyOptions o = options;
  o.era.order = res.era_system.order;
  o.era.block_rows = res.era_system.block_rows;
  o.era.block_columns = res.era_system.block_columns;
  o.era.discount = options.era.discount;  // as the model's ERA chose it: per draw when automatic
  const Eigen::MatrixXd Z = basis_free_directions(model, out.x0, out.with_feedthrough);
  out.free_parameters = Z.cols();
  const Eigen::VectorXd theta0 = pem_detail::pack(model, out.x0, l);
  const Eigen::MatrixXd O0 = observability(model, static_cast<int>(n) + 1);
  std::mt19937_64 rng(options.uncertainty.seed + 1);
  std::normal_distribution<double> normal;
  Eigen::MatrixXd dev(Z.cols(), draws);
  int valid = 0;
  for (int b = 0; b < draws; ++b) {
    check_cancel(cancel, "model bootstrap");
    Eigen::MatrixXd E(arx.coefficient_root.rows(), q);
    for (Eigen::Index i = 0; i < E.size(); ++i) E.data()[i] = normal(rng);
    IdentifyResult d;
    d.method = res.method;
    d.arx = perturbed_arx(arx, arx.coefficient_root * E * Ce.transpose());
    d.markov = recover_markov(d.arx, markov_count);
    if (realize(o, model.dt, markov_count, &d) != Status::kSuccess || d.model.order() != n) continue;
    Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(observability(d.model, static_cast<int>(n) + 1));
    if (qr.rank() < n) continue;
    const Eigen::MatrixXd T = qr.solve(O0);
    Eigen::FullPivLU<Eigen::MatrixXd> lu(T);
    if (!lu.isInvertible()) continue;
    const Eigen::MatrixXd Ti = lu.inverse();
    StateSpace a = d.model;
    a.A = Ti * d.model.A * T;
    a.B = Ti * d.model.B;
    a.K = Ti * d.model.K;
    a.C = d.model.C * T;
    const Eigen::VectorXd delta = pem_detail::pack(a, out.x0, l) - theta0;
    if (!delta.allFinite()) continue;
    dev.col(valid++) = Z.transpose() * delta;
  }
  if (valid < 2) return fail_with(Status::kUnstable, "the ERA failed on the bootstrap draws");
  Eigen::MatrixXd D = dev.leftCols(valid);
  D.colwise() -= D.rowwise().mean();
  out.factor = Z * D / std::sqrt(static_cast<double>(valid - 1));
  std::ostringstream s;
  s << "bootstrap covariance of " << l.total << " parameters (" << Z.cols()
    << " free of the state basis) over " << valid << " of " << draws
    << " draws of the ARX coefficients from their least-squares covariance, each realised by the ERA at order " << n;
  out.message = s.str();
  out.status = Status::kSuccess;
  return out;
}

}  // namespace

void propagate_uncertainty(IdentifyResult* res, const Dataset* validation, const IdentifyOptions& options,
                           const Controller* prior_controller, const CancelToken* cancel) {
  propagate_model(*res, validation, validation_controller(*res, prior_controller), options, cancel, &res->uncertainty);
}

void estimate_uncertainty(IdentifyResult* res, const Dataset& identification, const Dataset* validation,
                          const IdentifyOptions& options, const Controller* prior_controller, int markov_count,
                          const CancelToken* cancel, PipelineClock* clock) {
  ModelUncertainty& u = res->uncertainty;
  if (!options.uncertainty.enabled) {
    u.reason = "not requested (uncertainty off)";
    return;
  }
  const auto t0 = PipelineClock::Clock::now();
  if (clock != nullptr) clock->start("uncertainty");
  const bool from_arx = res->arx.coefficient_root.size() > 0 || res->arx.rank_limited;
  if (!from_arx) {
    u.order.chosen = res->era_system.order;
    u.order.reason = "the order was not chosen from the Hankel singular values of an ARX model's Markov parameters (" +
                     std::string(to_string(res->method)) + ")";
  } else if (markov_count > 0) {
    u.order = order_bootstrap(*res, options, markov_count, cancel);
  }
  const bool refined = options.refine != Refinement::kOff && res->refinement.status == Status::kSuccess;
  if (!res->model.has_kalman_gain()) {
    u.reason = "the model has no Kalman gain";
  } else if (!refined && !(res->method == Method::kOkid || res->method == Method::kOcid)) {
    // The recursive (instrumental-variable) and frequency (FRF fit) estimates
    // are not the ERA model of the ARX coefficients, so that bootstrap does
    // not describe them; their covariance is the refined model's.
    u.reason = std::string("method ") + to_string(res->method) +
               " without the prediction-error refinement (" +
               (options.refine == Refinement::kOff ? std::string("refine off")
                                                   : "it did not run: " + res->refinement.message) +
               "): no covariance; with refine on it is that of the refined model";
  } else if (!refined) {
    // The ERA model's own: the bootstrap of the ARX least squares.
    u.covariance_of = "ERA innovations-form parameters (the refinement did not run)";
    u.covariance = bootstrap_covariance(*res, identification, options, markov_count, cancel);
    const std::string why = options.refine == Refinement::kOff
                                ? std::string("refine off")
                                : "the prediction-error refinement did not run (" + res->refinement.message + ")";
    if (u.covariance.status == Status::kSuccess) {
      u.covariance.model.F = res->model.F;
      propagate_model(*res, validation, validation_controller(*res, prior_controller), options, cancel, &u);
      u.status = Status::kSuccess;
      u.method = to_string(CovarianceForm::kBootstrap);
      u.reason = why + ": " + u.covariance.message;
    } else {
      u.status = u.covariance.status;
      u.reason = why + ": no bootstrap covariance (" + u.covariance.message + ")";
    }
  } else {
    const Eigen::Index window = std::min(identification.samples(), options.pem.max_samples);
    u.covariance = prediction_error_covariance(identification, res->model, window, options.uncertainty,
                                               options.estimate_feedthrough, &res->operating_point, cancel,
                                               res->refinement.linearisation.get());
    res->refinement.linearisation.reset();  // its Jacobian is large; not needed after this
    if (u.covariance.status == Status::kSuccess) {
      u.covariance.model.F = res->model.F;
      propagate_model(*res, validation, validation_controller(*res, prior_controller), options, cancel, &u);
      u.status = Status::kSuccess;
      u.method = to_string(options.uncertainty.form);
      u.reason = u.covariance.message;
      if (!res->refinement.applied)
        u.reason += "; the refinement kept the initial model, so the covariance is that of the prediction-error "
                    "estimate at it";
    } else {
      u.status = u.covariance.status;
      u.reason = u.covariance.message;
    }
  }
  if (clock != nullptr) clock->stop();
  u.ms = PipelineClock::ms_since(t0);
}

}  // namespace loopid
