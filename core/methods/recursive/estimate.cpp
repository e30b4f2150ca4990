// recursive_estimate of core/methods/recursive.hpp in its stages: the
// structure (indices, α, filter transient), the regressors, the batch solve
// (least squares or stage-1 IV), the noise settings and the Kalman-filter
// tracking (plain or recursive IV); the instrument choice, stage 2 and the
// model are in stages.cpp.
#include <algorithm>
#include <cmath>
#include <numeric>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/recursive.hpp"
#include "core/methods/recursive/regressors.hpp"
#include "core/methods/recursive/stages.hpp"
#include "core/model/checks.hpp"

namespace loopid {

namespace {
constexpr double kPi = 3.14159265358979323846;
using recursive_detail::FreeRegressors;
}  // namespace

const char* to_string(RecursiveInstruments instruments) {
  switch (instruments) {
    case RecursiveInstruments::kAuto: return "auto";
    case RecursiveInstruments::kReference: return "reference";
    case RecursiveInstruments::kInput: return "input";
    case RecursiveInstruments::kNone: return "none";
  }
  return "?";
}

bool parse_instruments(const std::string& name, RecursiveInstruments* instruments) {
  for (RecursiveInstruments v : {RecursiveInstruments::kAuto, RecursiveInstruments::kReference,
                                 RecursiveInstruments::kInput, RecursiveInstruments::kNone})
    if (name == to_string(v)) {
      *instruments = v;
      return true;
    }
  return false;
}

bool RecursiveOptions::is_valid(std::string* why) const {
  OptionCheck check;
  for (std::size_t i = 0; i < observability_indices.size(); ++i)
    check.at_least("observability_indices[" + std::to_string(i) + "]", observability_indices[i], 1);
  if (observability_indices.empty())
    check.that(order >= 0, "order", order, ">= 0 (0: no indices given, the order comes from the data)");
  for (std::size_t i = 0; i < alpha_poles.size(); ++i)
    check.that(std::abs(alpha_poles[i]) < 1.0, "alpha_poles[" + std::to_string(i) + "]", alpha_poles[i],
               "in (-1, 1) (a stable alpha)");
  for (std::size_t i = 0; i < process_noise.size(); ++i)
    check.that(process_noise[i] >= 0.0 && std::isfinite(process_noise[i]), "process_noise[" + std::to_string(i) + "]",
               process_noise[i], "finite and >= 0");
  for (std::size_t i = 0; i < measurement_noise.size(); ++i)
    check.that(std::isfinite(measurement_noise[i]), "measurement_noise[" + std::to_string(i) + "]",
               measurement_noise[i], "finite (<= 0: the batch residual variance)");
  check.that(memory >= 0.0, "memory", memory, ">= 0 (0 = auto, inf = time-invariant)");
  check.greater("initial_covariance", initial_covariance, 0.0);
  check.that(transient >= -1, "transient", transient, ">= -1 (-1 = auto)");
  check.that(instrument_lags >= 0, "instrument_lags", instrument_lags, ">= 0 (0 = auto)");
  check.that(prefilter_order >= 0, "prefilter_order", prefilter_order, ">= 0 (0 = auto)");
  check.at_least("refinement_passes", refinement_passes, 0);
  return check.result(why);
}

namespace {

/// Fails `res` with `status` and `message`; returns false (for `if (!stage(...)) return res;`).
bool stage_failed(RecursiveResult* res, Status status, std::string message) {
  res->status = status;
  res->message = std::move(message);
  return false;
}

/// The observability indices: given, or the generic indices of the order.
bool choose_indices(const RecursiveOptions& options, int q, RecursiveResult* res) {
  if (!options.observability_indices.empty()) {
    LOOPID_THROW_UNLESS(static_cast<int>(options.observability_indices.size()) == q,
                        std::to_string(options.observability_indices.size()) + " observability indices for " +
                            std::to_string(q) + " outputs");
    res->observability_indices = options.observability_indices;
    res->indices_rule = "given";
    return true;
  }
  if (options.order < q)
    return stage_failed(res, Status::kInvalidInput,
                        "order " + std::to_string(options.order) + " is below the number of outputs " +
                            std::to_string(q) + ": every output needs an observability index >= 1");
  res->observability_indices = generic_observability_indices(options.order, q);
  res->indices_rule = "generic indices of order " + std::to_string(options.order) +
                      ": floor(n/q), plus one for the first n mod q outputs";
  return true;
}

/// The roots of α: given, or all n̄ at ρ from the output bandwidth of the detrended data `d`.
void choose_alpha(const RecursiveOptions& options, const Dataset& d, int nbar, const CancelToken* cancel,
                  RecursiveResult* res) {
  if (!options.alpha_poles.empty()) {
    LOOPID_THROW_UNLESS(static_cast<int>(options.alpha_poles.size()) == nbar,
                        std::to_string(options.alpha_poles.size()) + " alpha poles given, the largest observability index is " +
                            std::to_string(nbar));
    res->alpha_poles = options.alpha_poles;
    res->alpha_rule = "given";
  } else {
    Eigen::VectorXd f;
    const Eigen::VectorXd pw = welch_power(d.y, d.dt, 0, &f, cancel);
    const double total = pw.sum();
    double acc = 0.0;
    double fb = f(f.size() - 1);
    for (Eigen::Index k = 0; k < pw.size(); ++k) {
      acc += pw(k);
      if (acc >= 0.9 * total) {
        fb = f(k);
        break;
      }
    }
    res->bandwidth_hz = fb;
    const double rho = std::clamp(std::exp(-2.0 * kPi * fb * d.dt), 0.0, 0.9);
    res->alpha_poles.assign(static_cast<std::size_t>(nbar), rho);
    std::ostringstream s;
    s << "all " << nbar << " roots at rho = clamp(exp(-2 pi f_b dt), 0, 0.9) = " << rho << ", f_b = " << fb
      << " Hz the frequency below which 90 % of the output power lies";
    res->alpha_rule = s.str();
  }
  res->alpha = poly_from_roots(res->alpha_poles);
}

/// Samples skipped: given, or until the impulse response of 1/α has decayed below 1e−10 of its peak (≤ N/4).
int filter_transient(const RecursiveOptions& options, const Eigen::VectorXd& alpha, int nbar, Eigen::Index N) {
  if (options.transient >= 0) return options.transient;
  const int len = static_cast<int>(std::min<Eigen::Index>(N / 4, 100000));
  std::vector<double> h(static_cast<std::size_t>(std::max(len, 1)), 0.0);
  double peak = 0.0;
  int last = nbar;
  for (int k = 0; k < len; ++k) {
    double v = k == 0 ? 1.0 : 0.0;
    for (int j = 1; j <= nbar && j <= k; ++j) v -= alpha(j) * h[static_cast<std::size_t>(k - j)];
    h[static_cast<std::size_t>(k)] = v;
    peak = std::max(peak, std::abs(v));
    if (std::abs(v) > 1e-10 * peak) last = k + 1;
  }
  return std::min<int>(std::max(last, nbar), static_cast<int>(N / 4));
}

/// Names of the free parameters of every output (D_i[l,j], B_i[l,j], g_ij, c_i).
std::vector<std::vector<std::string>> parameter_names(const std::vector<int>& indices, const FreeRegressors& reg, int m,
                                                      bool offset) {
  const int q = static_cast<int>(indices.size());
  std::vector<std::vector<std::string>> out;
  for (int i = 0; i < q; ++i) {
    const int ni = indices[static_cast<std::size_t>(i)];
    std::vector<std::string> names;
    for (int c = 0; c < q + m; ++c)
      for (int l = 0; l < ni; ++l) {
        std::ostringstream s;
        s << (c < q ? "D" : "B") << i + 1 << "[" << l << "," << (c < q ? c : c - q) + 1 << "]";
        names.push_back(s.str());
      }
    for (int j = 0; j < i; ++j) names.push_back("g" + std::to_string(i + 1) + std::to_string(j + 1));
    if (offset) names.push_back("c" + std::to_string(i + 1));
    std::vector<std::string> free;
    for (Eigen::Index r : reg.kept[static_cast<std::size_t>(i)]) free.push_back(names[static_cast<std::size_t>(r)]);
    out.push_back(std::move(free));
  }
  return out;
}

/// Batch solve per output on the last `rows` samples (column-scaled, minimum
/// norm): least squares on φ_i, or with instruments the stage-1 IV, the least
/// squares of y_i on ζ_i (Σ ζφᵀ = Σ ζζᵀ); the residual is y_i − φ_iᵀθ_i either
/// way. Sets theta_batch (full layout), `reduced`, batch_rank, batch_residual_variance.
bool batch_solve(const FreeRegressors& reg, const std::vector<Eigen::MatrixXd>& zeta,
                 const std::vector<Eigen::MatrixXd>& phi_full, const Eigen::MatrixXd& y, Eigen::Index rows,
                 std::vector<Eigen::VectorXd>* reduced, RecursiveResult* res) {
  const int q = static_cast<int>(y.rows());
  res->batch_residual_variance.resize(q);
  for (int i = 0; i < q; ++i) {
    const Eigen::MatrixXd& source = zeta.empty() ? reg.phi[static_cast<std::size_t>(i)] : zeta[static_cast<std::size_t>(i)];
    const Eigen::MatrixXd X = source.rightCols(rows).transpose();
    const Eigen::MatrixXd Phi = reg.phi[static_cast<std::size_t>(i)].rightCols(rows).transpose();
    const Eigen::VectorXd yi = y.row(i).tail(rows).transpose();
    if (rows < 2 * X.cols()) {
      std::ostringstream s;
      s << "output " << i + 1 << " has " << X.cols() << " parameters but only " << rows
        << " samples after the filter transient (need at least twice as many samples as parameters)";
      return stage_failed(res, Status::kNotEnoughData, s.str());
    }
    Eigen::VectorXd sc = X.colwise().norm().transpose();
    for (Eigen::Index j = 0; j < sc.size(); ++j)
      if (!(sc(j) > 0)) sc(j) = 1.0;
    // Minimum-norm solve: with unequal observability indices the relations of
    // the outputs with smaller indices lie in the span of the regressors of
    // the larger ones, so on noise-free data θ_i is not unique (every solution
    // gives the same transfer function).
    Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> qr(X * sc.cwiseInverse().asDiagonal());
    qr.setThreshold(1e-10);
    res->batch_rank.push_back(static_cast<int>(qr.rank()));
    if (qr.rank() == 0)
      return stage_failed(res, Status::kNoExcitation,
                          "the regressors of output " + std::to_string(i + 1) + " are all zero");
    const Eigen::VectorXd th = sc.cwiseInverse().asDiagonal() * qr.solve(yi);
    reduced->push_back(th);
    res->theta_batch.push_back(reg.scatter(i, phi_full[static_cast<std::size_t>(i)].rows(), th));
    const double rss = (Phi * th - yi).squaredNorm();
    res->batch_residual_variance(i) = rss / static_cast<double>(std::max<Eigen::Index>(1, rows - X.cols()));
  }
  return true;
}

/// R_i (given, else the batch residual variance) and the rule of Q; returns the memory T used for Q.
double noise_settings(const RecursiveOptions& options, const Eigen::MatrixXd& y, RecursiveResult* res) {
  const int q = static_cast<int>(y.rows());
  const Eigen::Index N = y.cols();
  res->measurement_noise.resize(q);
  bool r_estimated = false;
  for (int i = 0; i < q; ++i) {
    const double given = i < static_cast<int>(options.measurement_noise.size()) ? options.measurement_noise[static_cast<std::size_t>(i)] : 0.0;
    if (given > 0.0) {
      res->measurement_noise(i) = given;
    } else {
      const double floor = 1e-14 * std::max(y.row(i).squaredNorm() / static_cast<double>(N), 1e-300);
      res->measurement_noise(i) = std::max(res->batch_residual_variance(i), floor);
      r_estimated = true;
    }
  }
  res->r_rule = r_estimated ? "R_i not given: the residual variance of the batch least squares on the same regressors "
                              "(floored at 1e-14 mean y_i^2)"
                            : "given";
  double T = options.memory;
  if (!options.process_noise.empty()) {
    LOOPID_THROW_UNLESS(static_cast<int>(options.process_noise.size()) == q,
                        std::to_string(options.process_noise.size()) + " process-noise values for " + std::to_string(q) +
                            " outputs");
    res->memory = 0.0;
    res->q_rule = "given: Q_i = process_noise_i I";
  } else {
    if (T == 0.0) T = std::clamp(static_cast<double>(N) / 20.0, 50.0, 1000.0);
    res->memory = T;
    std::ostringstream s;
    if (std::isinf(T)) s << "Q_i = 0 (time-invariant parameters)";
    else s << "Q_i = R_i / T^2 (mean phi phi^T)^+, effective memory T = " << T << " samples"
           << (options.memory == 0.0 ? " (auto: clamp(N/20, 50, 1000))" : "");
    res->q_rule = s.str();
  }
  return T;
}

/// Q_i: given (· I), zero (T = ∞), or R_i/T² · M⁺ with M = mean φφᵀ over the
/// last `rows` samples (pseudo-inverse over the excited directions): then
/// P ≈ (R_i/T) M⁺ in steady state and the gain P φ / R_i forgets at the same
/// rate 1/T in every excited direction.
Eigen::MatrixXd process_noise_matrix(const RecursiveOptions& options, int i, const Eigen::MatrixXd& P_i, Eigen::Index rows,
                                     double R, double T) {
  // With instruments P_i is ζ_i: P ≈ (R/T)(mean ζφᵀ)⁻¹ and mean ζφᵀ = mean ζζᵀ.
  const Eigen::Index di = P_i.rows();
  Eigen::MatrixXd Qm = Eigen::MatrixXd::Zero(di, di);
  if (!options.process_noise.empty()) {
    Qm.diagonal().setConstant(options.process_noise[static_cast<std::size_t>(i)]);
  } else if (!std::isinf(T)) {
    const Eigen::MatrixXd Mphi = P_i.rightCols(rows) * P_i.rightCols(rows).transpose() / static_cast<double>(rows);
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(Mphi);
    const Eigen::VectorXd ev = es.eigenvalues();
    const double top = ev.maxCoeff();
    Eigen::VectorXd inv = Eigen::VectorXd::Zero(di);
    for (Eigen::Index j = 0; j < di; ++j)
      if (ev(j) > 1e-10 * top) inv(j) = 1.0 / ev(j);
    Qm = (R / (T * T)) * es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
  }
  return Qm;
}

/// The Kalman filter (9)–(11) of output i over samples start … N−1: writes the
/// θ trajectory rows `offset_row` … and the predicted innovation variance row
/// i; returns the final θ (reduced) and sets innovation_variance(i).
Eigen::VectorXd track_output(const RecursiveOptions& options, int i, const Eigen::MatrixXd& P_i, const Eigen::MatrixXd* Z_i,
                             const Eigen::MatrixXd& y, Eigen::Index start, const Eigen::MatrixXd& Qm, Eigen::Index offset_row,
                             const CancelToken* cancel, RecursiveResult* res) {
  const Eigen::Index di = P_i.rows();
  const Eigen::Index rows = y.cols() - start;
  const double R = res->measurement_noise(i);
  Eigen::VectorXd msq(di);
  for (Eigen::Index j = 0; j < di; ++j) {
    const double v = P_i.row(j).tail(rows).squaredNorm() / static_cast<double>(rows);
    msq(j) = v > 0 ? v : 1.0;
  }
  Eigen::MatrixXd P = (options.initial_covariance * R) * msq.cwiseInverse().asDiagonal().toDenseMatrix();
  Eigen::VectorXd th = Eigen::VectorXd::Zero(di);
  double esum = 0.0;
  Eigen::Index ecount = 0;
  const Eigen::Index settle = std::min<Eigen::Index>(rows / 2, 10 * di);
  CancelPoller poller(cancel, "Kalman filter of the parameters");
  // P φ, the rank-one update, + Q and the symmetrisation: about 5 di² per step.
  CancelStride stride(poller, static_cast<double>(5 * di * di + 4 * di));
  for (Eigen::Index k = 0; k < rows; ++k) {
    stride.at(k);
    const Eigen::Index t = start + k;
    const auto ph = P_i.col(t);
    const double e = y(i, t) - ph.dot(th);             // innovation of (9)
    double s;
    if (Z_i == nullptr) {
      const Eigen::VectorXd Pphi = P * ph;
      s = R + ph.dot(Pphi);                            // (10) denominator
      const Eigen::VectorXd gain = Pphi / s;           // (10)
      th += gain * e;                                  // (9)
      P.noalias() -= gain * Pphi.transpose();          // (11)
      P += Qm;
      P = 0.5 * (P + P.transpose()).eval();
    } else {
      // Recursive IV: (10)–(11) with ζ in place of one φ; P is not symmetric.
      const Eigen::VectorXd Pz = P * Z_i->col(t);
      const Eigen::RowVectorXd phP = ph.transpose() * P;
      s = R + phP.dot(Z_i->col(t));
      th += Pz * (e / s);
      P.noalias() -= Pz * (phP / s);
      P += Qm;
    }
    res->theta_trajectory.block(offset_row, k, di, 1) = th;
    res->innovation_variance_trajectory(i, k) = s;
    if (k >= settle) {
      esum += e * e;
      ++ecount;
    }
  }
  res->innovation_variance(i) = ecount > 0 ? esum / static_cast<double>(ecount) : 0.0;
  return th;
}

/// The Kalman filter of every output: trajectories, innovation variances, Q_i diagonals, theta_final.
void track_parameters(const RecursiveOptions& options, const FreeRegressors& reg, const std::vector<Eigen::MatrixXd>& zeta,
                      const std::vector<Eigen::MatrixXd>& phi_full, const Eigen::MatrixXd& y, Eigen::Index start,
                      double T, const CancelToken* cancel, RecursiveResult* res) {
  const int q = static_cast<int>(y.rows());
  const Eigen::Index rows = y.cols() - start;
  res->first_sample = start;
  res->theta_trajectory.resize(reg.parameters(), rows);
  res->innovation_variance_trajectory.resize(q, rows);
  res->innovation_variance.resize(q);
  Eigen::Index offset_row = 0;
  for (int i = 0; i < q; ++i) {
    const Eigen::MatrixXd& P_i = reg.phi[static_cast<std::size_t>(i)];
    const Eigen::MatrixXd* Z_i = zeta.empty() ? nullptr : &zeta[static_cast<std::size_t>(i)];
    const Eigen::MatrixXd Qm =
        process_noise_matrix(options, i, Z_i != nullptr ? *Z_i : P_i, rows, res->measurement_noise(i), T);
    res->process_noise_diagonal.push_back(Qm.diagonal());
    const Eigen::VectorXd th = track_output(options, i, P_i, Z_i, y, start, Qm, offset_row, cancel, res);
    res->theta_final.push_back(reg.scatter(i, phi_full[static_cast<std::size_t>(i)].rows(), th));
    offset_row += P_i.rows();
  }
}

}  // namespace

RecursiveResult recursive_estimate(const Dataset& data, const RecursiveOptions& options, const CancelToken* cancel) {
  RecursiveResult res;
  if (!check_options(options, &res)) return res;
  data.check_consistent();
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index N = data.samples();
  const Dataset d = options.detrend ? detrend(data, &res.detrend) : data;
  if (!options.detrend) {
    res.detrend.u_mean = Eigen::VectorXd::Zero(m);
    res.detrend.y_mean = Eigen::VectorXd::Zero(q);
  }
  if (!choose_indices(options, q, &res)) return res;
  const int nbar = *std::max_element(res.observability_indices.begin(), res.observability_indices.end());
  choose_alpha(options, d, nbar, cancel, &res);
  res.transient = filter_transient(options, res.alpha, nbar, N);
  const Eigen::Index start = res.transient;
  const Eigen::Index rows = N - start;

  const std::vector<Eigen::MatrixXd> phi_full =
      matchable_observable_regressors(d.u, d.y, res.observability_indices, res.alpha_poles, options.detrend, cancel);
  check_cancel(cancel);
  const FreeRegressors reg = recursive_detail::free_regressors(phi_full, res.observability_indices, m);
  res.parameter_names = parameter_names(res.observability_indices, reg, m, options.detrend);
  std::vector<Eigen::MatrixXd> zeta;
  Eigen::MatrixXd z;
  if (!recursive_detail::choose_instruments(options, d, reg, start, cancel, &res, &zeta, &z)) return res;
  std::vector<Eigen::VectorXd> reduced;
  if (!batch_solve(reg, zeta, phi_full, d.y, rows, &reduced, &res)) return res;
  check_cancel(cancel);
  recursive_detail::refine_stage(options, d, reg, zeta, phi_full, start, &reduced, &res, cancel);
  const double T = noise_settings(options, d.y, &res);
  // A finite memory tracks with instruments projected over that memory
  // (regressors.hpp tracking_instruments); T = ∞ (or a given Q) with the
  // stage-1 ζ, so that the filter ends at the batch solution.
  const bool local = !zeta.empty() && T > 0.0 && std::isfinite(T) && options.process_noise.empty();
  if (local) zeta = recursive_detail::tracking_instruments(reg, z, start, T, zeta, cancel);
  track_parameters(options, reg, zeta, phi_full, d.y, start, T, cancel, &res);
  res.solver = zeta.empty() ? "batch least squares and Kalman filter on the matchable-observable regressors"
                            : std::string("instrumental variables (two-stage least squares, refined IV) and the "
                                          "recursive-IV Kalman filter on the matchable-observable regressors") +
                                  (local ? " (tracking instruments projected over the memory T)" : "");
  res.rows = rows;
  recursive_detail::model_from_theta(options, d, start, cancel, &res);
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
