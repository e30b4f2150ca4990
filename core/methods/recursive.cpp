#include "core/methods/recursive.hpp"

#include <algorithm>
#include <chrono>
#include <complex>
#include <cmath>
#include <numeric>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/model/simulate.hpp"
#include "core/okid/validate.hpp"

namespace loopid {

namespace {
constexpr double kPi = 3.14159265358979323846;
}

bool RecursiveOptions::is_valid(std::string* why) const {
  std::ostringstream s;
  for (int n : observability_indices)
    if (n < 1) s << "observability indices must be >= 1; ";
  if (observability_indices.empty() && order < 1) s << "order must be >= 1 when no observability indices are given; ";
  for (double p : alpha_poles)
    if (!(std::abs(p) < 1.0)) s << "alpha poles must lie in (-1, 1) (a stable alpha); ";
  for (double q : process_noise)
    if (!(q >= 0.0) || !std::isfinite(q)) s << "process noise must be finite and >= 0; ";
  if (!(memory >= 0.0)) s << "memory must be >= 0 (0 = auto, inf = time-invariant); ";
  if (!(initial_covariance > 0.0)) s << "initial_covariance must be > 0; ";
  if (why) *why = s.str();
  return s.str().empty();
}

std::vector<int> generic_observability_indices(int order, int outputs) {
  LOOPID_THROW_UNLESS(order >= 1 && outputs >= 1,
                      "order " + std::to_string(order) + ", outputs " + std::to_string(outputs));
  std::vector<int> l(static_cast<std::size_t>(outputs), order / outputs);
  for (int i = 0; i < order % outputs; ++i) ++l[static_cast<std::size_t>(i)];
  // An output with index 0 carries no state: only possible when order < outputs.
  return l;
}

Eigen::VectorXd poly_from_roots(const std::vector<double>& roots) {
  Eigen::VectorXd c = Eigen::VectorXd::Ones(1);
  for (double r : roots) {
    Eigen::VectorXd next = Eigen::VectorXd::Zero(c.size() + 1);
    next.head(c.size()) += c;
    next.tail(c.size()) -= r * c;
    c = next;
  }
  return c;  // highest power first
}

namespace {

/// Ascending coefficients (constant first) of the monic polynomial with these roots.
Eigen::VectorXd ascending(const std::vector<double>& roots) { return poly_from_roots(roots).reverse(); }

std::vector<double> first_roots(const std::vector<double>& poles, int n) {
  return std::vector<double>(poles.begin(), poles.begin() + n);
}
std::vector<double> last_roots(const std::vector<double>& poles, int n) {
  return std::vector<double>(poles.begin() + n, poles.end());
}

/// Rows of the full φ_i that are free parameters (the identifiable subset; see
/// recursive.hpp): drops (q^l/λ_i) y_j for l ≥ n_j when n_j < n_i, and g_ij when n_j ≤ n_i.
std::vector<Eigen::Index> free_rows(const std::vector<int>& indices, int i, int m, Eigen::Index rows) {
  const int q = static_cast<int>(indices.size());
  const int ni = indices[static_cast<std::size_t>(i)];
  const Eigen::Index base = static_cast<Eigen::Index>(ni) * (q + m);
  std::vector<Eigen::Index> kept;
  for (Eigen::Index r = 0; r < rows; ++r) {
    const Eigen::Index c = r / ni, l = r % ni;
    bool structural = r < base && c < q && c != i && l >= indices[static_cast<std::size_t>(c)];
    if (r >= base && r < base + i) structural = indices[static_cast<std::size_t>(r - base)] <= ni;
    if (!structural) kept.push_back(r);
  }
  return kept;
}

void check_indices(const std::vector<int>& indices, const std::vector<double>& poles) {
  LOOPID_THROW_UNLESS(!indices.empty(), "no observability indices");
  const int nbar = *std::max_element(indices.begin(), indices.end());
  LOOPID_THROW_UNLESS(static_cast<int>(poles.size()) == nbar,
                      std::to_string(poles.size()) + " alpha poles, max observability index " + std::to_string(nbar));
  for (int n : indices) LOOPID_THROW_UNLESS(n >= 0, "negative observability index " + std::to_string(n));
}

}  // namespace

void matchable_observable_pair(const std::vector<int>& indices, const std::vector<double>& alpha_poles,
                               Eigen::MatrixXd* A, Eigen::MatrixXd* C) {
  check_indices(indices, alpha_poles);
  const int q = static_cast<int>(indices.size());
  const int n = std::accumulate(indices.begin(), indices.end(), 0);
  *A = Eigen::MatrixXd::Zero(n, n);
  *C = Eigen::MatrixXd::Zero(q, n);
  int at = 0;
  for (int i = 0; i < q; ++i) {
    const int ni = indices[static_cast<std::size_t>(i)];
    if (ni == 0) continue;
    const Eigen::VectorXd lam = ascending(first_roots(alpha_poles, ni));  // λ_0 … λ_{ni−1}, 1
    for (int r = 1; r < ni; ++r) (*A)(at + r, at + r - 1) = 1.0;
    A->block(at, at + ni - 1, ni, 1) = -lam.head(ni);
    (*C)(i, at + ni - 1) = 1.0;
    at += ni;
  }
}

StateSpace matchable_observable_model(const std::vector<int>& indices, const std::vector<double>& alpha_poles,
                                      int inputs, const std::vector<Eigen::VectorXd>& theta, double dt) {
  Eigen::MatrixXd A, C;
  matchable_observable_pair(indices, alpha_poles, &A, &C);
  const int q = static_cast<int>(indices.size()), m = inputs;
  const Eigen::Index n = A.rows();
  LOOPID_THROW_UNLESS(static_cast<int>(theta.size()) == q,
                      std::to_string(theta.size()) + " parameter vectors for " + std::to_string(q) + " outputs");
  Eigen::MatrixXd D = Eigen::MatrixXd::Zero(n, q), B = Eigen::MatrixXd::Zero(n, m), G = Eigen::MatrixXd::Zero(q, q);
  int at = 0;
  for (int i = 0; i < q; ++i) {
    const int ni = indices[static_cast<std::size_t>(i)];
    const Eigen::VectorXd& th = theta[static_cast<std::size_t>(i)];
    const Eigen::Index core = static_cast<Eigen::Index>(ni) * (q + m) + i;
    LOOPID_THROW_UNLESS(th.size() == core || th.size() == core + 1,
                        "theta_" + std::to_string(i + 1) + " has " + std::to_string(th.size()) + " entries, expected " +
                            std::to_string(core) + " (+1 with the offset)");
    // vec[D_i B_i]: column c (outputs then inputs) holds n_i entries.
    for (int c = 0; c < q + m; ++c)
      for (int l = 0; l < ni; ++l) {
        const double v = th(c * ni + l);
        if (c < q) D(at + l, c) = v;
        else B(at + l, c - q) = v;
      }
    for (int j = 0; j < i; ++j) G(i, j) = th(static_cast<Eigen::Index>(ni) * (q + m) + j);
    at += ni;
  }
  const Eigen::MatrixXd IG = Eigen::MatrixXd::Identity(q, q) - G;  // unit lower triangular
  const Eigen::MatrixXd Cbar = IG.triangularView<Eigen::UnitLower>().solve(C);
  StateSpace s;
  s.dt = dt;
  s.A = A + D * Cbar;
  s.B = B;
  s.C = Cbar;
  s.D = Eigen::MatrixXd::Zero(q, m);
  s.K = D;
  return s;
}

std::vector<Eigen::MatrixXd> matchable_observable_regressors(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y,
                                                             const std::vector<int>& indices,
                                                             const std::vector<double>& alpha_poles, bool offset) {
  check_indices(indices, alpha_poles);
  const int q = static_cast<int>(y.rows()), m = static_cast<int>(u.rows());
  LOOPID_THROW_UNLESS(static_cast<int>(indices.size()) == q,
                      std::to_string(indices.size()) + " observability indices for " + std::to_string(q) + " outputs");
  const Eigen::Index N = y.cols();
  const int nbar = static_cast<int>(alpha_poles.size());
  const Eigen::VectorXd alpha = poly_from_roots(alpha_poles);  // [1, a_1, …, a_n̄]
  // s^f = q^n̄/α(q) s:  s^f(k) = s(k) − Σ_{j=1..n̄} a_j s^f(k−j), zero initial state.
  const int channels = q + m;
  Eigen::MatrixXd sf(channels, N);
  for (int c = 0; c < channels; ++c) {
    const auto s = c < q ? y.row(c) : u.row(c - q);
    for (Eigen::Index k = 0; k < N; ++k) {
      double v = s(k);
      for (int j = 1; j <= nbar && j <= k; ++j) v -= alpha(j) * sf(c, k - j);
      sf(c, k) = v;
    }
  }
  std::vector<Eigen::MatrixXd> phi;
  for (int i = 0; i < q; ++i) {
    const int ni = indices[static_cast<std::size_t>(i)];
    // M_i (n̄ × n_i): column l = coefficients of q^l κ_i(q), ascending powers (row s ↔ q^s).
    const Eigen::VectorXd kappa = ascending(last_roots(alpha_poles, ni));  // n̄ − n_i + 1 entries, monic
    Eigen::MatrixXd M = Eigen::MatrixXd::Zero(nbar, ni);
    for (int l = 0; l < ni; ++l) M.block(l, l, kappa.size(), 1) = kappa;
    const Eigen::Index d = static_cast<Eigen::Index>(ni) * channels + i + (offset ? 1 : 0);
    Eigen::MatrixXd P = Eigen::MatrixXd::Zero(d, N);
    for (Eigen::Index k = 0; k < N; ++k) {
      // ξ block of channel c: s^f(k − n̄ + s), s = 0 … n̄−1 (zero before the record).
      for (int c = 0; c < channels; ++c) {
        for (int l = 0; l < ni; ++l) {
          double v = 0.0;
          for (int s = 0; s < nbar; ++s) {
            const Eigen::Index t = k - nbar + s;
            if (t >= 0 && M(s, l) != 0.0) v += M(s, l) * sf(c, t);
          }
          P(c * ni + l, k) = v;
        }
      }
      for (int j = 0; j < i; ++j) P(static_cast<Eigen::Index>(ni) * channels + j, k) = y(j, k);
      if (offset) P(d - 1, k) = 1.0;
    }
    phi.push_back(std::move(P));
  }
  return phi;
}

RecursiveResult recursive_estimate(const Dataset& data, const RecursiveOptions& options, const CancelToken* cancel) {
  RecursiveResult res;
  std::string why;
  if (!options.is_valid(&why)) {
    res.status = Status::kInvalidInput;
    res.message = why;
    return res;
  }
  data.check_consistent();
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index N = data.samples();
  Dataset d = options.detrend ? detrend(data, &res.detrend) : data;
  if (!options.detrend) {
    res.detrend.u_mean = Eigen::VectorXd::Zero(m);
    res.detrend.y_mean = Eigen::VectorXd::Zero(q);
  }

  // Observability indices.
  if (!options.observability_indices.empty()) {
    LOOPID_THROW_UNLESS(static_cast<int>(options.observability_indices.size()) == q,
                        std::to_string(options.observability_indices.size()) + " observability indices for " +
                            std::to_string(q) + " outputs");
    res.observability_indices = options.observability_indices;
    res.indices_rule = "given";
  } else {
    if (options.order < q) {
      res.status = Status::kInvalidInput;
      res.message = "order " + std::to_string(options.order) + " is below the number of outputs " + std::to_string(q) +
                    ": every output needs an observability index >= 1";
      return res;
    }
    res.observability_indices = generic_observability_indices(options.order, q);
    res.indices_rule = "generic indices of order " + std::to_string(options.order) +
                       ": floor(n/q), plus one for the first n mod q outputs";
  }
  const int nbar = *std::max_element(res.observability_indices.begin(), res.observability_indices.end());
  const int n = std::accumulate(res.observability_indices.begin(), res.observability_indices.end(), 0);

  // α.
  if (!options.alpha_poles.empty()) {
    LOOPID_THROW_UNLESS(static_cast<int>(options.alpha_poles.size()) == nbar,
                        std::to_string(options.alpha_poles.size()) + " alpha poles given, the largest observability index is " +
                            std::to_string(nbar));
    res.alpha_poles = options.alpha_poles;
    res.alpha_rule = "given";
  } else {
    Eigen::VectorXd f;
    const Eigen::VectorXd pw = welch_power(d.y, d.dt, 0, &f);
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
    res.bandwidth_hz = fb;
    const double rho = std::clamp(std::exp(-2.0 * kPi * fb * d.dt), 0.0, 0.9);
    res.alpha_poles.assign(static_cast<std::size_t>(nbar), rho);
    std::ostringstream s;
    s << "all " << nbar << " roots at rho = clamp(exp(-2 pi f_b dt), 0, 0.9) = " << rho << ", f_b = " << fb
      << " Hz the frequency below which 90 % of the output power lies";
    res.alpha_rule = s.str();
  }
  res.alpha = poly_from_roots(res.alpha_poles);

  // Transient of the α filters.
  if (options.transient >= 0) {
    res.transient = options.transient;
  } else {
    const int len = static_cast<int>(std::min<Eigen::Index>(N / 4, 100000));
    std::vector<double> h(static_cast<std::size_t>(std::max(len, 1)), 0.0);
    double peak = 0.0;
    int last = nbar;
    for (int k = 0; k < len; ++k) {
      double v = k == 0 ? 1.0 : 0.0;
      for (int j = 1; j <= nbar && j <= k; ++j) v -= res.alpha(j) * h[static_cast<std::size_t>(k - j)];
      h[static_cast<std::size_t>(k)] = v;
      peak = std::max(peak, std::abs(v));
      if (std::abs(v) > 1e-10 * peak) last = k + 1;
    }
    res.transient = std::min<int>(std::max(last, nbar), static_cast<int>(N / 4));
  }
  const Eigen::Index start = res.transient;
  const Eigen::Index rows = N - start;

  const std::vector<Eigen::MatrixXd> phi_full =
      matchable_observable_regressors(d.u, d.y, res.observability_indices, res.alpha_poles, options.detrend);
  check_cancel(cancel);
  // Identifiable subset: the relation of output j (monic of degree n_j in y_j)
  // times q^s lies in the span of φ_i for s < n_i − n_j, and also for
  // s = n_i − n_j when j < i (its leading term is then the regressor y_j(k)).
  // Their leading terms are dropped: (q^l/λ_i) y_j for l = n_j … n_i − 1, and
  // g_ij when n_j ≤ n_i (the degree bounds of the echelon form); every system
  // with these indices keeps a representation.
  std::vector<std::vector<Eigen::Index>> kept(static_cast<std::size_t>(q));
  std::vector<Eigen::MatrixXd> phi(static_cast<std::size_t>(q));
  for (int i = 0; i < q; ++i) {
    const Eigen::MatrixXd& F = phi_full[static_cast<std::size_t>(i)];
    kept[static_cast<std::size_t>(i)] = free_rows(res.observability_indices, i, m, F.rows());
    const auto& k = kept[static_cast<std::size_t>(i)];
    phi[static_cast<std::size_t>(i)].resize(static_cast<Eigen::Index>(k.size()), N);
    for (std::size_t r = 0; r < k.size(); ++r) phi[static_cast<std::size_t>(i)].row(static_cast<Eigen::Index>(r)) = F.row(k[r]);
  }
  auto scatter = [&](int i, const Eigen::VectorXd& reduced) {
    Eigen::VectorXd full = Eigen::VectorXd::Zero(phi_full[static_cast<std::size_t>(i)].rows());
    const auto& k = kept[static_cast<std::size_t>(i)];
    for (std::size_t r = 0; r < k.size(); ++r) full(k[r]) = reduced(static_cast<Eigen::Index>(r));
    return full;
  };

  // Parameter names.
  for (int i = 0; i < q; ++i) {
    const int ni = res.observability_indices[static_cast<std::size_t>(i)];
    std::vector<std::string> names;
    for (int c = 0; c < q + m; ++c)
      for (int l = 0; l < ni; ++l) {
        std::ostringstream s;
        s << (c < q ? "D" : "B") << i + 1 << "[" << l << "," << (c < q ? c : c - q) + 1 << "]";
        names.push_back(s.str());
      }
    for (int j = 0; j < i; ++j) names.push_back("g" + std::to_string(i + 1) + std::to_string(j + 1));
    if (options.detrend) names.push_back("c" + std::to_string(i + 1));
    std::vector<std::string> free;
    for (Eigen::Index r : kept[static_cast<std::size_t>(i)]) free.push_back(names[static_cast<std::size_t>(r)]);
    res.parameter_names.push_back(std::move(free));
  }

  // Batch least squares per output (column-scaled QR).
  res.batch_residual_variance.resize(q);
  for (int i = 0; i < q; ++i) {
    const Eigen::MatrixXd X = phi[static_cast<std::size_t>(i)].rightCols(rows).transpose();
    const Eigen::VectorXd yi = d.y.row(i).tail(rows).transpose();
    if (rows < 2 * X.cols()) {
      res.status = Status::kNotEnoughData;
      std::ostringstream s;
      s << "output " << i + 1 << " has " << X.cols() << " parameters but only " << rows
        << " samples after the filter transient (need at least twice as many samples as parameters)";
      res.message = s.str();
      return res;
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
    res.batch_rank.push_back(static_cast<int>(qr.rank()));
    if (qr.rank() == 0) {
      res.status = Status::kNoExcitation;
      res.message = "the regressors of output " + std::to_string(i + 1) + " are all zero";
      return res;
    }
    const Eigen::VectorXd th = sc.cwiseInverse().asDiagonal() * qr.solve(yi);
    res.theta_batch.push_back(scatter(i, th));
    const double rss = (X * th - yi).squaredNorm();
    res.batch_residual_variance(i) = rss / static_cast<double>(std::max<Eigen::Index>(1, rows - X.cols()));
  }
  check_cancel(cancel);

  // R_i, Q_i, P_i(0).
  res.measurement_noise.resize(q);
  bool r_estimated = false;
  for (int i = 0; i < q; ++i) {
    const double given = i < static_cast<int>(options.measurement_noise.size()) ? options.measurement_noise[static_cast<std::size_t>(i)] : 0.0;
    if (given > 0.0) {
      res.measurement_noise(i) = given;
    } else {
      const double floor = 1e-14 * std::max(d.y.row(i).squaredNorm() / static_cast<double>(N), 1e-300);
      res.measurement_noise(i) = std::max(res.batch_residual_variance(i), floor);
      r_estimated = true;
    }
  }
  res.r_rule = r_estimated ? "R_i not given: the residual variance of the batch least squares on the same regressors "
                             "(floored at 1e-14 mean y_i^2)"
                           : "given";
  double T = options.memory;
  if (!options.process_noise.empty()) {
    LOOPID_THROW_UNLESS(static_cast<int>(options.process_noise.size()) == q,
                        std::to_string(options.process_noise.size()) + " process-noise values for " + std::to_string(q) +
                            " outputs");
    res.memory = 0.0;
    res.q_rule = "given: Q_i = process_noise_i I";
  } else {
    if (T == 0.0) T = std::clamp(static_cast<double>(N) / 20.0, 50.0, 1000.0);
    res.memory = T;
    std::ostringstream s;
    if (std::isinf(T)) s << "Q_i = 0 (time-invariant parameters)";
    else s << "Q_i = R_i / T^2 (mean phi phi^T)^+, effective memory T = " << T << " samples"
           << (options.memory == 0.0 ? " (auto: clamp(N/20, 50, 1000))" : "");
    res.q_rule = s.str();
  }

  Eigen::Index total_params = 0;
  for (const auto& p : phi) total_params += p.rows();
  res.first_sample = start;
  res.theta_trajectory.resize(total_params, rows);
  res.innovation_variance_trajectory.resize(q, rows);
  res.innovation_variance.resize(q);
  Eigen::Index offset_row = 0;
  for (int i = 0; i < q; ++i) {
    const Eigen::MatrixXd& P_i = phi[static_cast<std::size_t>(i)];
    const Eigen::Index di = P_i.rows();
    const double R = res.measurement_noise(i);
    Eigen::VectorXd msq(di);
    for (Eigen::Index j = 0; j < di; ++j) {
      const double v = P_i.row(j).tail(rows).squaredNorm() / static_cast<double>(rows);
      msq(j) = v > 0 ? v : 1.0;
    }
    // Q_i: given (· I), zero, or R_i/T² · M⁺ with M = mean φφᵀ (pseudo-inverse
    // over the excited directions): then P ≈ (R_i/T) M⁺ in steady state and the
    // gain P φ / R_i forgets at the same rate 1/T in every excited direction.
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
    res.process_noise_diagonal.push_back(Qm.diagonal());
    Eigen::MatrixXd P = (options.initial_covariance * R) * msq.cwiseInverse().asDiagonal().toDenseMatrix();
    Eigen::VectorXd th = Eigen::VectorXd::Zero(di);
    double esum = 0.0;
    Eigen::Index ecount = 0;
    const Eigen::Index settle = std::min<Eigen::Index>(rows / 2, 10 * di);
    for (Eigen::Index k = 0; k < rows; ++k) {
      if ((k & 1023) == 0) check_cancel(cancel);
      const Eigen::Index t = start + k;
      const auto ph = P_i.col(t);
      const Eigen::VectorXd Pphi = P * ph;
      const double s = R + ph.dot(Pphi);                 // (10) denominator
      const double e = d.y(i, t) - ph.dot(th);           // innovation of (9)
      const Eigen::VectorXd gain = Pphi / s;             // (10)
      th += gain * e;                                    // (9)
      P.noalias() -= gain * Pphi.transpose();            // (11)
      P += Qm;
      P = 0.5 * (P + P.transpose()).eval();
      res.theta_trajectory.block(offset_row, k, di, 1) = th;
      res.innovation_variance_trajectory(i, k) = s;
      if (k >= settle) {
        esum += e * e;
        ++ecount;
      }
    }
    res.innovation_variance(i) = ecount > 0 ? esum / static_cast<double>(ecount) : 0.0;
    res.theta_final.push_back(scatter(i, th));
    offset_row += di;
  }

  const std::vector<Eigen::VectorXd>& chosen = options.model_from_batch ? res.theta_batch : res.theta_final;
  res.model_from = options.model_from_batch ? "batch least squares on the regressors"
                                            : "final Kalman-filter estimate theta(N-1)";
  res.model = matchable_observable_model(res.observability_indices, res.alpha_poles, m, chosen, data.dt);
  matchable_observable_pair(res.observability_indices, res.alpha_poles, &res.A_fixed, &res.C_fixed);
  res.offset = Eigen::VectorXd::Zero(q);
  if (options.detrend)
    for (int i = 0; i < q; ++i) res.offset(i) = chosen[static_cast<std::size_t>(i)](chosen[static_cast<std::size_t>(i)].size() - 1);
  // Equilibrium: the offsets c enter like a constant innovation e0 = (I − G)⁻¹ c,
  // so y0 − ȳ = (I + C̄ (I − Ā)⁻¹ K) e0.
  res.y_equilibrium = Eigen::VectorXd::Zero(q);
  if (options.detrend) {
    Eigen::MatrixXd G = Eigen::MatrixXd::Zero(q, q);
    for (int i = 0; i < q; ++i) {
      const int ni = res.observability_indices[static_cast<std::size_t>(i)];
      for (int j = 0; j < i; ++j) G(i, j) = chosen[static_cast<std::size_t>(i)](static_cast<Eigen::Index>(ni) * (q + m) + j);
    }
    const Eigen::MatrixXd IG = Eigen::MatrixXd::Identity(q, q) - G;
    const Eigen::VectorXd e0 = IG.triangularView<Eigen::UnitLower>().solve(res.offset);
    Eigen::FullPivLU<Eigen::MatrixXd> lu(Eigen::MatrixXd::Identity(n, n) - res.model.A);
    if (lu.isInvertible()) {
      const Eigen::VectorXd y0 = e0 + res.model.C * lu.solve(res.model.K * e0);
      if (y0.allFinite()) res.y_equilibrium = y0;
    }
  }
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid

namespace loopid {

namespace {
using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }
}  // namespace

RecursiveIdentifyResult identify_recursive(const Dataset& identification, const Dataset* validation,
                                           const IdentifyOptions& options, const RecursiveOptions& recursive,
                                           const StateSpace* prior, const Controller* prior_controller,
                                           const CancelToken* cancel) {
  const auto t_start = Clock::now();
  RecursiveIdentifyResult out;
  IdentifyResult& res = out.result;
  res.method = Method::kRecursive;
  res.method_reason = "given";
  try {
    identification.check_consistent();
    if (prior) {
      prior->check_consistent();
      LOOPID_THROW_UNLESS(prior->num_inputs() == identification.num_inputs() &&
                              prior->num_outputs() == identification.num_outputs(),
                          "prior model has " + std::to_string(prior->num_inputs()) + " inputs and " +
                              std::to_string(prior->num_outputs()) + " outputs, the data " +
                              std::to_string(identification.num_inputs()) + " and " +
                              std::to_string(identification.num_outputs()));
    }
    RecursiveOptions ro = recursive;
    const bool closed_loop_signals = identification.has_reference() || identification.has_feedback();
    const bool need_order = ro.observability_indices.empty() && ro.order <= 0 && options.era.order <= 0;
    if (ro.observability_indices.empty() && ro.order <= 0) ro.order = options.era.order;
    std::string order_rule = ro.observability_indices.empty() ? "given order" : "given observability indices";
    bool have_pre = false;
    std::string alpha_rule;
    if (need_order || closed_loop_signals || ro.alpha_poles.empty()) {
      auto t = Clock::now();
      IdentifyOptions pre = options;
      pre.method = Method::kAuto;
      IdentifyResult p = identify(identification, nullptr, pre, nullptr, nullptr, cancel);
      res.timings_ms["order_run"] = ms_since(t);
      if (p.status == Status::kCancelled) throw Cancelled();
      if (p.status != Status::kSuccess && need_order) {
        res.status = p.status;
        res.message = "the order for the recursive model comes from an OKID/OCID run, which failed: " + p.message;
        return out;
      }
      if (p.status == Status::kSuccess) {
        have_pre = true;
        res.era_system = p.era_system;
        res.era = p.era;
        res.identified_controller = p.identified_controller;
        if (need_order) {
          ro.order = p.model.order();
          order_rule = std::string("order n = ") + std::to_string(ro.order) + " from the Hankel singular values of " +
                       to_string(p.method) + " on the same data (" + p.era_system.order_rule + ")";
        }
        if (ro.alpha_poles.empty() && p.model.has_kalman_gain() && ro.order >= 1) {
          // α ≈ the characteristic polynomial of the identified Kalman predictor
          // A − K C: then the structure's own predictor (dynamics A) is close to
          // the optimal one and the least squares is nearly unbiased. Real roots
          // are needed for the factors λ_i, so the real parts of its slowest n̄
          // eigenvalues are used.
          const std::vector<int> idx = ro.observability_indices.empty()
                                           ? generic_observability_indices(ro.order, identification.num_outputs())
                                           : ro.observability_indices;
          const int nbar = *std::max_element(idx.begin(), idx.end());
          Eigen::VectorXcd ev = (p.model.A - p.model.K * p.model.C).eigenvalues();
          std::vector<std::complex<double>> e(ev.data(), ev.data() + ev.size());
          std::sort(e.begin(), e.end(), [](auto a, auto b) { return std::abs(a) > std::abs(b); });
          for (int i = 0; i < nbar; ++i) {
            const double re = e.empty() ? 0.0 : e[static_cast<std::size_t>(std::min<int>(i, static_cast<int>(e.size()) - 1))].real();
            ro.alpha_poles.push_back(std::clamp(re, -0.95, 0.95));
          }
          std::ostringstream s;
          s << "real parts of the " << nbar << " slowest eigenvalues of the Kalman predictor A - K C identified by "
            << to_string(p.method) << " on the same data (clamped to [-0.95, 0.95])";
          alpha_rule = s.str();
        }
      }
    }
    auto t = Clock::now();
    out.recursive = recursive_estimate(identification, ro, cancel);
    res.timings_ms["recursive"] = ms_since(t);
    if (!alpha_rule.empty()) out.recursive.alpha_rule = alpha_rule;
    const RecursiveResult& rr = out.recursive;
    if (rr.status != Status::kSuccess) {
      res.status = rr.status;
      res.message = rr.message;
      return out;
    }
    t = Clock::now();
    out.change = detect_parameter_change(identification, ro, rr);
    res.timings_ms["change_point"] = ms_since(t);
    res.model = rr.model;
    res.detrend = rr.detrend;
    res.operating_point = rr.detrend;
    if (res.operating_point.y_mean.size() == rr.y_equilibrium.size())
      res.operating_point.y_mean = rr.detrend.y_mean + rr.y_equilibrium;
    const int count = 50;
    res.markov.system = res.model.markov_parameters(count + 1);
    res.markov.kalman.assign(1, Eigen::MatrixXd::Zero(res.model.num_outputs(), res.model.num_outputs()));
    for (auto& Z : res.model.kalman_markov_parameters(count)) res.markov.kalman.push_back(Z);
    if (!have_pre) {
      // Hankel singular values of the recursive model itself (order given).
      EraOptions eo = options.era;
      eo.order = res.model.order();
      res.era_system = era(res.markov.system, eo);
      res.era = res.era_system;
    }
    res.era_system.order_rule = order_rule + "; observability indices " + rr.indices_rule;
    res.era.order_rule = res.era_system.order_rule;
    res.arx.markov_order_rule = "not used by method recursive";
    res.arx.solver = "batch least squares and Kalman filter on the matchable-observable regressors";
    res.arx.regressors = 0;
    for (const auto& th : rr.theta_batch) res.arx.regressors += static_cast<int>(th.size());
    res.arx.rows = identification.samples() - rr.transient;
    res.arx.rank = res.arx.regressors;
    res.arx.offset = rr.offset;
    res.arx.residual_covariance = rr.batch_residual_variance.asDiagonal();
    res.modes = modes(res.model);
    t = Clock::now();
    validate_identified(&res, validation, options.validation, prior, prior_controller, cancel);
    res.timings_ms["validation"] = ms_since(t);
    res.status = Status::kSuccess;
  } catch (const Cancelled&) {
    res.status = Status::kCancelled;
    res.message = "cancelled";
  }
  res.timings_ms["total"] = ms_since(t_start);
  return out;
}

}  // namespace loopid

namespace loopid {

ParameterChange detect_parameter_change(const Dataset& data, const RecursiveOptions& options,
                                        const RecursiveResult& fitted, int candidates, Eigen::Index min_segment,
                                        double significance) {
  LOOPID_THROW_UNLESS(fitted.status == Status::kSuccess, "the recursive fit did not succeed");
  ParameterChange out;
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index N = data.samples();
  const Dataset d = options.detrend ? detrend(data) : data;
  const std::vector<Eigen::MatrixXd> full =
      matchable_observable_regressors(d.u, d.y, fitted.observability_indices, fitted.alpha_poles, options.detrend);
  const Eigen::Index start = fitted.transient;
  std::vector<Eigen::MatrixXd> X(static_cast<std::size_t>(q));
  int dof = 0;
  for (int i = 0; i < q; ++i) {
    const Eigen::MatrixXd& F = full[static_cast<std::size_t>(i)];
    const std::vector<Eigen::Index> kept = free_rows(fitted.observability_indices, i, m, F.rows());
    Eigen::MatrixXd Xi(static_cast<Eigen::Index>(kept.size()), N);
    for (std::size_t r = 0; r < kept.size(); ++r) Xi.row(static_cast<Eigen::Index>(r)) = F.row(kept[r]);
    dof += static_cast<int>(kept.size());
    X[static_cast<std::size_t>(i)] = std::move(Xi);
  }
  out.dof = dof;
  const Eigen::Index rows = N - start;
  Eigen::Index min_seg = min_segment > 0 ? min_segment : std::max<Eigen::Index>(10 * dof, rows / 10);
  if (2 * min_seg >= rows) return out;
  // Prefix Gram matrices at the candidate splits.
  std::vector<Eigen::Index> splits;
  for (int c = 0; c < candidates; ++c) {
    const Eigen::Index s = start + min_seg + (rows - 2 * min_seg) * c / std::max(1, candidates - 1);
    if (splits.empty() || s != splits.back()) splits.push_back(s);
  }
  out.candidates = static_cast<int>(splits.size());
  std::vector<double> stat(splits.size(), 0.0);
  const double Np = static_cast<double>(rows);
  for (int i = 0; i < q; ++i) {
    const Eigen::MatrixXd& Xi = X[static_cast<std::size_t>(i)];
    const Eigen::Index di = Xi.rows();
    const Eigen::RowVectorXd yi = d.y.row(i);
    auto solve = [&](const Eigen::MatrixXd& G, const Eigen::VectorXd& b) {
      Eigen::VectorXd sc = G.diagonal().cwiseSqrt();
      for (Eigen::Index j = 0; j < sc.size(); ++j)
        if (!(sc(j) > 0)) sc(j) = 1.0;
      const Eigen::MatrixXd Gs = sc.cwiseInverse().asDiagonal() * G * sc.cwiseInverse().asDiagonal();
      Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(Gs);
      cod.setThreshold(1e-12);
      return Eigen::VectorXd(sc.cwiseInverse().asDiagonal() * cod.solve(Eigen::VectorXd(sc.cwiseInverse().asDiagonal() * b)));
    };
    auto rss_of = [&](const Eigen::MatrixXd& G, const Eigen::VectorXd& b, double yy) {
      const Eigen::VectorXd th = solve(G, b);
      return std::max(yy - b.dot(th), 1e-300 * std::max(yy, 1.0));
    };
    Eigen::MatrixXd G_total = Eigen::MatrixXd::Zero(di, di);
    Eigen::VectorXd b_total = Eigen::VectorXd::Zero(di);
    double yy_total = 0.0;
    std::vector<Eigen::MatrixXd> G_pre;
    std::vector<Eigen::VectorXd> b_pre;
    std::vector<double> yy_pre;
    std::size_t next = 0;
    for (Eigen::Index k = start; k < N; ++k) {
      while (next < splits.size() && splits[next] == k) {
        G_pre.push_back(G_total);
        b_pre.push_back(b_total);
        yy_pre.push_back(yy_total);
        ++next;
      }
      const auto x = Xi.col(k);
      G_total.noalias() += x * x.transpose();
      b_total.noalias() += x * yi(k);
      yy_total += yi(k) * yi(k);
    }
    const double rss1 = rss_of(G_total, b_total, yy_total);
    // The fixed-α predictor is not the optimal one, so the residuals may be
    // coloured: the effective number of independent samples is N'/τ with
    // τ = 1 + 2 Σ ρ_k the integrated autocorrelation time of the single-fit
    // residual (initial positive sequence, lags up to 100).
    const Eigen::VectorXd th1 = solve(G_total, b_total);
    const Eigen::VectorXd e = yi.segment(start, rows).transpose() - Xi.rightCols(rows).transpose() * th1;
    const double e0 = e.squaredNorm();
    double tau = 1.0;
    for (Eigen::Index lag = 1; lag <= std::min<Eigen::Index>(100, rows / 10) && e0 > 0; ++lag) {
      const double rho = e.head(rows - lag).dot(e.tail(rows - lag)) / e0;
      if (rho <= 0) break;
      tau += 2.0 * rho;
    }
    out.correlation_time = std::max(out.correlation_time, tau);
    for (std::size_t c = 0; c < splits.size(); ++c) {
      const double r2 = rss_of(G_pre[c], b_pre[c], yy_pre[c]) +
                        rss_of(G_total - G_pre[c], b_total - b_pre[c], yy_total - yy_pre[c]);
      stat[c] += (Np / tau) * (std::log(rss1) - std::log(std::max(r2, 1e-300)));
    }
  }
  std::size_t best = 0;
  for (std::size_t c = 1; c < splits.size(); ++c)
    if (stat[c] > stat[best]) best = c;
  out.change_sample = splits[best];
  out.change_time_s = data.t0 + static_cast<double>(out.change_sample) * data.dt;
  out.statistic = stat[best];
  out.p_value = std::min(1.0, chi_square_survival(std::max(0.0, out.statistic), dof) * static_cast<double>(splits.size()));
  out.detected = out.p_value < significance;
  // Models of the two segments (the options with the same indices and α).
  RecursiveOptions seg = options;
  seg.observability_indices = fitted.observability_indices;
  seg.alpha_poles = fitted.alpha_poles;
  seg.memory = std::numeric_limits<double>::infinity();
  seg.transient = static_cast<int>(std::min<Eigen::Index>(fitted.transient, min_seg / 4));
  const RecursiveResult a = recursive_estimate(data.segment(0, out.change_sample), seg);
  const RecursiveResult b = recursive_estimate(data.segment(out.change_sample, N - out.change_sample), seg);
  if (a.status == Status::kSuccess && b.status == Status::kSuccess) {
    out.before = a.model;
    out.after = b.model;
    Eigen::FullPivLU<Eigen::MatrixXd> la(Eigen::MatrixXd::Identity(a.model.order(), a.model.order()) - a.model.A),
        lb(Eigen::MatrixXd::Identity(b.model.order(), b.model.order()) - b.model.A);
    if (la.isInvertible() && lb.isInvertible()) {
      const Eigen::MatrixXd ga = a.model.C * la.solve(a.model.B), gb = b.model.C * lb.solve(b.model.B);
      out.gain_ratio.resize(q, m);
      for (int i = 0; i < q; ++i)
        for (int j = 0; j < m; ++j)
          out.gain_ratio(i, j) = std::abs(ga(i, j)) > 1e-12 * ga.norm() ? gb(i, j) / ga(i, j)
                                                                        : std::numeric_limits<double>::quiet_NaN();
    }
  }
  return out;
}

}  // namespace loopid
