// The predictor pass with the sensitivity Jacobian of the prediction-error
// refinement (core/okid/pem_passes.hpp).

#include <algorithm>
#include <cmath>
#include <condition_variable>
#include <limits>
#include <mutex>
#include <optional>
#include <thread>

#include "core/okid/pem_passes.hpp"

namespace loopid {
namespace pem_detail {

namespace {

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
  ChunkedGram(const Eigen::MatrixXd& Jt, const Eigen::VectorXd& we, Eigen::Index chunk, bool background,
              const CancelToken* cancel)
      : Jt_(Jt), we_(we), chunk_(std::max<Eigen::Index>(1, chunk)), total_(Jt.cols()) {
    H_.setZero(Jt.rows(), Jt.rows());
    g_.setZero(Jt.rows());
    if (background) worker_ = std::thread([this, cancel] { consume(cancel); });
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
  /// All columns final: the sums (H symmetric). Polls `poller` between the
  /// chunks (the second thread polls its own checkpoints and stops at a set
  /// token; this one then throws Cancelled).
  void finish(Eigen::MatrixXd* H, Eigen::VectorXd* g, CancelPoller& poller) {
    if (worker_.joinable()) {
      produced(total_);
      worker_.join();
      if (cancelled_) throw Cancelled();
    } else {
      for (Eigen::Index b = 0; b < total_; b += chunk_) {
        poller.work(chunk_units(std::min(chunk_, total_ - b)));
        add(b, std::min(chunk_, total_ - b));
      }
    }
    *H = H_.selfadjointView<Eigen::Lower>();
    *g = g_;
  }

 private:
  // The rank update (lower triangle) and the gradient product of `len` columns.
  double chunk_units(Eigen::Index len) const {
    const double P = static_cast<double>(Jt_.rows());
    return static_cast<double>(len) * P * (0.5 * P + 1.5);
  }
  void add(Eigen::Index begin, Eigen::Index len) {
    H_.selfadjointView<Eigen::Lower>().rankUpdate(Jt_.middleCols(begin, len));
    g_.noalias() += Jt_.middleCols(begin, len) * we_.segment(begin, len);
  }
  void consume(const CancelToken* cancel) {
    CancelPoller poller(cancel, "Gauss-Newton matrix (second thread)");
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
        if (poller.poll_flag()) {
          cancelled_ = true;
          return;
        }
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
  bool cancelled_ = false;  ///< the second thread saw the token set (read after its join)
};

}  // namespace

double predictor_pass(const StateSpace& s, const Eigen::VectorXd& x0, const Dataset& data, const Eigen::VectorXd& w,
                      Eigen::Index transient, const Layout* layout, Eigen::MatrixXd* H, Eigen::VectorXd* g,
                      const CancelToken* cancel, int threads, Eigen::MatrixXd* jt, Eigen::VectorXd* weighted_errors) {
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
  if (jac) gram.emplace(Jt, we, gram_chunk, background, cancel);
  double cost = 0.0;
  CancelPoller poller(cancel, jac ? "predictor sensitivities" : "predictor");
  // Per sample: the predictor, and with the Jacobian the rows of ∂e and ∂x̂⁺
  // (n + q rows combining n or n + q rows of P entries) and the Jᵀ columns.
  const double sample_units = static_cast<double>((n + q) * (n + m + q) + P * (q * n + n * (n + q) + 2 * q));
  CancelStride stride(poller, sample_units);
  for (Eigen::Index k = 0; k < N; ++k) {
    stride.at(k);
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
  if (jac) gram->finish(H, g, poller);
  if (jac && weighted_errors != nullptr) *weighted_errors = we;
  const Eigen::Index counted = std::max<Eigen::Index>(1, N - transient);
  return cost / static_cast<double>(counted * q);
}

}  // namespace pem_detail
}  // namespace loopid
