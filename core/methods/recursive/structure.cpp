// The matchable-observable structure of core/methods/recursive.hpp: the
// generic observability indices, α, the fixed pair (C, A), the model from θ
// and the regressors of Proposition 1 with their identifiable subset.
#include <algorithm>
#include <numeric>

#include "core/methods/recursive.hpp"
#include "core/methods/recursive/regressors.hpp"

namespace loopid {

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
                                                             const std::vector<double>& alpha_poles, bool offset,
                                                             const CancelToken* cancel) {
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
  CancelPoller poller(cancel, "matchable-observable regressors");
  for (int c = 0; c < channels; ++c) {
    const auto s = c < q ? y.row(c) : u.row(c - q);
    poller.work(static_cast<double>(N * (nbar + 1)));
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
    CancelStride stride(poller, static_cast<double>(channels * ni * nbar + i + 1));
    for (Eigen::Index k = 0; k < N; ++k) {
      stride.at(k);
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

namespace recursive_detail {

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

FreeRegressors free_regressors(const std::vector<Eigen::MatrixXd>& full, const std::vector<int>& indices, int m) {
  // Identifiable subset: the relation of output j (monic of degree n_j in y_j)
  // times q^s lies in the span of φ_i for s < n_i − n_j, and also for
  // s = n_i − n_j when j < i (its leading term is then the regressor y_j(k)).
  // Their leading terms are dropped: (q^l/λ_i) y_j for l = n_j … n_i − 1, and
  // g_ij when n_j ≤ n_i (the degree bounds of the echelon form); every system
  // with these indices keeps a representation.
  FreeRegressors out;
  const std::size_t q = full.size();
  out.kept.resize(q);
  out.phi.resize(q);
  for (std::size_t i = 0; i < q; ++i) {
    const Eigen::MatrixXd& F = full[i];
    out.kept[i] = free_rows(indices, static_cast<int>(i), m, F.rows());
    const std::vector<Eigen::Index>& k = out.kept[i];
    out.phi[i].resize(static_cast<Eigen::Index>(k.size()), F.cols());
    for (std::size_t r = 0; r < k.size(); ++r) out.phi[i].row(static_cast<Eigen::Index>(r)) = F.row(k[r]);
  }
  return out;
}

Eigen::Index FreeRegressors::parameters() const {
  Eigen::Index total = 0;
  for (const Eigen::MatrixXd& p : phi) total += p.rows();
  return total;
}

Eigen::VectorXd FreeRegressors::scatter(int i, Eigen::Index full_rows, const Eigen::VectorXd& reduced) const {
  Eigen::VectorXd full = Eigen::VectorXd::Zero(full_rows);
  const std::vector<Eigen::Index>& k = kept[static_cast<std::size_t>(i)];
  for (std::size_t r = 0; r < k.size(); ++r) full(k[r]) = reduced(static_cast<Eigen::Index>(r));
  return full;
}

}  // namespace recursive_detail

}  // namespace loopid
