// The passes of the prediction-error refinement without the Jacobian: the
// cost by blocks of samples and the adjoint gradient (core/okid/pem_passes.hpp),
// and the public prediction_cost and prediction_cost_gradient (core/okid/pem.hpp).

#include <algorithm>
#include <cmath>
#include <limits>
#include <type_traits>

#include "core/okid/pem.hpp"
#include "core/okid/pem_passes.hpp"

namespace loopid {
namespace pem_detail {

Eigen::VectorXd pack(const StateSpace& s, const Eigen::VectorXd& x0, const Layout& l) {
  Eigen::VectorXd t(l.total);
  t.segment(l.a, l.n * l.n) = s.A.reshaped();
  t.segment(l.b, l.n * l.m) = s.B.reshaped();
  t.segment(l.c, l.q * l.n) = s.C.reshaped();
  t.segment(l.k, l.n * l.q) = s.K.reshaped();
  if (l.with_d()) t.segment(l.d, l.q * l.m) = s.D.reshaped();
  t.segment(l.x0, l.n) = x0;
  return t;
}

void unpack(const Eigen::VectorXd& t, const Layout& l, StateSpace* s, Eigen::VectorXd* x0) {
  s->A = t.segment(l.a, l.n * l.n).reshaped(l.n, l.n);
  s->B = t.segment(l.b, l.n * l.m).reshaped(l.n, l.m);
  s->C = t.segment(l.c, l.q * l.n).reshaped(l.q, l.n);
  s->K = t.segment(l.k, l.n * l.q).reshaped(l.n, l.q);
  if (l.with_d()) s->D = t.segment(l.d, l.q * l.m).reshaped(l.q, l.m);
  *x0 = t.segment(l.x0, l.n);
}

double predictor_radius(const StateSpace& s) {
  const Eigen::MatrixXd Abar = s.A - s.K * s.C;
  if (!Abar.allFinite()) return std::numeric_limits<double>::infinity();
  return Eigen::EigenSolver<Eigen::MatrixXd>(Abar, false).eigenvalues().cwiseAbs().maxCoeff();
}

/// The first `count` samples as deviation signals (the operating point removed).
Dataset head(const Dataset& data, Eigen::Index count, const DetrendInfo* op) {
  Dataset d;
  d.dt = data.dt;
  d.u = data.u.leftCols(count);
  d.y = data.y.leftCols(count);
  if (op != nullptr) {
    if (op->u_mean.size() == d.u.rows()) d.u.colwise() -= op->u_mean;
    if (op->y_mean.size() == d.y.rows()) d.y.colwise() -= op->y_mean;
  }
  return d;
}

Eigen::VectorXd output_weights(const StateSpace& s, const Dataset& d, Eigen::Index N, const CancelToken* cancel) {
  Eigen::VectorXd w = Eigen::VectorXd::Ones(s.num_outputs());
  Eigen::VectorXd x = Eigen::VectorXd::Zero(s.order()), ss = Eigen::VectorXd::Zero(s.num_outputs()), e;
  CancelPoller poller(cancel, "output weights");
  CancelStride stride(poller, static_cast<double>((s.order() + s.num_outputs()) *
                                                  (s.order() + s.num_inputs() + s.num_outputs())));
  for (Eigen::Index k = 0; k < N; ++k) {
    stride.at(k);
    e = d.y.col(k) - s.C * x - s.D * d.u.col(k);
    if (4 * k >= N) ss += e.cwiseAbs2();
    x = s.A * x + s.B * d.u.col(k) + s.K * e;
  }
  const double tail = static_cast<double>(N - (N + 3) / 4);
  for (Eigen::Index i = 0; i < w.size(); ++i) {
    const double rms = std::sqrt(ss(i) / tail);
    if (rms > 0 && std::isfinite(rms)) w(i) = 1.0 / rms;
  }
  return w;
}

namespace {

/// Calls f(std::integral_constant<int, N>{}) with N = n for n ≤ 8 (the
/// block kernels then keep the state in registers, the n × n product
/// unrolled) and N = Eigen::Dynamic for larger orders.
template <class F>
void with_order(Eigen::Index n, F&& f) {
  switch (n) {
    case 1: return f(std::integral_constant<int, 1>{});
    case 2: return f(std::integral_constant<int, 2>{});
    case 3: return f(std::integral_constant<int, 3>{});
    case 4: return f(std::integral_constant<int, 4>{});
    case 5: return f(std::integral_constant<int, 5>{});
    case 6: return f(std::integral_constant<int, 6>{});
    case 7: return f(std::integral_constant<int, 7>{});
    case 8: return f(std::integral_constant<int, 8>{});
    default: return f(std::integral_constant<int, Eigen::Dynamic>{});
  }
}

/// The innovations predictor in predictor form, x̂(k+1) = Ā x̂(k) + B̄ u(k) +
/// K y(k) with Ā = A − K C, B̄ = B − K D, over a block of samples at a time,
/// one sample after the other with the input and error terms fused into the
/// state update (as matrix products their inner dimension m, q or n is so
/// small that packing costs more than the arithmetic). The operating point
/// is removed on the fly.
class BlockPredictor {
 public:
  BlockPredictor(const StateSpace& s, const DetrendInfo* op)
      : Abar(s.A - s.K * s.C), Bbar(s.B - s.K * s.D), Ct(s.C.transpose()), D(s.D), K(s.K) {
    const Eigen::Index m = s.num_inputs(), q = s.num_outputs();
    um = op != nullptr && op->u_mean.size() == m ? op->u_mean : Eigen::VectorXd::Zero(m);
    ym = op != nullptr && op->y_mean.size() == q ? op->y_mean : Eigen::VectorXd::Zero(q);
  }
  /// The work units (CancelPoller) of `run` over L samples.
  double units(Eigen::Index L) const {
    const Eigen::Index n = Abar.rows(), m = Bbar.cols(), q = K.cols();
    return static_cast<double>(L * (n * (n + m + 2 * q) + q * (m + 1) + m + q));
  }
  /// Samples [k0, k0 + L) of `data`: du, dy, the states X from *x (left at
  /// the state after the block) and the errors E.
  void run(const Dataset& data, Eigen::Index k0, Eigen::Index L, Eigen::VectorXd* x) {
    du = data.u.middleCols(k0, L).colwise() - um;
    dy = data.y.middleCols(k0, L).colwise() - ym;
    with_order(Abar.rows(), [&](auto order) { run_block<decltype(order)::value>(x); });
  }
  const Eigen::MatrixXd Abar, Bbar, Ct, D, K;
  Eigen::VectorXd um, ym;
  Eigen::MatrixXd du, dy, X, E;

