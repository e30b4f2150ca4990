#include "core/okid/pem.hpp"

#include <algorithm>
#include <cmath>
#include <condition_variable>
#include <exception>
#include <limits>
#include <mutex>
#include <optional>
#include <sstream>
#include <thread>
#include <type_traits>

namespace loopid {

bool PemOptions::is_valid(std::string* why) const {
  std::ostringstream s;
  if (max_iterations < 0) s << "max_iterations must be >= 0; ";
  if (max_samples < 1) s << "max_samples must be >= 1; ";
  if (whole_record_steps < 0) s << "whole_record_steps must be >= 0; ";
  if (max_parameters < 1) s << "max_parameters must be >= 1; ";
  if (!(relative_tolerance >= 0)) s << "relative_tolerance must be >= 0; ";
  if (threads < 0) s << "threads must be >= 0; ";
  if (why) *why = s.str();
  return s.str().empty();
}

namespace {

/// Parameter vector θ = [vec A; vec B; vec C; vec K; vec D] (column-major).
struct Layout {
  Eigen::Index n, m, q, a, b, c, k, d, x0, total;
  Layout(Eigen::Index n_, Eigen::Index m_, Eigen::Index q_, bool with_d) : n(n_), m(m_), q(q_) {
    a = 0;
    b = a + n * n;
    c = b + n * m;
    k = c + q * n;
    d = k + n * q;
    x0 = d + (with_d ? q * m : 0);
    total = x0 + n;
  }
  bool with_d() const { return x0 > d; }
};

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

/// dst = Σ_j a[j] · src_j over `len` contiguous doubles, with src_j the rows
/// of `rows` (j < count, row stride `stride`) and then of `rows2` (j <
/// count2): four columns at a time accumulated in (vector) registers, one
/// store per column.
inline void combine_rows(double* dst, Eigen::Index len, const double* a, const double* rows, Eigen::Index count,
                         const double* a2, const double* rows2, Eigen::Index count2, Eigen::Index stride) {
  using Vec4 = Eigen::Matrix<double, 4, 1>;
  Eigen::Index p = 0;
  for (; p + 4 <= len; p += 4) {
    Vec4 sum = Vec4::Zero();
    for (Eigen::Index j = 0; j < count; ++j) sum.noalias() += a[j] * Eigen::Map<const Vec4>(rows + j * stride + p);
    for (Eigen::Index j = 0; j < count2; ++j) sum.noalias() += a2[j] * Eigen::Map<const Vec4>(rows2 + j * stride + p);
    Eigen::Map<Vec4>(dst + p) = sum;
  }
  for (; p < len; ++p) {
    double s0 = 0;
    for (Eigen::Index j = 0; j < count; ++j) s0 += a[j] * rows[j * stride + p];
    for (Eigen::Index j = 0; j < count2; ++j) s0 += a2[j] * rows2[j * stride + p];
    dst[p] = s0;
  }
}

/// H = Σ JᵀJ (lower triangle) and g = Σ Jᵀ(W e) over the columns of Jt
/// (one per weighted output sample), summed over fixed chunks of columns in
/// order: on a second thread while the sensitivities of later samples are
/// still being computed (`background`), or all at the end on this thread.
/// The sums are the same either way.
class ChunkedGram {
 public:
  ChunkedGram(const Eigen::MatrixXd& Jt, const Eigen::VectorXd& we, Eigen::Index chunk, bool background)
      : Jt_(Jt), we_(we), chunk_(std::max<Eigen::Index>(1, chunk)), total_(Jt.cols()) {
    H_.setZero(Jt.rows(), Jt.rows());
    g_.setZero(Jt.rows());
    if (background) worker_ = std::thread([this] { consume(); });
  }
  ChunkedGram(const ChunkedGram&) = delete;
  ChunkedGram& operator=(const ChunkedGram&) = delete;
  ~ChunkedGram() {
    if (worker_.joinable()) {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        stop_ = true;
      }
      ready_cv_.notify_one();
      worker_.join();
    }
  }
  /// Columns [0, cols) of Jt and we are final.
  void produced(Eigen::Index cols) {
    if (!worker_.joinable()) return;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      ready_ = cols;
    }
    ready_cv_.notify_one();
  }
  /// All columns final: the sums (H symmetric).
  void finish(Eigen::MatrixXd* H, Eigen::VectorXd* g) {
    if (worker_.joinable()) {
      produced(total_);
      worker_.join();
    } else {
      for (Eigen::Index b = 0; b < total_; b += chunk_) add(b, std::min(chunk_, total_ - b));
    }
    *H = H_.selfadjointView<Eigen::Lower>();
    *g = g_;
  }

