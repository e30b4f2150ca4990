// refine_in_time_domain of core/okid/pipeline.hpp: the B, D refit to the
// simulation error and the prediction-error refinement (core/okid/pem.hpp)
// that OKID/OCID and the frequency method on time data end with.
#include <cmath>
#include <limits>
#include <sstream>
#include <vector>

#include "core/model/pivoted_qr.hpp"
#include "core/model/simulate.hpp"
#include "core/okid/pipeline.hpp"

namespace loopid {

namespace {

/// Open-loop data (OKID): refits B and D (and x0) of `fit` to the simulation
/// error on the identification data with A and C fixed. The output is linear
/// in them, the fit is consistent when u is independent of the noise (no
/// feedback), and it puts the model's free-run error, not only its Markov
/// parameters, at the least-squares optimum. Under feedback this would be
/// biased, so OCID keeps the ERA B, D. Without `estimate_feedthrough` D is
/// left as it is. Returns false (leaving `fit` alone) when the least squares
/// is not finite or the free response unbounded over the record.
bool refit_input_matrices(const Dataset& identification, const DetrendInfo& operating_point,
                          bool estimate_feedthrough, StateSpace* fit, const CancelToken* cancel) {
  const Dataset idop = remove_means(identification, operating_point);
  const Eigen::Index N = idop.samples();
  const int nx = fit->order(), m = fit->num_inputs(), q = fit->num_outputs();
  std::vector<Eigen::MatrixXd> cols;
  StateSpace unit = *fit;
  unit.D.setZero();
  for (int j = 0; j < m; ++j) {
    for (int i = 0; i < nx; ++i) {
      unit.B.setZero();
      unit.B(i, j) = 1.0;
      cols.push_back(simulate(unit, idop.u, Eigen::VectorXd(), cancel));
    }
  }
  if (estimate_feedthrough) {
    for (int j = 0; j < m; ++j)
      for (int i = 0; i < q; ++i) {
        Eigen::MatrixXd c = Eigen::MatrixXd::Zero(q, N);
        c.row(i) = idop.u.row(j);
        cols.push_back(c);
      }
  }
  // Free response from x0.
  for (auto& c : free_responses(fit->A, fit->C, N, cancel)) cols.push_back(std::move(c));
  Eigen::MatrixXd Phi(q * N, static_cast<Eigen::Index>(cols.size()));
  for (size_t c = 0; c < cols.size(); ++c) Phi.col(static_cast<Eigen::Index>(c)) = cols[c].reshaped();
  Eigen::VectorXd target = idop.y.reshaped();
  // Each output's error relative to its own size (the criterion the
  // refined/ERA choice uses, and the one a fit percentage per output scores).
  Eigen::VectorXd rel = Eigen::VectorXd::Ones(q);
  for (int i = 0; i < q; ++i) {
    const double norm = idop.y.row(i).norm();
    if (norm > 0 && std::isfinite(norm)) rel(i) = 1.0 / norm;
  }
  CancelPoller poller(cancel, "B, D refit");
  CancelStride stride(poller, static_cast<double>(q * (Phi.cols() + 1)));
  for (Eigen::Index k = 0; k < N; ++k) {
    stride.at(k);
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
  CancellableQR qr(Phi * sc.cwiseInverse().asDiagonal(), cancel);
  qr.setThreshold(1e-10);
  const Eigen::VectorXd theta = sc.cwiseInverse().asDiagonal() * qr.solve(target);
  if (!theta.allFinite()) return false;
  Eigen::Index at = 0;
  for (int j = 0; j < m; ++j)
    for (int i = 0; i < nx; ++i) fit->B(i, j) = theta(at++);
  if (estimate_feedthrough)
    for (int j = 0; j < m; ++j)
      for (int i = 0; i < q; ++i) fit->D(i, j) = theta(at++);
  return true;
}

/// Mean over outputs of the squared relative free-run error of `s` on
/// `idop` (x0 estimated); +inf when the validation fails.
double simulation_cost(const StateSpace& s, const Dataset& idop, const ValidationOptions& vo,
                       const CancelToken* cancel) {
  const ValidationResult v = validate(s, idop, nullptr, vo, cancel);
  if (v.status != Status::kSuccess || v.fit_percent.size() == 0) return std::numeric_limits<double>::infinity();
  const double c = (1.0 - v.fit_percent.array() / 100.0).square().mean();
  return std::isfinite(c) ? c : std::numeric_limits<double>::infinity();
}

/// Prediction-error refinement of (A, B, C, D, K) from the ERA model (B, D
/// refitted to the simulation error after it when `refit`). For OKID with
/// refine auto the refined model is kept only when it also simulates the
/// identification data better.
void refinement_stage(const Dataset& identification, const IdentifyOptions& options, bool open_loop, bool refit,
                      const CancelToken* cancel, IdentifyResult* res) {
  StateSpace& model = res->model;
  const StateSpace era_model = model;
  PemOptions po = options.pem;
  po.keep_linearisation = po.keep_linearisation || options.uncertainty.enabled;
  res->refinement = refine_prediction_error(identification, &model, po, cancel, &res->operating_point,
                                            options.estimate_feedthrough);
  // B and D of the refined model refitted to the simulation error as well
  // (the linearisation is then not the model's).
  if (res->refinement.applied && refit &&
      refit_input_matrices(identification, res->operating_point, options.estimate_feedthrough, &model, cancel)) {
    res->refinement.message += "; B, D then refitted to the simulation error";
    res->refinement.linearisation.reset();
  }
  if (!(res->refinement.applied && open_loop && options.refine == Refinement::kAuto)) return;
  // Open-loop data: the simulation error is a consistent criterion too,
  // and the one the B, D refit above minimised; keep the refined model
  // only when it also simulates the identification data better (mean
  // over outputs of the squared relative error, x0 estimated).
  const Dataset idop = remove_means(identification, res->operating_point);
  ValidationOptions vo = options.validation;
  vo.simulation = SimulationMode::kOpenLoop;
  const double c0 = simulation_cost(era_model, idop, vo, cancel), c1 = simulation_cost(model, idop, vo, cancel);
  std::ostringstream s;
  s << "; simulation error on the identification data " << c0 << " -> " << c1;
  if (!(c1 < c0)) {
    model = era_model;
    res->refinement.applied = false;
    res->refinement.linearisation.reset();
    s << ": kept the initial model (open-loop data, auto)";
  }
  res->refinement.message += s.str();
}


}  // namespace

void refine_in_time_domain(const Dataset& identification, const IdentifyOptions& options, bool open_loop,
                           const CancelToken* cancel, PipelineClock* clock, IdentifyResult* res) {
  const bool refit = open_loop && options.refit_input_matrices;
  if (refit)
    res->input_matrices_refit =
        refit_input_matrices(identification, res->operating_point, options.estimate_feedthrough, &res->model, cancel);
  if (options.refine == Refinement::kOff) return;
  // A model without a noise model (an FRF fit) starts from K = 0: the
  // predictor is then the simulation, stable with A.
  if (!res->model.has_kalman_gain()) res->model.K = Eigen::MatrixXd::Zero(res->model.order(), res->model.num_outputs());
  if (clock != nullptr) clock->start("refine");
  refinement_stage(identification, options, open_loop, refit, cancel, res);
  if (clock != nullptr) clock->stop();
}

}  // namespace loopid
