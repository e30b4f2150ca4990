#include "core/okid/arx.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <vector>

#include "core/model/checks.hpp"

namespace loopid {

const char* to_string(InformationCriterion criterion) {
  switch (criterion) {
    case InformationCriterion::kAic: return "aic";
    case InformationCriterion::kBic: return "bic";
  }
  return "unknown";
}

bool parse_information_criterion(const std::string& name, InformationCriterion* criterion) {
  for (InformationCriterion c : {InformationCriterion::kAic, InformationCriterion::kBic})
    if (name == to_string(c)) {
      *criterion = c;
      return true;
    }
  return false;
}

bool ArxOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.at_least("markov_order", markov_order, 0);
  check.at_least("min_markov_order", min_markov_order, 0);
  check.at_least("max_markov_order", max_markov_order, 1);
  check.that(max_markov_order >= min_markov_order, "max_markov_order", max_markov_order,
             ">= min_markov_order = " + std::to_string(min_markov_order));
  check.that(std::isfinite(samples_per_parameter) && samples_per_parameter >= 1.0, "samples_per_parameter",
             samples_per_parameter, "finite and >= 1");
  check.that(std::isfinite(ridge) && ridge >= 0.0, "ridge", ridge, "finite and >= 0");
  check.that(min_rcond >= 0.0 && min_rcond < 1.0, "min_rcond", min_rcond, "in [0, 1)");
  check.that(std::string(to_string(criterion)) != "unknown", "criterion", static_cast<int>(criterion), "aic or bic");
  check.at_least("threads", threads, 0);
  return check.result(why);
}

