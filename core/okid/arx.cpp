#include "core/okid/arx.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <sstream>
#include <thread>

namespace loopid {

bool ArxOptions::is_valid(std::string* why) const {
  std::ostringstream s;
  if (markov_order < 0) s << "markov_order must be >= 0 (0 = auto); ";
  if (min_markov_order < 0) s << "min_markov_order must be >= 0 (0 = auto); ";
  if (max_markov_order < 1 || max_markov_order < min_markov_order) s << "max_markov_order must be >= max(1, min_markov_order); ";
  if (!(samples_per_parameter >= 1.0)) s << "samples_per_parameter must be >= 1; ";
  if (!(ridge >= 0.0)) s << "ridge must be >= 0; ";
  if (criterion != "bic" && criterion != "aic") s << "criterion must be bic or aic; ";
  if (threads < 0) s << "threads must be >= 0 (0 = automatic); ";
  if (why) *why = s.str();
  return s.str().empty();
}

namespace {

// Fills column `col` of `phi` (regressor φ(k)) for sample k.
// Layout: [u(k) (md = m entries, if feedthrough); 1 (c0 = 1 entry, if offset);
// v(k−1); …; v(k−p)], v = [u; y]. The feedback regression uses the columns
// from md on (no u(k) term, but the constant).
void fill_regressor(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, Eigen::Index k, int p, int md, int c0,
                    Eigen::Ref<Eigen::VectorXd> phi) {
  const Eigen::Index m = u.rows(), q = y.rows(), w = m + q;
  if (md > 0) phi.head(md) = u.col(k);
  if (c0 > 0) phi(md) = 1.0;
  const int hd = md + c0;
  for (int i = 1; i <= p; ++i) {
    const Eigen::Index off = hd + (i - 1) * w;
    phi.segment(off, m) = u.col(k - i);
    phi.segment(off + m, q) = y.col(k - i);
  }
}

/// RMS spread of x about its mean, relative to max(1, max |x − c|) (c: the
/// centre the channel is fitted about).
double channel_spread(const Eigen::RowVectorXd& x, double c = 0.0) {
  if (x.size() == 0) return 0.0;
  const double mean = x.mean();
  const double scale = std::max(1.0, (x.array() - c).abs().maxCoeff());
  return std::sqrt((x.array() - mean).square().mean()) / scale;
}

// Cholesky factor of the leading block of `G` (unit-diagonal scaling assumed),
// stopping at the first pivot below `tol`; returns the size of the valid prefix.
// Checks `cancel` every 32 columns (a large p makes this the longest step).
Eigen::Index cholesky_prefix(const Eigen::MatrixXd& G, double tol, Eigen::MatrixXd* Lout,
                             const CancelToken* cancel = nullptr) {
  const Eigen::Index n = G.rows();
  Eigen::MatrixXd& L = *Lout;
  L.setZero(n, n);
  for (Eigen::Index j = 0; j < n; ++j) {
    if ((j & 31) == 0) check_cancel(cancel);
    const double d = G(j, j) - L.row(j).head(j).squaredNorm();
    if (!(d > tol * std::max(1.0, G(j, j)))) return j;
    const double ljj = std::sqrt(d);
    L(j, j) = ljj;
    const Eigen::Index rest = n - j - 1;
    if (rest > 0) {
      L.col(j).tail(rest) = G.col(j).tail(rest);
      if (j > 0) L.col(j).tail(rest).noalias() -= L.bottomLeftCorner(rest, j) * L.row(j).head(j).transpose();
      L.col(j).tail(rest) /= ljj;
    }
  }
  return n;
}

std::string regressor_name(const Dataset& data, int md, int c0, int index) {
  const int m = data.num_inputs(), q = data.num_outputs(), w = m + q;
  if (c0 > 0 && index == md) return "constant";
  if (index > md) index -= c0;
  auto in = [&](int j) { return j < static_cast<int>(data.input_names.size()) ? data.input_names[j] : "u" + std::to_string(j + 1); };
  auto out = [&](int j) { return j < static_cast<int>(data.output_names.size()) ? data.output_names[j] : "y" + std::to_string(j + 1); };
  if (index < md) return in(index) + "(k)";
  const int lag = (index - md) / w + 1, c = (index - md) % w;
  return (c < m ? in(c) : out(c - m)) + "(k-" + std::to_string(lag) + ")";
}

// Partial sums of one chunk of rows [a, b) ⊂ [P, N): with z(k) = [v(k); u_f(k); 1]
// (W rows) and the lag window ω(k) = [v(k−P); …; v(k)] (L = (P+1)w entries,
// contiguous in the interleaved buffer), acc = Σ ω(k) z(k)ᵀ (L × W) and
// zz = Σ z(k) z(k)ᵀ (W × W).
struct ChunkSums {
  Eigen::MatrixXd acc, zz;
};

void chunk_sums(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, const Eigen::MatrixXd& uf, const Eigen::VectorXd& center,
                int P, Eigen::Index a, Eigen::Index b, Eigen::VectorXd* vbuf, Eigen::MatrixXd* zbuf, ChunkSums* out) {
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
    for (;;) {
      if (cancel != nullptr && cancel->cancelled()) return;
      const Eigen::Index c = next.fetch_add(1);
      if (c >= chunks) return;
      const Eigen::Index a = P + c * kChunk, b = std::min(N, a + kChunk);
      chunk_sums(u, y, uf, center, P, a, b, &vbuf, &zbuf, &part[static_cast<std::size_t>(c)]);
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

ArxResult fit_arx(const Dataset& data, const ArxOptions& options, const CancelToken* cancel, const DetrendInfo* center) {
  ArxResult res;
  std::string why;
  if (!options.is_valid(&why)) {
    res.status = Status::kInvalidInput;
    res.message = why;
    return res;
  }
  data.check_consistent();
  const Eigen::MatrixXd& u = data.u;
  const Eigen::MatrixXd& y = data.y;
  const int m = static_cast<int>(u.rows()), q = static_cast<int>(y.rows()), w = m + q;
  const Eigen::Index N = data.samples();
  const int md = options.estimate_feedthrough ? m : 0;
  const int c0 = options.estimate_offset ? 1 : 0;
  const int hd = md + c0;
  res.num_inputs = m;
  res.num_outputs = q;

  if (m == 0 || q == 0) {
    res.status = Status::kInvalidInput;
    res.message = "need at least one input and one output channel";
    return res;
  }
  // Channel centres (the caller's means, removed on the fly), else zero.
  auto centre_of = [&](const Eigen::VectorXd* mean, Eigen::Index rows) {
    return mean != nullptr && mean->size() == rows ? *mean : Eigen::VectorXd(Eigen::VectorXd::Zero(rows));
  };
  const Eigen::VectorXd cu = centre_of(center ? &center->u_mean : nullptr, m);
  const Eigen::VectorXd cy = centre_of(center ? &center->y_mean : nullptr, q);
  for (int j = 0; j < m; ++j) {
    if (channel_spread(u.row(j), cu(j)) < 1e-12) {
      res.status = Status::kNoExcitation;
      const std::string name = j < static_cast<int>(data.input_names.size()) ? data.input_names[j] : "u" + std::to_string(j + 1);
      res.message = "input " + name + " is constant: no excitation";
      return res;
    }
  }
  for (int j = 0; j < q; ++j) {
    if (channel_spread(y.row(j), cy(j)) < 1e-14) {
      res.status = Status::kNoExcitation;
      const std::string name = j < static_cast<int>(data.output_names.size()) ? data.output_names[j] : "y" + std::to_string(j + 1);
      res.message = "output " + name + " is constant: nothing to identify";
      return res;
    }
  }
  Eigen::MatrixXd uf;
  if (options.feedback_regression && data.has_reference()) {
    bool any = false;
    const Eigen::VectorXd cr = centre_of(center ? &center->r_mean : nullptr, data.r.rows());
    for (Eigen::Index j = 0; j < data.r.rows(); ++j) any = any || channel_spread(data.r.row(j), cr(j)) >= 1e-12;
    if (!any) {
      res.status = Status::kNoExcitation;
      res.message = "the reference r is constant: the closed loop is not excited (OCID needs excitation on r)";
      return res;
    }
  }
  if (options.feedback_regression) {
    uf = data.feedback();
    if (uf.rows() != m) {
      res.status = Status::kInvalidInput;
      res.message = "OCID needs the feedback signal u_f (or both r and u)";
      return res;
    }
    res.has_feedback = true;
  }

  // Markov order range.
  const double spp = options.samples_per_parameter;
  const int p_data = static_cast<int>(std::floor((static_cast<double>(N) - spp * hd) / (1.0 + spp * w)));
  int p_lo, p_hi;
  if (options.markov_order > 0) {
    p_lo = p_hi = options.markov_order;
    const Eigen::Index rows = N - p_hi;
    const Eigen::Index nreg = hd + static_cast<Eigen::Index>(p_hi) * w;
    if (rows < 2 * nreg) {
      res.status = Status::kNotEnoughData;
      std::ostringstream s;
      s << "N = " << N << " samples is too few for markov order p = " << p_hi << " with " << m << " inputs and "
        << q << " outputs: the regression has " << nreg << " parameters per output and needs at least "
        << 2 * nreg + p_hi << " samples (N >> p(m+q))";
      res.message = s.str();
      return res;
    }
  } else {
    p_hi = std::min(options.max_markov_order, p_data);
    const int p_min = options.min_markov_order > 0 ? options.min_markov_order : std::max(10, (20 + q - 1) / q);
    p_lo = std::min(p_min, p_hi);
    if (p_hi < 1) {
      res.status = Status::kNotEnoughData;
      std::ostringstream s;
      s << "N = " << N << " samples is too few for any observer model with " << m << " inputs and " << q
        << " outputs (need about " << static_cast<int>(spp * (hd + w) + 2) << ")";
      res.message = s.str();
      return res;
    }
  }
  // With a given p, one more lag is factored (when the data allow) only to
  // see whether the regressor loses rank right above p (noise-free data).
  const bool probe = options.markov_order > 0 &&
                     N - (p_hi + 1) >= 2 * (hd + static_cast<Eigen::Index>(p_hi + 1) * w);
  const int P = probe ? p_hi + 1 : p_hi;
  res.rank_probe = probe;
  const Eigen::Index nreg = hd + static_cast<Eigen::Index>(P) * w;
  const Eigen::Index M = N - P;
  res.rows = M;

  // Normal equations from lagged correlations (no regressor matrix).
  Eigen::VectorXd cuf = Eigen::VectorXd::Zero(res.has_feedback ? m : 0);
  if (center != nullptr && res.has_feedback) {
    if (data.has_feedback()) cuf = centre_of(&center->uf_mean, m);
    else cuf = cu - centre_of(&center->r_mean, m);  // u_f = u − r
  }
  Eigen::VectorXd centre_all;
  if (center != nullptr) {
    centre_all.resize(w + cuf.size());
    centre_all << cu, cy, cuf;
  }
  ArxNormalEquations ne = arx_normal_equations(u, y, res.has_feedback ? uf : Eigen::MatrixXd(), P, md > 0, c0 > 0,
                                               options.threads, cancel, centre_all);
  res.threads = ne.threads;
  const Eigen::MatrixXd G = std::move(ne.G), PY = std::move(ne.PY), PF = std::move(ne.PF), YY = std::move(ne.YY),
                        FF = std::move(ne.FF);

  // Column scaling to unit diagonal, optional ridge.
  Eigen::VectorXd s = G.diagonal().cwiseSqrt();
  for (Eigen::Index i = 0; i < nreg; ++i)
    if (!(s(i) > 0)) s(i) = 1.0;
  const Eigen::VectorXd sinv = s.cwiseInverse();
  Eigen::MatrixXd Gs = sinv.asDiagonal() * G * sinv.asDiagonal();
  if (options.ridge > 0) Gs.diagonal().array() += options.ridge;
  const Eigen::MatrixXd PYs = sinv.asDiagonal() * PY;

  // Cholesky of the scaled Gram matrix, stopped at the first column that is
  // (numerically) a combination of the previous ones. Because the regressor is
  // nested in p, every prefix up to that column is a valid factor.
  Eigen::MatrixXd Lf;
  const Eigen::Index valid = cholesky_prefix(Gs, options.min_rcond, &Lf, cancel);
  const Eigen::Index len_min = hd + static_cast<Eigen::Index>(std::max(1, p_lo)) * w;
  if (valid < std::min<Eigen::Index>(len_min, hd + w)) {
    res.status = Status::kRankDeficient;
    std::ostringstream r;
    r << "regressor column " << valid + 1 << " (" << regressor_name(data, md, c0, static_cast<int>(valid))
      << ") is a linear combination of the previous ones: the channels are collinear or not excited";
    res.message = r.str();
    return res;
  }

  int p_sel = P;
  const int p_valid = static_cast<int>((valid - hd) / w);  // largest p with a full-rank prefix
  if (options.markov_order > 0) {
    res.markov_order_rule = "given";
  } else {
    // Nested-model residuals from one factor: W = L^{-1} S^{-1} Φᵀ Y.
    const int p_top = std::min(P, p_valid);
    const Eigen::Index lv = hd + static_cast<Eigen::Index>(p_top) * w;
    const Eigen::MatrixXd Wm =
        Lf.topLeftCorner(lv, lv).triangularView<Eigen::Lower>().solve(PYs.topRows(lv));
    double best = std::numeric_limits<double>::infinity();
    const double Md = static_cast<double>(M);
    const double yy_scale = std::max(YY.trace(), 1e-300);
    for (int p = std::max(1, std::min(p_lo, p_top)); p <= p_top; ++p) {
      const Eigen::Index len = hd + static_cast<Eigen::Index>(p) * w;
      Eigen::MatrixXd rss = YY - Wm.topRows(len).transpose() * Wm.topRows(len);
      rss = 0.5 * (rss + rss.transpose());
      // Floor at roundoff so exact data gives a finite criterion.
      rss.diagonal().array() += 1e-28 * yy_scale;
      const double ld = Eigen::LDLT<Eigen::MatrixXd>(rss / Md).vectorD().array().max(1e-300).log().sum();
      const double k_par = static_cast<double>(q * len);
      const double penalty = options.criterion == "aic" ? 2.0 * k_par : std::log(Md) * k_par;
      const double crit = Md * ld + penalty;
      res.markov_order_candidates.emplace_back(p, crit);
      if (crit < best) {
        best = crit;
        p_sel = p;
      }
    }
    std::ostringstream r;
    r << "minimum " << (options.criterion == "aic" ? "AIC" : "BIC") << " of the one-step prediction error over p = "
      << std::max(1, std::min(p_lo, p_top)) << ".." << p_top << " (upper bound from max_markov_order = "
      << options.max_markov_order << ", N >= " << spp << " x regressors";
    if (p_top < P) {
      r << ", and the regressor losing rank at p = " << p_top + 1 << " (exact or noise-free data)";
    }
    r << ")";
    res.markov_order_rule = r.str();
  }
  if (options.markov_order > 0) p_sel = p_hi;
  const int p = p_sel;
  res.markov_order = p;
  // Noise-free data: the regressor lost rank within the lags factored, at or
  // right above the p used.
  if (valid < nreg && p >= p_valid) res.rank_limited = true;
  const Eigen::Index len = hd + static_cast<Eigen::Index>(p) * w;
  res.regressors = static_cast<int>(len);
  const bool use_qr = len > valid;
  if (!use_qr) {
    const Eigen::VectorXd dl = Lf.diagonal().head(len);
    res.rcond = std::pow(dl.minCoeff() / dl.maxCoeff(), 2);
  }

  Eigen::MatrixXd theta_y;  // len × q, unscaled: y(k) = θᵀ φ(k)
  Eigen::MatrixXd theta_f;  // (len − md) × m
  if (!use_qr) {
    res.solver = "cholesky";
    res.rank = static_cast<int>(len);
    const Eigen::MatrixXd Lpm = Lf.topLeftCorner(len, len);
    const Eigen::MatrixXd z = Lpm.triangularView<Eigen::Lower>().solve(PYs.topRows(len));
    theta_y = sinv.head(len).asDiagonal() * Lpm.triangularView<Eigen::Lower>().transpose().solve(z);
    res.residual_covariance = (YY - PY.topRows(len).transpose() * theta_y) / static_cast<double>(M);
  }
  if (res.has_feedback && !use_qr) {
    const Eigen::Index lf = len - md;
    Eigen::MatrixXd Lff;
    if (cholesky_prefix(Gs.block(md, md, lf, lf), options.min_rcond, &Lff, cancel) == lf) {
      const Eigen::MatrixXd PFs = sinv.segment(md, lf).asDiagonal() * PF.middleRows(md, lf);
      const Eigen::MatrixXd z = Lff.triangularView<Eigen::Lower>().solve(PFs);
      theta_f = sinv.segment(md, lf).asDiagonal() * Lff.triangularView<Eigen::Lower>().transpose().solve(z);
      res.feedback_residual_covariance = (FF - PF.middleRows(md, lf).transpose() * theta_f) / static_cast<double>(M);
    }
  }
  if (use_qr || (res.has_feedback && theta_f.size() == 0)) {
    // Explicit regressor, column-pivoted QR: the rank-deficient case (noise-free
    // data with p above the observability index, or a given p that is too large).
    res.solver = "qr";
    // This rare path uses the signals themselves: centred copies when the
    // caller's means were removed on the fly above.
    Eigen::MatrixXd u_centred, y_centred;
    const Eigen::MatrixXd* uq = &u;
    const Eigen::MatrixXd* yq = &y;
    if (center != nullptr) {
      u_centred = u.colwise() - cu;
      y_centred = y.colwise() - cy;
      uq = &u_centred;
      yq = &y_centred;
      if (res.has_feedback) uf.colwise() -= cuf;
    }
    Eigen::MatrixXd Phi(M, len);
    Eigen::VectorXd col(nreg);
    for (Eigen::Index j = 0; j < M; ++j) {
      fill_regressor(*uq, *yq, P + j, p, md, c0, col.head(len));
      Phi.row(j) = (col.head(len).array() * sinv.head(len).array()).matrix().transpose();
    }
    if (use_qr) {
      Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(Phi);
      qr.setThreshold(1e-10);
      res.rank = static_cast<int>(qr.rank());
      const Eigen::MatrixXd Yt = yq->middleCols(P, M).transpose();
      theta_y = sinv.head(len).asDiagonal() * qr.solve(Yt);
      const Eigen::MatrixXd Ey = Yt - Phi * (s.head(len).asDiagonal() * theta_y);
      res.residual_covariance = Ey.transpose() * Ey / static_cast<double>(M);
    }
    if (res.has_feedback) {
      const Eigen::Index lf = len - md;
      Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qf(Phi.rightCols(lf));
      qf.setThreshold(1e-10);
      const Eigen::MatrixXd Ft = uf.middleCols(P, M).transpose();
      theta_f = sinv.segment(md, lf).asDiagonal() * qf.solve(Ft);
      const Eigen::MatrixXd Ef = Ft - Phi.rightCols(lf) * (s.segment(md, lf).asDiagonal() * theta_f);
      res.feedback_residual_covariance = Ef.transpose() * Ef / static_cast<double>(M);
    }
    if (res.rank < len) {
      std::ostringstream r;
      r << "the regressor has rank " << res.rank << " < " << len << " parameters at markov order " << p
        << ": the least-squares solution is not unique (expected on noise-free data, where the system Markov "
           "parameters are still exact but the observer gain is not); with noisy data, add excitation on r "
           "or lower markov_order";
      res.message = r.str();
    }
  }
  if (!theta_y.allFinite() || (res.has_feedback && !theta_f.allFinite())) {
    res.status = Status::kRankDeficient;
    res.message = "least-squares solution is not finite (regressor ill-conditioned)";
    return res;
  }

  res.D = md > 0 ? Eigen::MatrixXd(theta_y.topRows(md).transpose()) : Eigen::MatrixXd::Zero(q, m);
  res.offset = c0 > 0 ? Eigen::VectorXd(theta_y.row(md).transpose()) : Eigen::VectorXd::Zero(q);
  if (res.has_feedback)
    res.feedback_offset = c0 > 0 ? Eigen::VectorXd(theta_f.row(0).transpose()) : Eigen::VectorXd::Zero(m);
  res.alpha.resize(p);
  res.beta.resize(p);
  for (int i = 1; i <= p; ++i) {
    const Eigen::Index off = hd + static_cast<Eigen::Index>(i - 1) * w;
    res.alpha[i - 1] = theta_y.middleRows(off, m).transpose();
    res.beta[i - 1] = theta_y.middleRows(off + m, q).transpose();
    if (res.has_feedback) {
      const Eigen::Index offf = c0 + static_cast<Eigen::Index>(i - 1) * w;
      res.d.push_back(theta_f.middleRows(offf, m).transpose());
      res.c.push_back(theta_f.middleRows(offf + m, q).transpose());
    }
  }
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