 private:
  template <int N>
  void run_block(Eigen::VectorXd* x) {
    using Vec = Eigen::Matrix<double, N, 1>;
    const Eigen::Matrix<double, N, N> Af = Abar;
    const Eigen::Index n = Abar.rows(), L = du.cols(), m = du.rows(), q = dy.rows();
    X.resize(n, L);
    E.resize(q, L);
    Vec xf = *x;
    for (Eigen::Index k = 0; k < L; ++k) {
      Eigen::Map<Vec>(X.col(k).data(), n) = xf;
      Vec xn = Af * xf;
      for (Eigen::Index j = 0; j < m; ++j) xn += du(j, k) * Eigen::Map<const Vec>(Bbar.col(j).data(), n);
      for (Eigen::Index i = 0; i < q; ++i) {
        const double yi = dy(i, k);
        xn += yi * Eigen::Map<const Vec>(K.col(i).data(), n);
        double ei = yi - Eigen::Map<const Vec>(Ct.col(i).data(), n).dot(xf);
        for (Eigen::Index j = 0; j < m; ++j) ei -= D(i, j) * du(j, k);
        E(i, k) = ei;
      }
      xf = xn;
    }
    *x = xf;
  }
};

/// The backward recursion of adjoint_pass over one block, from its last
/// sample to its first: Λ(:, k) = λ(k+1), M(:, k) = μ(k) = W² e(k) + Kᵀ λ(k+1),
/// λ(k) = Āᵀ λ(k+1) − Cᵀ W² e(k); `lam` enters as λ after the block and
/// leaves as λ at its first sample. N: the order (with_order).
template <int N>
void adjoint_block(const Eigen::MatrixXd& AbarT, const Eigen::MatrixXd& Ct, const Eigen::MatrixXd& K,
                   const Eigen::VectorXd& w2, const Eigen::MatrixXd& E, Eigen::VectorXd* lam, Eigen::MatrixXd* Lam,
                   Eigen::MatrixXd* M) {
  using Vec = Eigen::Matrix<double, N, 1>;
  const Eigen::Index n = AbarT.rows(), q = E.rows(), L = E.cols();
  const Eigen::Matrix<double, N, N> At = AbarT;
  Lam->resize(n, L);
  M->resize(q, L);
  Vec l = *lam;
  for (Eigen::Index k = L - 1; k >= 0; --k) {
    Eigen::Map<Vec>(Lam->col(k).data(), n) = l;
    Vec next = At * l;
    for (Eigen::Index i = 0; i < q; ++i) {
      const double we = w2(i) * E(i, k);
      (*M)(i, k) = we + Eigen::Map<const Vec>(K.col(i).data(), n).dot(l);
      next -= we * Eigen::Map<const Vec>(Ct.col(i).data(), n);
    }
    l = next;
  }
  *lam = l;
}

}  // namespace

/// The cost of predictor_pass without the Jacobian, over blocks of samples
/// (BlockPredictor), from x̂(0) = x0; the operating point `op` is removed
/// on the fly. Samples [begin, begin + count) of `data` (count < 0: to the end).
double cost_pass(const StateSpace& s, const Eigen::VectorXd& x0, const Dataset& data, const Eigen::VectorXd& w,
                 const DetrendInfo* op, const CancelToken* cancel, Eigen::Index begin, Eigen::Index count,
                 Eigen::Index transient) {
  const Eigen::Index N = count < 0 ? data.samples() - begin : count, q = s.num_outputs();
  constexpr Eigen::Index kBlock = 4096;
  BlockPredictor bp(s, op);
  Eigen::VectorXd x = x0.size() == s.order() ? x0 : Eigen::VectorXd(Eigen::VectorXd::Zero(s.order()));
  double cost = 0.0;
  CancelPoller poller(cancel, "prediction cost");
  for (Eigen::Index k0 = 0; k0 < N; k0 += kBlock) {
    const Eigen::Index L = std::min(kBlock, N - k0);
    poller.work(bp.units(L));
    bp.run(data, begin + k0, L, &x);
    const Eigen::Index skip = std::clamp<Eigen::Index>(transient - k0, 0, L);
    cost += (w.asDiagonal() * bp.E.rightCols(L - skip)).squaredNorm();
    if (!std::isfinite(cost)) return std::numeric_limits<double>::infinity();
  }
  return cost / static_cast<double>(std::max<Eigen::Index>(1, N - transient) * q);
}

/// Cost and gradient over samples [begin, begin + count) of `data`, predicted
/// from x̂ = 0, by the adjoint of the innovations predictor. With
/// V = ½ Σ_k ‖W e(k)‖², x̂(k+1) = A x̂(k) + B u(k) + K e(k),
/// e(k) = y(k) − C x̂(k) − D u(k), the multipliers run backwards from λ(N) = 0:
///   μ(k) = W² e(k) + Kᵀ λ(k+1),   λ(k) = Aᵀ λ(k+1) − Cᵀ μ(k) = Āᵀ λ(k+1) − Cᵀ W² e(k),
/// and ∂V/∂A = Σ λ(k+1) x̂(k)ᵀ, ∂V/∂B = Σ λ(k+1) u(k)ᵀ, ∂V/∂K = Σ λ(k+1) e(k)ᵀ,
/// ∂V/∂C = −Σ μ(k) x̂(k)ᵀ, ∂V/∂D = −Σ μ(k) u(k)ᵀ: the entries of θ before x̂(0)
/// of predictor_pass's gradient, at O(n²) per sample instead of O(n·P). The
/// forward pass keeps the state at the start of each block of samples only;
/// the backward pass recomputes a block's states from it. `gradient` gets
/// the sum over the samples (layout.x0 entries); returns the cost as
/// cost_pass does (the mean of ‖W e‖² over samples and outputs).
double adjoint_pass(const StateSpace& s, const Dataset& data, const Eigen::VectorXd& w, const DetrendInfo* op,
                    const Layout& layout, Eigen::Index begin, Eigen::Index count, Eigen::VectorXd* gradient,
                    const CancelToken* cancel, const Eigen::VectorXd& x_start, Eigen::Index transient) {
  const Eigen::Index N = count, n = s.order(), q = s.num_outputs(), m = s.num_inputs();
  BlockPredictor bp(s, op);
  const Eigen::MatrixXd AbarT = bp.Abar.transpose();
  const Eigen::VectorXd w2 = w.cwiseAbs2();
  constexpr Eigen::Index kBlock = 4096;
  const Eigen::Index blocks = (N + kBlock - 1) / kBlock;
  Eigen::MatrixXd starts(n, std::max<Eigen::Index>(1, blocks));
  Eigen::MatrixXd Lam, M, Z;
  const Eigen::MatrixXd &X = bp.X, &E = bp.E, &du = bp.du;
  Eigen::VectorXd x(n), lam = Eigen::VectorXd::Zero(n);
  // Block b from its first state.
  auto block = [&](Eigen::Index b) {
    const Eigen::Index k0 = b * kBlock;
    x = starts.col(b);
    bp.run(data, begin + k0, std::min(kBlock, N - k0), &x);
  };
  double cost = 0.0;
  if (x_start.size() == n) starts.col(0) = x_start;
  else starts.col(0).setZero();
  CancelPoller poller(cancel, "adjoint gradient");
  auto block_units = [&](Eigen::Index b) { return bp.units(std::min(kBlock, N - b * kBlock)); };
  for (Eigen::Index b = 0; b < blocks; ++b) {
    poller.work(block_units(b));
    block(b);
    const Eigen::Index skip = std::clamp<Eigen::Index>(transient - b * kBlock, 0, E.cols());
    cost += (w.asDiagonal() * E.rightCols(E.cols() - skip)).squaredNorm();
    if (!std::isfinite(cost)) return std::numeric_limits<double>::infinity();
    if (b + 1 < blocks) starts.col(b + 1) = x;
  }
  // [∂A ∂B ∂K] = Σ λ(k+1) [x̂; u; e]ᵀ and [∂C ∂D] = −Σ μ(k) [x̂; u]ᵀ, one
  // matrix product each per block.
  Eigen::MatrixXd gABK = Eigen::MatrixXd::Zero(n, n + m + q), gCD = Eigen::MatrixXd::Zero(q, n + m);
  for (Eigen::Index b = blocks - 1; b >= 0; --b) {
    // The block again, its backward recursion and the two gradient products.
    poller.work(block_units(b) + static_cast<double>(std::min(kBlock, N - b * kBlock) * (n + q) * (2 * n + m + q)));
    block(b);
    // The errors of the warm-up samples are not counted: no W² e there (the
    // states still carry the parameters' effect into the counted ones).
    const Eigen::Index skip = std::clamp<Eigen::Index>(transient - b * kBlock, 0, E.cols());
    Eigen::MatrixXd counted;
    if (skip > 0) {
      counted = E;
      counted.leftCols(skip).setZero();
    }
    const Eigen::MatrixXd& Ec = skip > 0 ? counted : E;
    with_order(n, [&](auto order) {
      adjoint_block<decltype(order)::value>(AbarT, bp.Ct, s.K, w2, Ec, &lam, &Lam, &M);
    });
    Z.resize(n + m + q, X.cols());
    Z.topRows(n) = X;
    Z.middleRows(n, m) = du;
    Z.bottomRows(q) = E;
    gABK.noalias() += Lam * Z.transpose();
    gCD.noalias() -= M * Z.topRows(n + m).transpose();
  }
  const Eigen::MatrixXd gA = gABK.leftCols(n), gB = gABK.middleCols(n, m), gK = gABK.rightCols(q),
                        gC = gCD.leftCols(n), gD = gCD.rightCols(m);
  gradient->resize(layout.x0);
  gradient->segment(layout.a, n * n) = gA.reshaped();
  gradient->segment(layout.b, n * m) = gB.reshaped();
  gradient->segment(layout.c, q * n) = gC.reshaped();
  gradient->segment(layout.k, n * q) = gK.reshaped();
  if (layout.with_d()) gradient->segment(layout.d, q * m) = gD.reshaped();
  return cost / static_cast<double>(std::max<Eigen::Index>(1, N - transient) * q);
}

}  // namespace pem_detail

using pem_detail::adjoint_pass;
using pem_detail::cost_pass;
using pem_detail::Layout;
using pem_detail::predictor_radius;

double prediction_cost(const StateSpace& model, const Eigen::VectorXd& x0, const Dataset& data,
                       const Eigen::VectorXd& weights, const DetrendInfo* operating_point,
                       const CancelToken* cancel) {
  if (!(predictor_radius(model) < 1.0)) return std::numeric_limits<double>::infinity();
  return cost_pass(model, x0, data, weights, operating_point, cancel);
}

double prediction_cost_gradient(const StateSpace& model, const Dataset& data, const Eigen::VectorXd& weights,
                                PredictionGradient* gradient, const DetrendInfo* operating_point) {
  const Eigen::Index n = model.order(), m = model.num_inputs(), q = model.num_outputs();
  if (!(predictor_radius(model) < 1.0)) return std::numeric_limits<double>::infinity();
  const Layout layout(n, m, q, true);
  Eigen::VectorXd g;
  const double cost = adjoint_pass(model, data, weights, operating_point, layout, 0, data.samples(), &g, nullptr);
  // adjoint_pass differentiates ½ Σ ‖W e‖²; the cost is Σ ‖W e‖² / (N q).
  g *= 2.0 / static_cast<double>(std::max<Eigen::Index>(1, data.samples()) * q);
  gradient->A = g.segment(layout.a, n * n).reshaped(n, n);
  gradient->B = g.segment(layout.b, n * m).reshaped(n, m);
  gradient->C = g.segment(layout.c, q * n).reshaped(q, n);
  gradient->K = g.segment(layout.k, n * q).reshaped(n, q);
  gradient->D = g.segment(layout.d, q * m).reshaped(q, m);
  return cost;
}

}  // namespace loopid