int arx_markov_order_limit(Eigen::Index samples, int inputs, int outputs, const ArxOptions& options,
                           bool estimate_feedthrough) {
  const int hd = (estimate_feedthrough ? inputs : 0) + (options.estimate_offset ? 1 : 0), w = inputs + outputs;
  const double spp = options.samples_per_parameter;
  return static_cast<int>(std::floor((static_cast<double>(samples) - spp * hd) / (1.0 + spp * w)));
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
// Polls `cancel` as the columns' work adds up (a large p makes this the
// longest step).
Eigen::Index cholesky_prefix(const Eigen::MatrixXd& G, double tol, Eigen::MatrixXd* Lout,
                             const CancelToken* cancel = nullptr) {
  const Eigen::Index n = G.rows();
  Eigen::MatrixXd& L = *Lout;
  L.setZero(n, n);
  CancelPoller poller(cancel, "ARX Cholesky");
  for (Eigen::Index j = 0; j < n; ++j) {
    poller.work(static_cast<double>((n - j) * (j + 1)));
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

/// The name of channel j: names[j], else prefix + (j + 1) ("u1", "y2").
std::string channel_name(const std::vector<std::string>& names, const char* prefix, int j) {
  return j < static_cast<int>(names.size()) ? names[j] : prefix + std::to_string(j + 1);
}

std::string regressor_name(const Dataset& data, int md, int c0, int index) {
  const int m = data.num_inputs(), q = data.num_outputs(), w = m + q;
  if (c0 > 0 && index == md) return "constant";
  if (index > md) index -= c0;
  if (index < md) return channel_name(data.input_names, "u", index) + "(k)";
  const int lag = (index - md) / w + 1, c = (index - md) % w;
  return (c < m ? channel_name(data.input_names, "u", c) : channel_name(data.output_names, "y", c - m)) + "(k-" +
         std::to_string(lag) + ")";
}

/// Regressor layout of the y equation: [u(k) (md = m entries, with
/// feedthrough); 1 (c0 = 1 entry, with the offset); v(k−1); …; v(k−p)],
/// v = [u; y]; the feedback equation uses the columns from md on.
struct ArxLayout {
  int m, q, w, md, c0, hd;
  ArxLayout(int inputs, int outputs, bool feedthrough, bool offset)
      : m(inputs), q(outputs), w(inputs + outputs), md(feedthrough ? inputs : 0), c0(offset ? 1 : 0), hd(md + c0) {}
  /// Regressors of order p.
  Eigen::Index length(int p) const { return hd + static_cast<Eigen::Index>(p) * w; }
};

/// The channel centres removed on the fly: the caller's means, else zero.
struct ArxCentres {
  Eigen::VectorXd u, y, uf;
  bool given = false;  ///< the caller passed means (else all zero)
};

Eigen::VectorXd centre_of(const Eigen::VectorXd* mean, Eigen::Index rows) {
  return mean != nullptr && mean->size() == rows ? *mean : Eigen::VectorXd(Eigen::VectorXd::Zero(rows));
}

/// The checks of the signals: channels present, excitation of u, y (and of
/// r for the feedback regression), the feedback signal. Sets the centres and
/// u_f (the feedback signal, when regressed).
Status check_signals(const Dataset& data, const ArxOptions& options, const DetrendInfo* center, ArxCentres* c,
                     Eigen::MatrixXd* uf, ArxResult* res) {
  const int m = data.num_inputs(), q = data.num_outputs();
  if (m == 0 || q == 0) return fail(res, Status::kInvalidInput, "need at least one input and one output channel");
  c->given = center != nullptr;
  c->u = centre_of(center ? &center->u_mean : nullptr, m);
  c->y = centre_of(center ? &center->y_mean : nullptr, q);
  for (int j = 0; j < m; ++j)
    if (channel_spread(data.u.row(j), c->u(j)) < 1e-12)
      return fail(res, Status::kNoExcitation,
                  "input " + channel_name(data.input_names, "u", j) + " is constant: no excitation");
  for (int j = 0; j < q; ++j)
    if (channel_spread(data.y.row(j), c->y(j)) < 1e-14)
      return fail(res, Status::kNoExcitation,
                  "output " + channel_name(data.output_names, "y", j) + " is constant: nothing to identify");
  if (options.feedback_regression && data.has_reference()) {
    bool any = false;
    const Eigen::VectorXd cr = centre_of(center ? &center->r_mean : nullptr, data.r.rows());
    for (Eigen::Index j = 0; j < data.r.rows(); ++j) any = any || channel_spread(data.r.row(j), cr(j)) >= 1e-12;
    if (!any)
      return fail(res, Status::kNoExcitation,
                  "the reference r is constant: the closed loop is not excited (OCID needs excitation on r)");
  }
  c->uf = Eigen::VectorXd::Zero(options.feedback_regression ? m : 0);
  if (options.feedback_regression) {
    *uf = data.feedback();
    if (uf->rows() != m) return fail(res, Status::kInvalidInput, "OCID needs the feedback signal u_f (or both r and u)");
    res->has_feedback = true;
    if (center != nullptr) {
      if (data.has_feedback()) c->uf = centre_of(&center->uf_mean, m);
      else c->uf = c->u - centre_of(&center->r_mean, m);  // u_f = u − r
    }
  }
  return Status::kSuccess;
}

/// The Markov orders considered: [p_lo, p_hi] (p_lo = p_hi for a given p),
/// and P ≥ p_hi, the lags factored (p_hi + 1 for a given p when the data
/// allow: a probe for rank loss right above p).
struct OrderRange {
  int p_lo = 0, p_hi = 0, P = 0;
  bool probe = false;
};

Status markov_order_range(const ArxOptions& options, Eigen::Index N, const ArxLayout& l, bool feedthrough,
                          OrderRange* r, ArxResult* res) {
  const double spp = options.samples_per_parameter;
  const int p_data = arx_markov_order_limit(N, l.m, l.q, options, feedthrough);
  if (options.markov_order > 0) {
    r->p_lo = r->p_hi = options.markov_order;
    const Eigen::Index rows = N - r->p_hi;
    const Eigen::Index nreg = l.length(r->p_hi);
    if (rows < 2 * nreg) {
      std::ostringstream s;
      s << "N = " << N << " samples is too few for markov order p = " << r->p_hi << " with " << l.m
        << " inputs and " << l.q << " outputs: the regression has " << nreg
        << " parameters per output and needs at least " << 2 * nreg + r->p_hi << " samples (N >> p(m+q))";
      return fail(res, Status::kNotEnoughData, s.str());
    }
  } else {
    r->p_hi = std::min(options.max_markov_order, p_data);
    const int p_min = options.min_markov_order > 0 ? options.min_markov_order : std::max(10, (20 + l.q - 1) / l.q);
    r->p_lo = std::min(p_min, r->p_hi);
    if (r->p_hi < 1) {
      std::ostringstream s;
      s << "N = " << N << " samples is too few for any observer model with " << l.m << " inputs and " << l.q
        << " outputs (need about " << static_cast<int>(spp * (l.hd + l.w) + 2) << ")";
      return fail(res, Status::kNotEnoughData, s.str());
    }
  }
  // With a given p, one more lag is factored (when the data allow) only to
  // see whether the regressor loses rank right above p (noise-free data).
  r->probe = options.markov_order > 0 && N - (r->p_hi + 1) >= 2 * l.length(r->p_hi + 1);
  r->P = r->probe ? r->p_hi + 1 : r->p_hi;
  return Status::kSuccess;
}

/// The normal equations at P lags, scaled to a unit diagonal (Gs = S⁻¹ G S⁻¹
/// + ridge·I, PYs = S⁻¹ PY), and the Cholesky factor L of Gs up to its first
/// dependent column (`valid` columns).
struct ScaledNormalEquations {
  Eigen::MatrixXd G, PY, PF, YY, FF;
  Eigen::VectorXd s, sinv;
  Eigen::MatrixXd Gs, PYs, L;
  Eigen::Index valid = 0;
};

void factor_normal_equations(const Dataset& data, const Eigen::MatrixXd& uf, const ArxCentres& c,
                             const ArxOptions& options, const ArxLayout& l, int P, const CancelToken* cancel,
                             ScaledNormalEquations* ne, ArxResult* res) {
  Eigen::VectorXd centre_all;
  if (c.given) {
    centre_all.resize(l.w + c.uf.size());
    centre_all << c.u, c.y, c.uf;
  }
  ArxNormalEquations sums = arx_normal_equations(data.u, data.y, res->has_feedback ? uf : Eigen::MatrixXd(), P,
                                                 l.md > 0, l.c0 > 0, options.threads, cancel, centre_all);
  res->threads = sums.threads;
  ne->G = std::move(sums.G);
  ne->PY = std::move(sums.PY);
  ne->PF = std::move(sums.PF);
  ne->YY = std::move(sums.YY);
  ne->FF = std::move(sums.FF);
  // Column scaling to unit diagonal, optional ridge.
  const Eigen::Index nreg = l.length(P);
  ne->s = ne->G.diagonal().cwiseSqrt();
  for (Eigen::Index i = 0; i < nreg; ++i)
    if (!(ne->s(i) > 0)) ne->s(i) = 1.0;
  ne->sinv = ne->s.cwiseInverse();
  ne->Gs = ne->sinv.asDiagonal() * ne->G * ne->sinv.asDiagonal();
  if (options.ridge > 0) ne->Gs.diagonal().array() += options.ridge;
  ne->PYs = ne->sinv.asDiagonal() * ne->PY;
  // Cholesky of the scaled Gram matrix, stopped at the first column that is
  // (numerically) a combination of the previous ones. Because the regressor is
  // nested in p, every prefix up to that column is a valid factor.
  ne->valid = cholesky_prefix(ne->Gs, options.min_rcond, &ne->L, cancel);
}

/// The automatic Markov order: the minimum of the criterion over p_lo … the
/// largest p with a full-rank prefix, all from the one factor (nested-model
/// residuals W = L⁻¹ S⁻¹ Φᵀ Y). Fills the candidates and the rule; returns p.
int choose_markov_order(const ArxOptions& options, const ArxLayout& l, const OrderRange& range, int p_valid,
                        const ScaledNormalEquations& ne, ArxResult* res) {
  int p_sel = range.P;
  const int p_top = std::min(range.P, p_valid);
  const Eigen::Index lv = l.length(p_top);
  const Eigen::MatrixXd Wm = ne.L.topLeftCorner(lv, lv).triangularView<Eigen::Lower>().solve(ne.PYs.topRows(lv));
  double best = std::numeric_limits<double>::infinity();
  const double Md = static_cast<double>(res->rows);
  const double yy_scale = std::max(ne.YY.trace(), 1e-300);
  const bool aic = options.criterion == InformationCriterion::kAic;
  for (int p = std::max(1, std::min(range.p_lo, p_top)); p <= p_top; ++p) {
    const Eigen::Index len = l.length(p);
    Eigen::MatrixXd rss = ne.YY - Wm.topRows(len).transpose() * Wm.topRows(len);
    rss = 0.5 * (rss + rss.transpose());
    // Floor at roundoff so exact data gives a finite criterion.
    rss.diagonal().array() += 1e-28 * yy_scale;
    const double ld = Eigen::LDLT<Eigen::MatrixXd>(rss / Md).vectorD().array().max(1e-300).log().sum();
    const double k_par = static_cast<double>(l.q * len);
    const double penalty = aic ? 2.0 * k_par : std::log(Md) * k_par;
    const double crit = Md * ld + penalty;
    res->markov_order_candidates.emplace_back(p, crit);
    if (crit < best) {
      best = crit;
      p_sel = p;
    }
  }
  std::ostringstream r;
  r << "minimum " << (aic ? "AIC" : "BIC") << " of the one-step prediction error over p = "
    << std::max(1, std::min(range.p_lo, p_top)) << ".." << p_top << " (upper bound from max_markov_order = "
    << options.max_markov_order << ", N >= " << options.samples_per_parameter << " x regressors";
  if (p_top < range.P) r << ", and the regressor losing rank at p = " << p_top + 1 << " (exact or noise-free data)";
  r << ")";
  res->markov_order_rule = r.str();
  return p_sel;
}

/// Coefficients of the y equation (len × q, unscaled: y(k) = θᵀ φ(k)) and of
/// the feedback equation ((len − md) × m).
struct ArxSolution {
  Eigen::MatrixXd theta_y, theta_f;
};

/// The solution from the Cholesky factor (the usual, full-rank case); the
/// feedback equation by the factor of its own columns, left empty when they
/// lose rank.
void solve_by_cholesky(const ArxOptions& options, const ArxLayout& l, Eigen::Index len,
                       const ScaledNormalEquations& ne, const CancelToken* cancel, ArxSolution* sol, ArxResult* res) {
  const Eigen::Index M = res->rows;
  res->solver = "cholesky";
  res->rank = static_cast<int>(len);
  const Eigen::MatrixXd Lpm = ne.L.topLeftCorner(len, len);
  const Eigen::MatrixXd z = Lpm.triangularView<Eigen::Lower>().solve(ne.PYs.topRows(len));
  sol->theta_y = ne.sinv.head(len).asDiagonal() * Lpm.triangularView<Eigen::Lower>().transpose().solve(z);
  // G⁻¹ = S⁻¹ L⁻ᵀ L⁻¹ S⁻¹ (Gs = S⁻¹ G S⁻¹ = L Lᵀ).
  res->coefficient_root = ne.sinv.head(len).asDiagonal() *
                          Lpm.triangularView<Eigen::Lower>().transpose().solve(Eigen::MatrixXd::Identity(len, len));
  res->residual_covariance = (ne.YY - ne.PY.topRows(len).transpose() * sol->theta_y) / static_cast<double>(M);
  if (!res->has_feedback) return;
  const Eigen::Index lf = len - l.md;
  Eigen::MatrixXd Lff;
  if (cholesky_prefix(ne.Gs.block(l.md, l.md, lf, lf), options.min_rcond, &Lff, cancel) != lf) return;
  const Eigen::MatrixXd PFs = ne.sinv.segment(l.md, lf).asDiagonal() * ne.PF.middleRows(l.md, lf);
  const Eigen::MatrixXd zf = Lff.triangularView<Eigen::Lower>().solve(PFs);
  sol->theta_f = ne.sinv.segment(l.md, lf).asDiagonal() * Lff.triangularView<Eigen::Lower>().transpose().solve(zf);
  res->feedback_residual_covariance =
      (ne.FF - ne.PF.middleRows(l.md, lf).transpose() * sol->theta_f) / static_cast<double>(M);
}

/// Explicit regressor, column-pivoted QR: the rank-deficient case (noise-free
/// data with p above the observability index, or a given p that is too
/// large), for the y equation when `y_equation`, and for the feedback one.
void solve_by_qr(const Dataset& data, const Eigen::MatrixXd& uf_in, const ArxCentres& c, const ArxLayout& l, int p,
                 int P, Eigen::Index len, const ScaledNormalEquations& ne, bool y_equation, ArxSolution* sol,
                 ArxResult* res) {
  const Eigen::Index M = res->rows;
  res->solver = "qr";
  // This rare path uses the signals themselves: centred copies when the
  // caller's means were removed on the fly.
  Eigen::MatrixXd u_centred, y_centred, uf_centred;
  const Eigen::MatrixXd* uq = &data.u;
  const Eigen::MatrixXd* yq = &data.y;
  const Eigen::MatrixXd* uf = &uf_in;
  if (c.given) {
    u_centred = data.u.colwise() - c.u;
    y_centred = data.y.colwise() - c.y;
    uq = &u_centred;
    yq = &y_centred;
    if (res->has_feedback) {
      uf_centred = uf_in.colwise() - c.uf;
      uf = &uf_centred;
    }
  }
  Eigen::MatrixXd Phi(M, len);
  Eigen::VectorXd col(l.length(P));
  for (Eigen::Index j = 0; j < M; ++j) {
    fill_regressor(*uq, *yq, P + j, p, l.md, l.c0, col.head(len));
    Phi.row(j) = (col.head(len).array() * ne.sinv.head(len).array()).matrix().transpose();
  }
  if (y_equation) {
    Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(Phi);
    qr.setThreshold(1e-10);
    res->rank = static_cast<int>(qr.rank());
    const Eigen::MatrixXd Yt = yq->middleCols(P, M).transpose();
    sol->theta_y = ne.sinv.head(len).asDiagonal() * qr.solve(Yt);
    const Eigen::MatrixXd Ey = Yt - Phi * (ne.s.head(len).asDiagonal() * sol->theta_y);
    res->residual_covariance = Ey.transpose() * Ey / static_cast<double>(M);
  }
  if (res->has_feedback) {
    const Eigen::Index lf = len - l.md;
    Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qf(Phi.rightCols(lf));
    qf.setThreshold(1e-10);
    const Eigen::MatrixXd Ft = uf->middleCols(P, M).transpose();
    sol->theta_f = ne.sinv.segment(l.md, lf).asDiagonal() * qf.solve(Ft);
    const Eigen::MatrixXd Ef = Ft - Phi.rightCols(lf) * (ne.s.segment(l.md, lf).asDiagonal() * sol->theta_f);
    res->feedback_residual_covariance = Ef.transpose() * Ef / static_cast<double>(M);
  }
  if (res->rank < len) {
    std::ostringstream r;
    r << "the regressor has rank " << res->rank << " < " << len << " parameters at markov order " << p
      << ": the least-squares solution is not unique (expected on noise-free data, where the system Markov "
         "parameters are still exact but the observer gain is not); with noisy data, add excitation on r "
         "or lower markov_order";
    res->message = r.str();
  }
}

/// D, the offsets and α_i, β_i (d_i, c_i) from the solution at order p.
void unpack_coefficients(const ArxSolution& sol, const ArxLayout& l, int p, ArxResult* res) {
  const Eigen::MatrixXd& theta_y = sol.theta_y;
  const Eigen::MatrixXd& theta_f = sol.theta_f;
  res->feedthrough_rows = static_cast<int>(l.md);
  res->offset_rows = static_cast<int>(l.c0);
  res->D = l.md > 0 ? Eigen::MatrixXd(theta_y.topRows(l.md).transpose()) : Eigen::MatrixXd::Zero(l.q, l.m);
  res->offset = l.c0 > 0 ? Eigen::VectorXd(theta_y.row(l.md).transpose()) : Eigen::VectorXd::Zero(l.q);
  if (res->has_feedback)
    res->feedback_offset = l.c0 > 0 ? Eigen::VectorXd(theta_f.row(0).transpose()) : Eigen::VectorXd::Zero(l.m);
  res->alpha.resize(p);
  res->beta.resize(p);
  for (int i = 1; i <= p; ++i) {
    const Eigen::Index off = l.hd + static_cast<Eigen::Index>(i - 1) * l.w;
    res->alpha[i - 1] = theta_y.middleRows(off, l.m).transpose();
    res->beta[i - 1] = theta_y.middleRows(off + l.m, l.q).transpose();
    if (res->has_feedback) {
      const Eigen::Index offf = l.c0 + static_cast<Eigen::Index>(i - 1) * l.w;
      res->d.push_back(theta_f.middleRows(offf, l.m).transpose());
      res->c.push_back(theta_f.middleRows(offf + l.m, l.q).transpose());
    }
  }
}

/// The stages of fit_arx after the option and data checks.
Status fit_arx_stages(const Dataset& data, const ArxOptions& options, const CancelToken* cancel,
                      const DetrendInfo* center, bool estimate_feedthrough, ArxResult* res) {
  const ArxLayout l(data.num_inputs(), data.num_outputs(), estimate_feedthrough, options.estimate_offset);
  const Eigen::Index N = data.samples();
  ArxCentres centres;
  Eigen::MatrixXd uf;
  if (check_signals(data, options, center, &centres, &uf, res) != Status::kSuccess) return res->status;
  OrderRange range;
  if (markov_order_range(options, N, l, estimate_feedthrough, &range, res) != Status::kSuccess) return res->status;
  const int P = range.P;
  res->rank_probe = range.probe;
  const Eigen::Index nreg = l.length(P);
  res->rows = N - P;

  // Normal equations from lagged correlations (no regressor matrix), scaled and factored.
  ScaledNormalEquations ne;
  factor_normal_equations(data, uf, centres, options, l, P, cancel, &ne, res);
  const Eigen::Index valid = ne.valid;
  if (valid < std::min<Eigen::Index>(l.length(std::max(1, range.p_lo)), l.hd + l.w)) {
    std::ostringstream r;
    r << "regressor column " << valid + 1 << " (" << regressor_name(data, l.md, l.c0, static_cast<int>(valid))
      << ") is a linear combination of the previous ones: the channels are collinear or not excited";
    return fail(res, Status::kRankDeficient, r.str());
  }

  const int p_valid = static_cast<int>((valid - l.hd) / l.w);  // largest p with a full-rank prefix
  int p = range.p_hi;
  if (options.markov_order > 0) res->markov_order_rule = "given";
  else p = choose_markov_order(options, l, range, p_valid, ne, res);
  res->markov_order = p;
  // Noise-free data: the regressor lost rank within the lags factored, at or
  // right above the p used.
  if (valid < nreg && p >= p_valid) res->rank_limited = true;
  const Eigen::Index len = l.length(p);
  res->regressors = static_cast<int>(len);
  const bool use_qr = len > valid;
  ArxSolution sol;
  if (!use_qr) {
    const Eigen::VectorXd dl = ne.L.diagonal().head(len);
    res->rcond = std::pow(dl.minCoeff() / dl.maxCoeff(), 2);
    solve_by_cholesky(options, l, len, ne, cancel, &sol, res);
  }
  if (use_qr || (res->has_feedback && sol.theta_f.size() == 0))
    solve_by_qr(data, uf, centres, l, p, P, len, ne, use_qr, &sol, res);
  if (!sol.theta_y.allFinite() || (res->has_feedback && !sol.theta_f.allFinite()))
    return fail(res, Status::kRankDeficient, "least-squares solution is not finite (regressor ill-conditioned)");
  unpack_coefficients(sol, l, p, res);
  return Status::kSuccess;
}

}  // namespace

ArxResult perturbed_arx(const ArxResult& arx, const Eigen::MatrixXd& delta) {
  ArxResult out = arx;
  const int m = arx.num_inputs, q = arx.num_outputs, md = arx.feedthrough_rows, c0 = arx.offset_rows;
  LOOPID_THROW_UNLESS(delta.cols() == q && delta.rows() == md + c0 + arx.markov_order * (m + q),
                      "perturbed_arx: delta must be regressors x outputs");
  if (md > 0) out.D += delta.topRows(md).transpose();
  if (c0 > 0) out.offset += delta.row(md).transpose();
  for (int i = 0; i < arx.markov_order; ++i) {
    const Eigen::Index off = md + c0 + static_cast<Eigen::Index>(i) * (m + q);
    out.alpha[static_cast<size_t>(i)] += delta.middleRows(off, m).transpose();
    out.beta[static_cast<size_t>(i)] += delta.middleRows(off + m, q).transpose();
  }
  return out;
}

ArxResult fit_arx(const Dataset& data, const ArxOptions& options, const CancelToken* cancel, const DetrendInfo* center,
                  bool estimate_feedthrough) {
  ArxResult res;
  if (!check_options(options, &res)) return res;
  data.check_consistent();
  res.num_inputs = data.num_inputs();
  res.num_outputs = data.num_outputs();
  res.status = fit_arx_stages(data, options, cancel, center, estimate_feedthrough, &res);
  return res;
}

}  // namespace loopid
