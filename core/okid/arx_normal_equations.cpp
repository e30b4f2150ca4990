// The normal equations of the ARX least squares from lagged correlations
// (arx_normal_equations, core/okid/arx.hpp): fixed chunks of samples summed
// on worker threads and reduced in order.

#include <algorithm>
#include <atomic>
#include <thread>
#include <vector>

#include "core/okid/arx.hpp"

namespace loopid {

namespace {

// Partial sums of one chunk of rows [a, b) ⊂ [P, N): with z(k) = [v(k); u_f(k); 1]
// (W rows) and the lag window ω(k) = [v(k−P); …; v(k)] (L = (P+1)w entries,
// contiguous in the interleaved buffer), acc = Σ ω(k) z(k)ᵀ (L × W) and
// zz = Σ z(k) z(k)ᵀ (W × W).
struct ChunkSums {
  Eigen::MatrixXd acc, zz;
};

// Returns false when `poller` (polled between blocks of rows) found the token set.
bool chunk_sums(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, const Eigen::MatrixXd& uf, const Eigen::VectorXd& center,
                int P, Eigen::Index a, Eigen::Index b, Eigen::VectorXd* vbuf, Eigen::MatrixXd* zbuf, CancelPoller* poller,
                ChunkSums* out) {
  const Eigen::Index m = u.rows(), q = y.rows(), w = m + q, mf = uf.rows(), W = w + mf + 1;
  const Eigen::Index L = static_cast<Eigen::Index>(P + 1) * w;
  constexpr Eigen::Index kBlock = 1024;
  out->acc.setZero(L, W);
  out->zz.setZero(W, W);
  if (vbuf->size() < (kBlock + P) * w) vbuf->resize((kBlock + P) * w);
  if (zbuf->cols() < kBlock || zbuf->rows() != W) zbuf->resize(W, kBlock);
  double* vb = vbuf->data();
  for (Eigen::Index k0 = a; k0 < b; k0 += kBlock) {
    const Eigen::Index len = std::min(kBlock, b - k0);
    if (poller->work_or_stop(static_cast<double>(len * (L + W) * W))) return false;
    // Interleaved v(s) for s = k0 − P … k0 + len − 1.
    for (Eigen::Index s = k0 - P, o = 0; s < k0 + len; ++s, o += w) {
      for (Eigen::Index c = 0; c < m; ++c) vb[o + c] = u(c, s) - center(c);
      for (Eigen::Index c = 0; c < q; ++c) vb[o + m + c] = y(c, s) - center(m + c);
    }
    auto Z = zbuf->leftCols(len);
    for (Eigen::Index j = 0; j < len; ++j) {
      const double* vk = vb + (j + P) * w;
      for (Eigen::Index c = 0; c < w; ++c) Z(c, j) = vk[c];
      for (Eigen::Index c = 0; c < mf; ++c) Z(w + c, j) = uf(c, k0 + j) - center(w + c);
      Z(W - 1, j) = 1.0;
    }
    // Column j of the window map is ω(k0 + j); consecutive columns overlap.
    const Eigen::Map<const Eigen::MatrixXd, 0, Eigen::OuterStride<>> win(vb, L, len, Eigen::OuterStride<>(w));
    out->acc.noalias() += win * Z.transpose();
    out->zz.selfadjointView<Eigen::Lower>().rankUpdate(Z);
  }
  out->zz = out->zz.selfadjointView<Eigen::Lower>();
  return true;
}

}  // namespace

ArxNormalEquations arx_normal_equations(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, const Eigen::MatrixXd& uf,
                                        int P, bool feedthrough, bool offset, int threads, const CancelToken* cancel,
                                        const Eigen::VectorXd& center_in) {
  const Eigen::Index m = u.rows(), q = y.rows(), w = m + q, mf = uf.rows(), N = u.cols();
  LOOPID_THROW_UNLESS(y.cols() == N && (mf == 0 || uf.cols() == N),
                      "u has " + std::to_string(N) + " samples, y " + std::to_string(y.cols()) + ", u_f " +
                          std::to_string(uf.cols()));
  LOOPID_THROW_UNLESS(P >= 1 && N > P, "P = " + std::to_string(P) + " with N = " + std::to_string(N));
  LOOPID_THROW_UNLESS(threads >= 0, "threads = " + std::to_string(threads));
  LOOPID_THROW_UNLESS(center_in.size() == 0 || center_in.size() == w + mf,
                      "center has " + std::to_string(center_in.size()) + " entries, the channels " +
                          std::to_string(w + mf));
  const Eigen::VectorXd center = center_in.size() > 0 ? center_in : Eigen::VectorXd::Zero(w + mf);
  const Eigen::Index md = feedthrough ? m : 0, c0 = offset ? 1 : 0, hd = md + c0;
  const Eigen::Index nreg = hd + static_cast<Eigen::Index>(P) * w;
  const Eigen::Index W = w + mf + 1, one = W - 1;
  ArxNormalEquations ne;
  ne.rows = N - P;

  // Fixed chunks, reduced in order: the same sums for any thread count.
  constexpr Eigen::Index kChunk = 32768;
  const Eigen::Index chunks = (ne.rows + kChunk - 1) / kChunk;
  std::vector<ChunkSums> part(static_cast<std::size_t>(chunks));
  int nt = threads > 0 ? threads : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  nt = static_cast<int>(std::min<Eigen::Index>(nt, chunks));
  ne.threads = nt;
  std::atomic<Eigen::Index> next{0};
  auto work = [&]() {
    Eigen::VectorXd vbuf;
    Eigen::MatrixXd zbuf;
    CancelPoller poller(cancel, "ARX normal equations");
    for (;;) {
      const Eigen::Index c = next.fetch_add(1);
      if (c >= chunks) return;
      const Eigen::Index a = P + c * kChunk, b = std::min(N, a + kChunk);
      if (!chunk_sums(u, y, uf, center, P, a, b, &vbuf, &zbuf, &poller, &part[static_cast<std::size_t>(c)])) return;
    }
  };
  if (nt <= 1) {
    work();
  } else {
    std::vector<std::thread> pool;
    for (int t = 1; t < nt; ++t) pool.emplace_back(work);
    work();
    for (auto& t : pool) t.join();
  }
  check_cancel(cancel);
  Eigen::MatrixXd acc = std::move(part[0].acc), zz = std::move(part[0].zz);
  for (std::size_t c = 1; c < part.size(); ++c) {
    acc += part[c].acc;
    zz += part[c].zz;
  }
  part.clear();
  // A_d(za, b) = Σ_k z_za(k) v_b(k − d) = acc((P − d) w + b, za).
  auto A = [&](Eigen::Index d, Eigen::Index za, Eigen::Index b) { return acc((P - d) * w + b, za); };
  // Head regressors (u(k), 1) as rows of z.
  std::vector<Eigen::Index> hz;
  for (Eigen::Index c = 0; c < md; ++c) hz.push_back(c);
  if (c0 > 0) hz.push_back(one);

  ne.G.resize(nreg, nreg);
  for (Eigen::Index i = 0; i < hd; ++i)
    for (Eigen::Index j = 0; j < hd; ++j) ne.G(i, j) = zz(hz[i], hz[j]);
  for (Eigen::Index lag = 1; lag <= P; ++lag)
    for (Eigen::Index b = 0; b < w; ++b) {
      const Eigen::Index r = hd + (lag - 1) * w + b;
      for (Eigen::Index i = 0; i < hd; ++i) ne.G(r, i) = ne.G(i, r) = A(lag, hz[i], b);
    }
  // Lag-lag blocks G_{i,i+d} (rows v(k−i), columns v(k−i−d)), edge terms
  // accumulated along each block diagonal.
  Eigen::MatrixXd E(w, w);
  auto v = [&](Eigen::Index s, Eigen::Index c) { return (c < m ? u(c, s) : y(c - m, s)) - center(c); };
  for (Eigen::Index d = 0; d < P; ++d) {
    E.setZero();
    for (Eigen::Index i = 1; i + d <= P; ++i) {
      const Eigen::Index s_in = P - i, s_out = N - i;
      for (Eigen::Index a = 0; a < w; ++a)
        for (Eigen::Index b = 0; b < w; ++b)
          E(a, b) += v(s_in, a) * v(s_in - d, b) - v(s_out, a) * v(s_out - d, b);
      const Eigen::Index ri = hd + (i - 1) * w, rj = hd + (i + d - 1) * w;
      for (Eigen::Index a = 0; a < w; ++a)
        for (Eigen::Index b = 0; b < w; ++b) {
          const double g = A(d, a, b) + E(a, b);
          ne.G(ri + a, rj + b) = g;
          ne.G(rj + b, ri + a) = g;
        }
    }
  }
  auto cross = [&](Eigen::Index z0, Eigen::Index cols, Eigen::MatrixXd* out) {
    out->resize(nreg, cols);
    for (Eigen::Index c = 0; c < cols; ++c) {
      for (Eigen::Index i = 0; i < hd; ++i) (*out)(i, c) = zz(hz[i], z0 + c);
      for (Eigen::Index lag = 1; lag <= P; ++lag)
        for (Eigen::Index b = 0; b < w; ++b) (*out)(hd + (lag - 1) * w + b, c) = A(lag, z0 + c, b);
    }
  };
  cross(m, q, &ne.PY);
  ne.YY = zz.block(m, m, q, q);
  if (mf > 0) {
    cross(w, mf, &ne.PF);
    ne.FF = zz.block(w, w, mf, mf);
  } else {
    ne.PF.resize(nreg, 0);
    ne.FF.resize(0, 0);
  }
  return ne;
}

}  // namespace loopid
