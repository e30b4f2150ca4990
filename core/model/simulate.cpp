#include "core/model/simulate.hpp"


#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <utility>

#include "core/model/pivoted_qr.hpp"
#include "core/model/status.hpp"

namespace loopid {

namespace {

using ConstRef = Eigen::Ref<const Eigen::MatrixXd>;
using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// A free response C·Acl^k counts as decayed once every column has stayed at
/// or below this fraction of its own peak for a whole window of samples.
constexpr double kDecayTolerance = 1e-13;

Eigen::VectorXd initial(const Eigen::VectorXd& x0, Eigen::Index n) {
  if (x0.size() == 0) return Eigen::VectorXd::Zero(n);
  LOOPID_THROW_UNLESS(x0.size() == n, "x0 has " + std::to_string(x0.size()) + " entries, expected " + std::to_string(n));
  return x0;
}

// Least squares min ‖Phi x − rhs‖ with the columns of Phi scaled to unit norm
// (conditioning) and a rank-revealing QR (polling `cancel`); zero when
// anything is non-finite (diverging free runs).
Eigen::VectorXd scaled_least_squares(const Eigen::MatrixXd& Phi, const Eigen::VectorXd& rhs,
                                     const CancelToken* cancel) {
  const Eigen::Index n = Phi.cols();
  if (!Phi.allFinite() || !rhs.allFinite()) return Eigen::VectorXd::Zero(n);
  Eigen::VectorXd s = Phi.colwise().norm().transpose();
  for (Eigen::Index j = 0; j < n; ++j)
    if (!(s(j) > 0)) s(j) = 1.0;
  const Eigen::MatrixXd Ps = Phi * s.cwiseInverse().asDiagonal();
  CancellableQR qr(Ps, cancel);
  qr.setThreshold(1e-10);
  const Eigen::VectorXd x = qr.solve(rhs);
  return s.cwiseInverse().asDiagonal() * x;
}

// Least squares x0 for a response affine in x0: signal(x0) = base + Σ x0_j free_j,
// over the first base.cols() samples of target (the free responses have as many).
Eigen::VectorXd fit_x0(const Eigen::MatrixXd& target, const Eigen::MatrixXd& base,
                       const std::vector<Eigen::MatrixXd>& free_responses, const CancelToken* cancel) {
  const Eigen::Index n = static_cast<Eigen::Index>(free_responses.size());
  if (n == 0) return Eigen::VectorXd();
  const Eigen::Index rows = base.rows(), len = base.size();
  Eigen::MatrixXd Phi(len, n);
  for (Eigen::Index j = 0; j < n; ++j) Phi.col(j) = free_responses[j].reshaped();
  const Eigen::VectorXd rhs = (target.topLeftCorner(rows, base.cols()) - base).reshaped();
  return scaled_least_squares(Phi, rhs, cancel);
}

double spectral_radius(const Eigen::MatrixXd& A) {
  if (A.size() == 0) return 0.0;
  if (!A.allFinite()) return std::numeric_limits<double>::infinity();
  return A.eigenvalues().cwiseAbs().maxCoeff();
}

/// The regressor of the x0 least squares for a response whose dependence on
/// x0 is C·Acl^k·x0: row k·q + i is row i of C·Acl^k (the layout of
/// free_responses(Acl, C, K) reshaped column by column), for k < K.
/// With ρ(Acl) < 1 the rows stop once every column has stayed below
/// kDecayTolerance of its peak for max(n, 1) consecutive samples (the columns
/// obey the order-n recursion of the characteristic polynomial, so n negligible
/// samples in a row bound all later ones); the rows after that change the
/// least squares by less than rounding. Otherwise (unstable or marginal Acl,
/// or no decay within N samples) all N samples are kept, as the full least
/// squares does. Cost O(K·q·n²), memory O(K·q·n).
Eigen::MatrixXd decaying_regressor(const Eigen::MatrixXd& Acl, const Eigen::MatrixXd& C, Eigen::Index N,
                                   Eigen::Index* K, const CancelToken* cancel) {
  const Eigen::Index n = Acl.rows(), q = C.rows();
  CancelPoller poller(cancel, "initial-state regressor");
  // Apart from a caller's stability test: each is an eigenvalue computation.
  poller.poll();
  CancelStride stride(poller, static_cast<double>(q * n * (n + 2)));
  const bool may_truncate = spectral_radius(Acl) < 1.0;
  const Eigen::Index window = std::max<Eigen::Index>(n, 1);
  Eigen::Index cap = may_truncate ? std::min<Eigen::Index>(N, 1024) : N;
  RowMajor rows(q * cap, n);
  Eigen::MatrixXd P = C, next(q, n);  // C·Acl^k
  Eigen::VectorXd peak = Eigen::VectorXd::Zero(n);
  Eigen::Index quiet = 0, k = 0;
  for (; k < N; ++k) {
    stride.at(k);
    if (k == cap) {
      cap = std::min<Eigen::Index>(N, 2 * cap);
      rows.conservativeResize(q * cap, n);
    }
    rows.middleRows(k * q, q) = P;
    if (may_truncate) {
      bool all_quiet = true;
      for (Eigen::Index j = 0; j < n; ++j) {
        const double c = P.col(j).norm();
        peak(j) = std::max(peak(j), c);
        if (!(c <= kDecayTolerance * peak(j))) all_quiet = false;
      }
      quiet = all_quiet ? quiet + 1 : 0;
      if (quiet >= window) {
        ++k;
        break;
      }
    }
    next.noalias() = P * Acl;
    P.swap(next);
  }
  *K = k;
  return Eigen::MatrixXd(rows.topRows(q * k));
}

/// Free run (y_meas == nullptr) or one-step predictor of `model` over the
/// samples of u; x0 empty = zero. One pass, no allocation per sample:
/// [ŷ; x+] = [C D; A B] [x; u], or for the predictor
/// [ŷ; x+] = [C D 0; A−KC B−KD K] [x; u; y].
Eigen::MatrixXd run_linear(const StateSpace& model, const ConstRef& u, const ConstRef* y_meas,
                           const Eigen::VectorXd& x0, const CancelToken* cancel) {
  const Eigen::Index n = model.order(), m = model.num_inputs(), q = model.num_outputs(), N = u.cols();
  LOOPID_THROW_UNLESS(u.rows() == m,
                      "u has " + std::to_string(u.rows()) + " rows, the model " + std::to_string(m) + " inputs");
  const bool pred = y_meas != nullptr;
  if (pred) LOOPID_THROW_UNLESS(y_meas->cols() == N && y_meas->rows() == q, "u and y lengths differ");
  const Eigen::Index w = n + m + (pred ? q : 0);
  // Row-major [C D (0); A B (K)] so each output is one contiguous dot product.
  RowMajor M = RowMajor::Zero(q + n, w);
  M.block(0, 0, q, n) = model.C;
  M.block(0, n, q, m) = model.D;
  if (pred) {
    M.block(q, 0, n, n) = model.A - model.K * model.C;
    M.block(q, n, n, m) = model.B - model.K * model.D;
    M.block(q, n + m, n, q) = model.K;
  } else {
    M.block(q, 0, n, n) = model.A;
    M.block(q, n, n, m) = model.B;
  }
  Eigen::MatrixXd out(q, N);
  std::vector<double> z(static_cast<std::size_t>(w));
  const Eigen::VectorXd x_init = initial(x0, n);
  for (Eigen::Index j = 0; j < n; ++j) z[static_cast<std::size_t>(j)] = x_init(j);
  const double* Mp = M.data();
  double* zp = z.data();
  double* xn = zp;  // x+ overwrites the x part of z after all rows are formed
  std::vector<double> xnext(static_cast<std::size_t>(n));
  CancelPoller poller(cancel, pred ? "predictor" : "simulation");
  CancelStride stride(poller, static_cast<double>((q + n) * w));
  for (Eigen::Index k = 0; k < N; ++k) {
    stride.at(k);
    for (Eigen::Index j = 0; j < m; ++j) zp[n + j] = u(j, k);
    if (pred)
      for (Eigen::Index j = 0; j < q; ++j) zp[n + m + j] = (*y_meas)(j, k);
    double* yk = out.data() + k * q;
    for (Eigen::Index i = 0; i < q; ++i) {
      const double* row = Mp + i * w;
      double s = 0.0;
      for (Eigen::Index j = 0; j < n + m; ++j) s += row[j] * zp[j];
      yk[i] = s;
    }
    for (Eigen::Index i = 0; i < n; ++i) {
      const double* row = Mp + (q + i) * w;
      double s = 0.0;
      for (Eigen::Index j = 0; j < w; ++j) s += row[j] * zp[j];
      xnext[static_cast<std::size_t>(i)] = s;
    }
    std::copy(xnext.begin(), xnext.end(), xn);
  }
  return out;
}

}  // namespace

Eigen::MatrixXd simulate(const StateSpace& model, const Eigen::MatrixXd& u, const Eigen::VectorXd& x0,
                         const CancelToken* cancel) {
  return run_linear(model, u, nullptr, x0, cancel);
}

Eigen::MatrixXd predict(const StateSpace& model, const Eigen::MatrixXd& u, const Eigen::MatrixXd& y,
                        const Eigen::VectorXd& x0, const CancelToken* cancel) {
  if (!model.has_kalman_gain()) return simulate(model, u, x0, cancel);
  LOOPID_THROW_UNLESS(u.cols() == y.cols(), "u and y lengths differ");
  const ConstRef yr(y);
  return run_linear(model, u, &yr, x0, cancel);
}

double closed_loop_step_units(Eigen::Index n, Eigen::Index m, Eigen::Index q, const Controller& controller) {
  if (controller.empty()) return static_cast<double>((n + q) * (n + m));
  const double nc = controller.order();
  const double plant = static_cast<double>((n + q) * (n + m));
  if (controller.form == Controller::Form::kArx) return plant + nc * static_cast<double>(m);
  return plant + nc * (nc + static_cast<double>(m + q)) + static_cast<double>(m * (m + q));
}

ClosedLoopSignals simulate_closed_loop(const StateSpace& plant, const Controller& controller, const Eigen::MatrixXd& r,
                                       const Eigen::VectorXd& x0, const Eigen::VectorXd& xc0,
                                       const CancelToken* cancel) {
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
  // Work vectors reused across samples (no allocation per sample here).
  Eigen::VectorXd rk(m), uk(m), yk(q), Cx(q), xn(plant.order());
  CancelPoller poller(cancel, "closed-loop simulation");
  CancelStride stride(poller, closed_loop_step_units(plant.order(), m, q, controller));
  for (Eigen::Index k = 0; k < N; ++k) {
    stride.at(k);
    // u = ff + Dy (C x + D u)  =>  (I − Dy D) u = ff + Dy C x.
    rk = r.col(k);
    Cx.noalias() = plant.C * x;
    runner.feedforward_into(rk.data(), uk);
    uk.noalias() += Dy * Cx;
    if (algebraic) uk = loop.solve(uk);
    yk = Cx;
    yk.noalias() += plant.D * uk;
    out.u.col(k) = uk;
    out.y.col(k) = yk;
    runner.update(rk, yk, uk);
    xn.noalias() = plant.A * x;
    xn.noalias() += plant.B * uk;
    x.swap(xn);
    if (!(x.cwiseAbs().maxCoeff() < limit)) {
      out.diverged = true;
      out.y.rightCols(N - k - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
      out.u.rightCols(N - k - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
      break;
    }
  }
  return out;
}

std::vector<Eigen::MatrixXd> free_responses(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, Eigen::Index samples,
                                            const CancelToken* cancel) {
  const Eigen::Index n = A.rows(), q = C.rows();
  std::vector<Eigen::MatrixXd> free(n, Eigen::MatrixXd(C.rows(), samples));
  Eigen::MatrixXd X = Eigen::MatrixXd::Identity(n, n);  // A^k
  Eigen::MatrixXd CX(C.rows(), n), next(n, n);
  CancelPoller poller(cancel, "free responses");
  // Column blocks of A·A^k, a multiple of 8 wide, the remainder joined to the
  // last block (no block narrower than 8, which Eigen would evaluate as a
  // matrix-vector product): every column is still the same blocked dot
  // products (tests/test_core_cancel.cpp compares with the whole product).
  const double column_units = static_cast<double>(n * n);
  const Eigen::Index width =
      std::max<Eigen::Index>(8, (CancelPoller::steps_per_interval(column_units) - 7) / 8 * 8);
  for (Eigen::Index k = 0; k < samples; ++k) {
    poller.work(static_cast<double>(q * n * (n + 1)));
    CX.noalias() = C * X;
    for (Eigen::Index j = 0; j < n; ++j) free[j].col(k) = CX.col(j);
    for (Eigen::Index j0 = 0; j0 < n;) {
      Eigen::Index cols = std::min(width, n - j0);
      if (n - j0 - cols < 8) cols = n - j0;
      poller.work(column_units * static_cast<double>(cols));
      if (cols == n) next.noalias() = A * X;
      else next.middleCols(j0, cols).noalias() = A * X.middleCols(j0, cols);
      j0 += cols;
    }
    X.swap(next);
  }
  return free;
}

Eigen::Index initial_state_samples(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, Eigen::Index samples,
                                   const CancelToken* cancel) {
  Eigen::Index K = 0;
  decaying_regressor(A, C, samples, &K, cancel);
  return K;
}

Eigen::VectorXd estimate_initial_state(const StateSpace& model, const Eigen::MatrixXd& u, const Eigen::MatrixXd& y,
                                       const CancelToken* cancel) {
  const Eigen::Index n = model.order();
  if (n == 0) return Eigen::VectorXd();
  LOOPID_THROW_UNLESS(y.rows() == model.num_outputs() && y.cols() == u.cols(), "u and y lengths differ");
  Eigen::Index K = 0;
  const Eigen::MatrixXd Phi = decaying_regressor(model.A, model.C, u.cols(), &K, cancel);
  // The response without x0 over the same K samples (one pass over them).
  const Eigen::MatrixXd base = run_linear(model, u.leftCols(K), nullptr, Eigen::VectorXd(), cancel);
  return scaled_least_squares(Phi, (y.leftCols(K) - base).reshaped(), cancel);
}

Eigen::VectorXd estimate_initial_state_predictor(const StateSpace& model, const Eigen::MatrixXd& u,
                                                 const Eigen::MatrixXd& y, const CancelToken* cancel) {
  if (!model.has_kalman_gain()) return estimate_initial_state(model, u, y, cancel);
  const Eigen::Index n = model.order();
  if (n == 0) return Eigen::VectorXd();
  LOOPID_THROW_UNLESS(y.rows() == model.num_outputs() && y.cols() == u.cols(), "u and y lengths differ");
  Eigen::Index K = 0;
  const Eigen::MatrixXd Phi = decaying_regressor(model.A - model.K * model.C, model.C, u.cols(), &K, cancel);
  const ConstRef yk = y.leftCols(K);
  const Eigen::MatrixXd base = run_linear(model, u.leftCols(K), &yk, Eigen::VectorXd(), cancel);
  return scaled_least_squares(Phi, (y.leftCols(K) - base).reshaped(), cancel);
}

namespace {

// Every column block (one sample of one free response) has stayed below
// kDecayTolerance of that response's peak over the last `window` samples.
bool responses_decayed(const std::vector<Eigen::MatrixXd>& free, Eigen::Index window) {
  for (const Eigen::MatrixXd& z : free) {
    const Eigen::Index L = z.cols();
    if (L < 2 * window || !z.allFinite()) return false;
    const Eigen::RowVectorXd norms = z.colwise().norm();
    const double peak = norms.maxCoeff();
    if (!(norms.tail(window).maxCoeff() <= kDecayTolerance * peak)) return false;
  }
  return true;
}

double row_rms_deviation(const Eigen::MatrixXd& x, Eigen::Index i) {
  const Eigen::Index N = x.cols();
  if (N == 0) return 0.0;
  double mean = 0.0;
  for (Eigen::Index k = 0; k < N; ++k) mean += x(i, k);
  mean /= static_cast<double>(N);
  double ss = 0.0;
  for (Eigen::Index k = 0; k < N; ++k) ss += (x(i, k) - mean) * (x(i, k) - mean);
  return std::sqrt(ss / static_cast<double>(N));
}

}  // namespace

Eigen::VectorXd estimate_initial_state_closed_loop(const StateSpace& plant, const Controller& controller,
                                                   const Eigen::MatrixXd& r, const Eigen::MatrixXd& y,
                                                   const Eigen::MatrixXd& u, double input_weight,
                                                   const CancelToken* cancel) {
  const Eigen::Index n = plant.order(), N = r.cols();
  const int q = plant.num_outputs(), m = plant.num_inputs();
  const bool use_u = input_weight > 0 && u.rows() == m && u.cols() == N;
  LOOPID_THROW_UNLESS(y.rows() == q && y.cols() == N, "r and y lengths differ");
  // Per-channel scaling so outputs and inputs count alike.
  Eigen::VectorXd sy(q), su(m);
  for (int i = 0; i < q; ++i) {
    const double s = row_rms_deviation(y, i);
    sy(i) = s > 0 ? 1.0 / s : 1.0;
  }
  for (int i = 0; i < m; ++i) {
    const double s = use_u ? row_rms_deviation(u, i) : 1.0;
    su(i) = s > 0 ? input_weight / s : 1.0;
  }
  auto stack = [&](const ClosedLoopSignals& s) {
    Eigen::MatrixXd z(use_u ? q + m : q, s.y.cols());
    z.topRows(q) = sy.asDiagonal() * s.y;
    if (use_u) z.bottomRows(m) = su.asDiagonal() * s.u;
    return z;
  };
  const Eigen::Index nc = controller.form == Controller::Form::kStateSpace ? controller.order() : 0;
  if (n + nc == 0) return Eigen::VectorXd();
  // Free responses of the loop (r = 0) from each unit initial state. When the
  // loop is stable they decay, and the samples after that carry no
  // information on the initial state: simulate a prefix, and lengthen it
  // (×4) until the responses have decayed over a window as long as the loop's
  // state (plant plus controller state or ARX history), or the record ends.
  const Eigen::Index window = std::max<Eigen::Index>(1, n + controller.order());
  Eigen::Index L = std::min<Eigen::Index>(N, std::max<Eigen::Index>(256, 8 * window));
  std::vector<Eigen::MatrixXd> free;
  while (true) {
    free.clear();
    const Eigen::MatrixXd zero_r = Eigen::MatrixXd::Zero(m, L);
    for (Eigen::Index j = 0; j < n + nc; ++j) {
      const Eigen::VectorXd e = Eigen::VectorXd::Unit(n + nc, j);
      free.push_back(stack(simulate_closed_loop(plant, controller, zero_r, e.head(n),
                                                nc > 0 ? Eigen::VectorXd(e.tail(nc)) : Eigen::VectorXd(), cancel)));
    }
    if (L == N || responses_decayed(free, window)) break;
    L = std::min<Eigen::Index>(N, 4 * L);
  }
  Eigen::MatrixXd target(use_u ? q + m : q, L);
  target.topRows(q) = sy.asDiagonal() * y.leftCols(L);
  if (use_u) target.bottomRows(m) = su.asDiagonal() * u.leftCols(L);
  const Eigen::MatrixXd base =
      stack(simulate_closed_loop(plant, controller, r.leftCols(L), Eigen::VectorXd(), Eigen::VectorXd(), cancel));
  return fit_x0(target, base, free, cancel);
}

std::vector<Eigen::MatrixXd> step_response(const StateSpace& model, int steps, const CancelToken* cancel) {
  std::vector<Eigen::MatrixXd> out;
  for (int j = 0; j < model.num_inputs(); ++j) {
    Eigen::MatrixXd u = Eigen::MatrixXd::Zero(model.num_inputs(), steps);
    u.row(j).setOnes();
    out.push_back(simulate(model, u, Eigen::VectorXd(), cancel));
  }
  return out;
}

std::vector<Eigen::MatrixXd> closed_loop_step_response(const StateSpace& plant, const Controller& controller,
                                                       int steps, const CancelToken* cancel) {
  std::vector<Eigen::MatrixXd> out;
  for (int j = 0; j < plant.num_inputs(); ++j) {
    Eigen::MatrixXd r = Eigen::MatrixXd::Zero(plant.num_inputs(), steps);
    r.row(j).setOnes();
    out.push_back(simulate_closed_loop(plant, controller, r, Eigen::VectorXd(), Eigen::VectorXd(), cancel).y);
  }
  return out;
}

}  // namespace loopid