 private:
  void add(Eigen::Index begin, Eigen::Index len) {
    H_.selfadjointView<Eigen::Lower>().rankUpdate(Jt_.middleCols(begin, len));
    g_.noalias() += Jt_.middleCols(begin, len) * we_.segment(begin, len);
  }
  void consume() {
    Eigen::Index done = 0;
    while (done < total_) {
      const Eigen::Index next = std::min(done + chunk_, total_);
      Eigen::Index ready = 0;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        ready_cv_.wait(lock, [&] { return stop_ || ready_ >= next; });
        if (stop_) return;
        ready = ready_;
      }
      while (done < total_ && std::min(done + chunk_, total_) <= ready) {
        const Eigen::Index len = std::min(chunk_, total_ - done);
        add(done, len);
        done += len;
      }
    }
  }

  const Eigen::MatrixXd& Jt_;
  const Eigen::VectorXd& we_;
  const Eigen::Index chunk_, total_;
  Eigen::MatrixXd H_;
  Eigen::VectorXd g_;
  std::thread worker_;
  std::mutex mutex_;
  std::condition_variable ready_cv_;
  Eigen::Index ready_ = 0;
  bool stop_ = false;
};

/// One pass: cost, and (when H, g are given) the Gauss–Newton matrix JᵀJ and
/// gradient Jᵀ(W e) from the sensitivity recursion. The sensitivities are
/// row-major (one contiguous row per state or output over all parameters) and
/// updated row by row (combine_rows): the products are n × n times n × P with P ≫ n,
/// where a blocked matrix product costs more in packing than in arithmetic.
/// Jᵀ is stored column by column (one column per weighted output sample), in
/// `jt` when given (kept between passes: P × N q doubles, whose fresh pages
/// would be faulted in again on every pass).
double predictor_pass(const StateSpace& s, const Eigen::VectorXd& x0, const Dataset& data, const Eigen::VectorXd& w,
                      Eigen::Index transient, const Layout* layout, Eigen::MatrixXd* H, Eigen::VectorXd* g,
                      const CancelToken* cancel = nullptr, int threads = 1, Eigen::MatrixXd* jt = nullptr) {
  using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  const Eigen::Index N = data.samples(), n = s.order(), q = s.num_outputs(), m = s.num_inputs();
  Eigen::VectorXd x = x0, e(q), xn(n);
  RowMajor S, dE, Sn, mC, rA, rK;  // mC = −C, rA = A, rK = K row-major (coefficient rows)
  Eigen::MatrixXd own;
  Eigen::MatrixXd& Jt = jt != nullptr ? *jt : own;
  Eigen::VectorXd we;
  const bool jac = layout != nullptr;
  const Eigen::Index P = jac ? layout->total : 0;
  if (jac) {
    S.setZero(n, P);
    S.middleCols(layout->x0, n).setIdentity();
    Sn.resize(n, P);
    dE.resize(q, P);
    Jt.resize(P, std::max<Eigen::Index>(0, N - transient) * q);
    mC = -s.C;
    rA = s.A;
    rK = s.K;
    we.resize(Jt.cols());
  }
  // JᵀJ of a large pass is summed on a second thread as the samples come, when allowed.
  const Eigen::Index gram_chunk = 1024 * q;
  const bool background = jac && threads != 1 && Jt.cols() * P * P >= (Eigen::Index{1} << 24);
  std::optional<ChunkedGram> gram;
  if (jac) gram.emplace(Jt, we, gram_chunk, background);
  double cost = 0.0;
  for (Eigen::Index k = 0; k < N; ++k) {
    if ((k & 255) == 0) check_cancel(cancel);
    const auto u = data.u.col(k);
    e.noalias() = data.y.col(k) - s.C * x;
    e.noalias() -= s.D * u;
    const bool counted = k >= transient;
    if (counted) cost += e.cwiseProduct(w).squaredNorm();
    if (jac) {
      const Layout& l = *layout;
      // ∂e = −C ∂x̂ − ∂C x̂ − ∂D u.
      for (Eigen::Index i = 0; i < q; ++i)
        combine_rows(dE.row(i).data(), P, mC.row(i).data(), S.data(), n, nullptr, nullptr, 0, P);
      for (Eigen::Index j = 0; j < n; ++j)
        for (Eigen::Index i = 0; i < q; ++i) dE(i, l.c + j * q + i) -= x(j);
      if (l.with_d())
        for (Eigen::Index j = 0; j < m; ++j)
          for (Eigen::Index i = 0; i < q; ++i) dE(i, l.d + j * q + i) -= u(j);
      if (counted) {
        const Eigen::Index r = (k - transient) * q;
        for (Eigen::Index i = 0; i < q; ++i) Jt.col(r + i) = w(i) * dE.row(i).transpose();
        we.segment(r, q) = e.cwiseProduct(w);
        if ((r + q) % gram_chunk == 0) gram->produced(r + q);
      }
      // ∂x̂⁺ = A ∂x̂ + K ∂e + ∂A x̂ + ∂B u + ∂K e.
      for (Eigen::Index i = 0; i < n; ++i)
        combine_rows(Sn.row(i).data(), P, rA.row(i).data(), S.data(), n, rK.row(i).data(), dE.data(), q, P);
      for (Eigen::Index j = 0; j < n; ++j)
        for (Eigen::Index i = 0; i < n; ++i) Sn(i, l.a + j * n + i) += x(j);
      for (Eigen::Index j = 0; j < m; ++j)
        for (Eigen::Index i = 0; i < n; ++i) Sn(i, l.b + j * n + i) += u(j);
      for (Eigen::Index j = 0; j < q; ++j)
        for (Eigen::Index i = 0; i < n; ++i) Sn(i, l.k + j * n + i) += e(j);
      S.swap(Sn);
    }
    xn.noalias() = s.A * x;
    xn.noalias() += s.B * u;
    xn.noalias() += s.K * e;
    x.swap(xn);
    if (!std::isfinite(cost)) return std::numeric_limits<double>::infinity();
  }
  if (jac) gram->finish(H, g);
  const Eigen::Index counted = std::max<Eigen::Index>(1, N - transient);
  return cost / static_cast<double>(counted * q);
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

/// The cost of predictor_pass without the Jacobian, over blocks of samples
/// (BlockPredictor), from x̂(0) = x0; the operating point `op` is removed
/// on the fly. Samples [begin, begin + count) of `data` (count < 0: to the end).
double cost_pass(const StateSpace& s, const Eigen::VectorXd& x0, const Dataset& data, const Eigen::VectorXd& w,
                 const DetrendInfo* op, const CancelToken* cancel, Eigen::Index begin = 0, Eigen::Index count = -1) {
  const Eigen::Index N = count < 0 ? data.samples() - begin : count, q = s.num_outputs();
  constexpr Eigen::Index kBlock = 4096;
  BlockPredictor bp(s, op);
  Eigen::VectorXd x = x0;
  double cost = 0.0;
  for (Eigen::Index k0 = 0; k0 < N; k0 += kBlock) {
    check_cancel(cancel);
    bp.run(data, begin + k0, std::min(kBlock, N - k0), &x);
    cost += (w.asDiagonal() * bp.E).squaredNorm();
    if (!std::isfinite(cost)) return std::numeric_limits<double>::infinity();
  }
  return cost / static_cast<double>(std::max<Eigen::Index>(1, N) * q);
}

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
                    const CancelToken* cancel) {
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
  starts.col(0).setZero();
  for (Eigen::Index b = 0; b < blocks; ++b) {
    check_cancel(cancel);
    block(b);
    cost += (w.asDiagonal() * E).squaredNorm();
    if (!std::isfinite(cost)) return std::numeric_limits<double>::infinity();
    if (b + 1 < blocks) starts.col(b + 1) = x;
  }
  // [∂A ∂B ∂K] = Σ λ(k+1) [x̂; u; e]ᵀ and [∂C ∂D] = −Σ μ(k) [x̂; u]ᵀ, one
  // matrix product each per block.
  Eigen::MatrixXd gABK = Eigen::MatrixXd::Zero(n, n + m + q), gCD = Eigen::MatrixXd::Zero(q, n + m);
  for (Eigen::Index b = blocks - 1; b >= 0; --b) {
    check_cancel(cancel);
    block(b);
    with_order(n, [&](auto order) {
      adjoint_block<decltype(order)::value>(AbarT, bp.Ct, s.K, w2, E, &lam, &Lam, &M);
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
  return cost / static_cast<double>(std::max<Eigen::Index>(1, N) * q);
}

}  // namespace

double prediction_cost(const StateSpace& model, const Eigen::VectorXd& x0, const Dataset& data,
                       const Eigen::VectorXd& weights, const DetrendInfo* operating_point) {
  if (!(predictor_radius(model) < 1.0)) return std::numeric_limits<double>::infinity();
  return cost_pass(model, x0, data, weights, operating_point, nullptr);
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

PemResult refine_prediction_error(const Dataset& data, StateSpace* model, const PemOptions& options,
                                  const CancelToken* cancel, const DetrendInfo* operating_point) {
  PemResult res;
  std::string why;
  if (!options.is_valid(&why)) {
    res.status = Status::kInvalidInput;
    res.message = why;
    return res;
  }
  model->check_consistent();
  LOOPID_THROW_UNLESS(model->has_kalman_gain(), "the prediction-error refinement needs a Kalman gain K");
  LOOPID_THROW_UNLESS(data.num_inputs() == model->num_inputs() && data.num_outputs() == model->num_outputs(),
                      "data and model sizes differ");
  const Eigen::Index N = std::min(data.samples(), options.max_samples);
  const Dataset d = head(data, N, operating_point);
  res.samples = N;
  StateSpace cur = *model;
  std::string start = "from the ERA model";
  if (!(predictor_radius(cur) < 1.0)) {
    if (cur.is_stable(1e-6)) {
      // A stable plant can start from the output-error predictor (K = 0).
      cur.K.setZero();
      start = "from the ERA model with K = 0 (its A - K C was unstable)";
    } else {
      // Unstable A (a spurious ERA pole or an unstable plant): start from a
      // stabilising predictor, the steady-state Kalman gain of (A, C) for unit
      // state noise and output noise at the scale of C (any stabilising gain
      // will do as a start; the iterations then fit K with the rest).
      const Eigen::Index n = cur.order(), q = cur.num_outputs();
      const double c_scale = std::max(cur.C.squaredNorm() / static_cast<double>(q), 1e-12);
      Eigen::MatrixXd K;
      if (!kalman_gain(cur.A, cur.C, Eigen::MatrixXd::Identity(n, n), c_scale * Eigen::MatrixXd::Identity(q, q),
                       Eigen::MatrixXd::Zero(n, q), &K) ||
          !K.allFinite()) {
        res.status = Status::kUnstable;
        res.message = "not refined: A and the initial predictor A - K C are unstable and (A, C) has no stabilising "
                      "Kalman gain";
        return res;
      }
      cur.K = K;
      if (!(predictor_radius(cur) < 1.0)) {
        res.status = Status::kUnstable;
        res.message = "not refined: A and the initial predictor A - K C are unstable and the Kalman gain of (A, C) "
                      "does not stabilise it";
        return res;
      }
      start = "from the ERA model with a stabilising Kalman gain (its A and A - K C were unstable)";
    }
  }
  const Layout layout(model->order(), model->num_inputs(), model->num_outputs(), options.estimate_feedthrough);
  if (layout.total > options.max_parameters) {
    res.status = Status::kNotRun;
    std::ostringstream s;
    s << "not refined: " << layout.total << " parameters exceed max_parameters = " << options.max_parameters
      << " (an iteration costs O(samples x order x parameters))";
    res.message = s.str();
    return res;
  }
  if (N < 4 * layout.total) {
    res.status = Status::kNotEnoughData;
    res.message = "too few samples for the prediction-error refinement";
    return res;
  }
  Eigen::VectorXd x0 = Eigen::VectorXd::Zero(cur.order());
  // Output weights: the inverse RMS of the initial one-step error per output
  // (leaving out the first quarter, where x̂(0) = 0 is still felt).
  Eigen::VectorXd w = Eigen::VectorXd::Ones(cur.num_outputs());
  {
    Eigen::VectorXd x = x0, ss = Eigen::VectorXd::Zero(cur.num_outputs()), e;
    for (Eigen::Index k = 0; k < N; ++k) {
      e = d.y.col(k) - cur.C * x - cur.D * d.u.col(k);
      if (4 * k >= N) ss += e.cwiseAbs2();
      x = cur.A * x + cur.B * d.u.col(k) + cur.K * e;
    }
    const double tail = static_cast<double>(N - (N + 3) / 4);
    for (Eigen::Index i = 0; i < w.size(); ++i) {
      const double rms = std::sqrt(ss(i) / tail);
      if (rms > 0 && std::isfinite(rms)) w(i) = 1.0 / rms;
    }
  }
  const StateSpace start_model = cur;
  Eigen::VectorXd theta = pack(cur, x0, layout);
  Eigen::MatrixXd H;
  Eigen::VectorXd g;
  Eigen::MatrixXd jt;
  double cost = predictor_pass(cur, x0, d, w, 0, &layout, &H, &g, cancel, options.threads, &jt);
  res.cost_before = cost;
  if (!std::isfinite(cost)) {
    res.status = Status::kUnstable;
    res.message = "the initial one-step prediction error is not finite";
    return res;
  }
  // On a longer record the result is judged by the cost over the whole
  // record, taken as the mean over its two halves, each predicted from
  // x̂ = 0 (the restart's transient is negligible at this length, and the
  // halves can run on two threads). The start model's is computed beside
  // the iterations when allowed.
  const bool judge_whole = data.samples() > N;
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(cur.order());
  const Eigen::Index half = data.samples() / 2;
  // f(begin, count, part) over the two halves, on two threads when allowed:
  // the mean weighted by their lengths.
  auto over_halves = [&](const auto& f, bool two_threads) {
    double a = 0.0, b = 0.0;
    if (two_threads) {
      std::exception_ptr error;
      std::thread other([&] {
        try {
          b = f(half, data.samples() - half, 1);
        } catch (...) {
          error = std::current_exception();
        }
      });
      try {
        a = f(0, half, 0);
      } catch (...) {
        other.join();
        throw;
      }
      other.join();
      if (error) std::rethrow_exception(error);
    } else {
      a = f(0, half, 0);
      b = f(half, data.samples() - half, 1);
    }
    return (a * static_cast<double>(half) + b * static_cast<double>(data.samples() - half)) /
           static_cast<double>(data.samples());
  };
  auto whole_cost = [&](const StateSpace& model, bool two_threads) {
    if (!(predictor_radius(model) < 1.0)) return std::numeric_limits<double>::infinity();
    return over_halves(
        [&](Eigen::Index begin, Eigen::Index count, int) {
          return cost_pass(model, zero, data, w, operating_point, nullptr, begin, count);
        },
        two_threads);
  };
  // The same cost and its gradient (θ without x̂(0)), by the adjoint pass.
  auto whole_gradient = [&](const StateSpace& model, Eigen::VectorXd* gradient, bool two_threads) {
    if (!(predictor_radius(model) < 1.0)) return std::numeric_limits<double>::infinity();
    Eigen::VectorXd parts[2];
    const double c = over_halves(
        [&](Eigen::Index begin, Eigen::Index count, int part) {
          return adjoint_pass(model, data, w, operating_point, layout, begin, count, &parts[part], cancel);
        },
        two_threads);
    if (std::isfinite(c)) *gradient = parts[0] + parts[1];
    return c;
  };
  double c0 = 0.0;
  std::exception_ptr c0_error;
  struct Joined {
    std::thread thread;
    ~Joined() {
      if (thread.joinable()) thread.join();
    }
  } start_cost;
  if (judge_whole && options.threads != 1)
    start_cost.thread = std::thread([&] {
      try {
        c0 = whole_cost(start_model, false);
      } catch (...) {
        c0_error = std::current_exception();
      }
    });
  double lambda = 1e-3;
  StateSpace trial = cur;
  Eigen::VectorXd trial_x0 = x0;
  for (int it = 0; it < options.max_iterations; ++it) {
    check_cancel(cancel);
    const Eigen::VectorXd diag = H.diagonal().cwiseMax(1e-12 * std::max(H.diagonal().maxCoeff(), 1e-300));
    bool accepted = false;
    double new_cost = cost;
    for (int attempt = 0; attempt < 8 && !accepted; ++attempt) {
      Eigen::MatrixXd M = H;
      M.diagonal() += lambda * diag;
      const Eigen::VectorXd step = M.ldlt().solve(-g);
      if (!step.allFinite()) {
        lambda *= 10;
        continue;
      }
      unpack(theta + step, layout, &trial, &trial_x0);
      new_cost = prediction_cost(trial, trial_x0, d, w);
      if (new_cost < cost) {
        accepted = true;
        theta += step;
        lambda = std::max(lambda / 3.0, 1e-9);
      } else {
        lambda *= 4.0;
      }
    }
    res.iterations = it + 1;
    if (!accepted) break;
    const double drop = (cost - new_cost) / cost;
    unpack(theta, layout, &cur, &x0);
    if (drop < options.relative_tolerance || it + 1 == options.max_iterations) {
      cost = new_cost;  // the last step: its cost, no Jacobian needed
      break;
    }
    cost = predictor_pass(cur, x0, d, w, 0, &layout, &H, &g, cancel, options.threads, &jt);
  }
  res.cost_after = cost;
  res.status = Status::kSuccess;
  bool better = cost < res.cost_before;
  std::ostringstream full;
  if (better && judge_whole) {
    // Fitted on the first N samples only: keep the result only if it predicts
    // the whole record better too (x̂(0) = 0 for both; its transient is
    // negligible over a record this long).
    const bool two = options.threads != 1;
    Eigen::VectorXd grad;
    double c1 = options.whole_record_steps > 0 ? whole_gradient(cur, &grad, two) : whole_cost(cur, two);
    if (start_cost.thread.joinable()) {
      start_cost.thread.join();
      if (c0_error) std::rethrow_exception(c0_error);
    } else {
      c0 = whole_cost(start_model, false);
    }
    full << "; on all " << data.samples() << " samples " << c0 << " -> " << c1;
    // The steps start from the window result even when it predicts the
    // record worse than the start model: they may still bring it below.
    if (std::isfinite(c1) && grad.size() == layout.x0 && grad.allFinite()) {
      // Gauss–Newton steps on the whole record: its gradient from the
      // adjoint pass, its curvature that of the window (JᵀJ over N samples,
      // scaled to the record's length; x̂(0) left out, the record being
      // predicted from x̂ = 0). The window's estimate has the window's
      // statistical error; these steps take it towards the whole record's.
      const Eigen::Index P0 = layout.x0;
      Eigen::MatrixXd Hr = H.topLeftCorner(P0, P0) * (static_cast<double>(data.samples()) / static_cast<double>(N));
      const Eigen::VectorXd diag = Hr.diagonal().cwiseMax(1e-12 * std::max(Hr.diagonal().maxCoeff(), 1e-300));
      int taken = 0;
      double mu = lambda;
      for (int step_i = 0; step_i < options.whole_record_steps; ++step_i) {
        const bool last = step_i + 1 == options.whole_record_steps;
        bool ok = false;
        for (int attempt = 0; attempt < 3 && !ok; ++attempt) {
          check_cancel(cancel);
          Eigen::MatrixXd M = Hr;
          M.diagonal() += mu * diag;
          Eigen::VectorXd t = pack(cur, x0, layout);
          t.head(P0) += M.ldlt().solve(-grad);
          if (!t.allFinite()) break;
          unpack(t, layout, &trial, &trial_x0);
          Eigen::VectorXd next_grad;
          const double c2 = last ? whole_cost(trial, two) : whole_gradient(trial, &next_grad, two);
          if (c2 < c1) {
            ok = true;
            cur = trial;
            x0 = trial_x0;
            c1 = c2;
            grad = next_grad;
            ++taken;
            mu = std::max(mu / 3.0, 1e-9);
          } else {
            mu *= 10.0;
          }
        }
        if (!ok) break;
      }
      full << ", " << c1 << " after " << taken << " Gauss-Newton step" << (taken == 1 ? "" : "s")
           << " on all samples";
    }
    better = c1 < c0;
  }
  if (better) {
    cur.F = model->F;
    *model = cur;
    res.applied = true;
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
