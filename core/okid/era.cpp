#include "core/okid/era.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/model/checks.hpp"

namespace loopid {

bool EraOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.at_least("order", order, 0);
  check.at_least("max_order", max_order, 1);
  check.at_least("block_rows", block_rows, 0);
  check.at_least("block_columns", block_columns, 0);
  check.that(std::isfinite(discount) && (discount == 0.0 || discount >= 1.0), "discount", discount,
             "0 (automatic) or finite and >= 1");
  check.that(rank_tolerance > 0.0 && rank_tolerance < 1.0, "rank_tolerance", rank_tolerance, "in (0, 1)");
  return check.result(why);
}

int select_order(const Eigen::VectorXd& sv, int max_order, double rank_tolerance,
                 std::vector<OrderCandidate>* candidates, std::string* rule) {
  const int len = static_cast<int>(sv.size());
  if (len == 0 || !(sv(0) > 0)) {
    if (rule) *rule = "no nonzero Hankel singular value";
    return 0;
  }
  const double floor_abs = rank_tolerance * sv(0);
  int numerical_rank = 0;
  while (numerical_rank < len && sv(numerical_rank) > floor_abs) ++numerical_rank;
  const int n_max = std::min({max_order, len - 1, std::max(numerical_rank, 1)});
  std::vector<OrderCandidate> c;
  double best = -1.0;
  for (int n = 1; n <= n_max; ++n) {
    const double next = std::max(sv(n), floor_abs);
    const double score = std::log(sv(n - 1) / next);
    c.push_back({n, score, score});
    best = std::max(best, score);
  }
  // The largest order whose gap is at least half the largest gap (and at
  // least a factor 2): a dominant slow mode gives a big first gap, but the
  // true order is where the signal part of the spectrum ends.
  const double threshold = std::max(0.5 * best, std::log(2.0));
  int chosen = 1;
  for (const auto& cand : c)
    if (cand.score >= threshold) chosen = cand.order;
  if (best < std::log(2.0)) {
    // No clear gap anywhere: take the largest gap.
    for (const auto& cand : c)
      if (cand.score == best) chosen = cand.order;
  }
  if (candidates) *candidates = c;
  if (rule) {
    std::ostringstream s;
    s << "largest order n <= " << n_max << " whose Hankel singular value gap log(s_n/s_{n+1}) is at least "
      << "max(half the largest gap, log 2) = " << threshold << "; largest gap " << best
      << "; numerical rank " << numerical_rank << " at tolerance " << rank_tolerance << " x s_1";
    *rule = s.str();
  }
  return chosen;
}

namespace {

// Hankel matrices of ρ^{−k} G_k, SVD, order and realisation (A, [B K] scaled
// back by ρ). `res` comes with the block sizes set.
EraResult era_discounted(const std::vector<Eigen::MatrixXd>& markov, const EraOptions& options, EraResult res,
                         double rho) {
  const Eigen::Index q = markov[1].rows(), w = markov[1].cols();
  const int alpha = res.block_rows, beta = res.block_columns;
  res.discount = rho;
  Eigen::MatrixXd H0(q * alpha, w * beta), H1(q * alpha, w * beta);
  for (int i = 0; i < alpha; ++i)
    for (int l = 0; l < beta; ++l) {
      const int k = i + l + 1;
      H0.block(i * q, l * w, q, w) = markov[k] * std::pow(rho, -k);
      H1.block(i * q, l * w, q, w) = markov[k + 1] * std::pow(rho, -(k + 1));
    }
  if (!H0.allFinite() || !H1.allFinite()) {
    res.status = Status::kUnstable;
    res.message = "Markov parameters are not finite (diverging recursion)";
    return res;
  }
  Eigen::BDCSVD<Eigen::MatrixXd> svd(H0, Eigen::ComputeThinU | Eigen::ComputeThinV);
  res.hankel_singular_values = svd.singularValues();
  const Eigen::VectorXd& sv = res.hankel_singular_values;
  const int max_possible = static_cast<int>(std::min(H0.rows(), H0.cols()));
  int n = options.order;
  if (n == 0) {
    n = select_order(sv, options.max_order, options.rank_tolerance, &res.candidates, &res.order_rule);
  } else {
    select_order(sv, options.max_order, options.rank_tolerance, &res.candidates, nullptr);
    res.order_rule = "given";
  }
  if (n < 1 || n > max_possible) {
    res.status = Status::kInvalidInput;
    std::ostringstream s;
    s << "order " << n << " is not possible with a " << H0.rows() << "x" << H0.cols() << " Hankel matrix";
    res.message = s.str();
    return res;
  }
  if (!(sv(n - 1) > options.rank_tolerance * sv(0))) {
    res.status = Status::kRankDeficient;
    std::ostringstream s;
    s << "order " << n << " exceeds the numerical rank of the Hankel matrix (s_" << n << "/s_1 = "
      << sv(n - 1) / sv(0) << ")";
    res.message = s.str();
    return res;
  }
  const int keep = std::min<int>(max_possible, std::max(n, options.max_order) + 1);
  res.U = svd.matrixU().leftCols(keep);
  res.V = svd.matrixV().leftCols(keep);
  res.H1 = std::move(H1);
  res.block_height = static_cast<int>(q);
  res.block_width = static_cast<int>(w);
  era_realize(&res, n);
  res.status = Status::kSuccess;
  return res;
}

}  // namespace

EraResult era(const std::vector<Eigen::MatrixXd>& markov, const EraOptions& options) {
  EraResult res;
  if (!check_options(options, &res)) return res;
  const int available = static_cast<int>(markov.size()) - 1;  // blocks 1..available
  if (available < 3) {
    fail(&res, Status::kNotEnoughData, "ERA needs at least 3 Markov parameters");
    return res;
  }
  const Eigen::Index q = markov[1].rows(), w = markov[1].cols();
  for (int k = 2; k <= available; ++k)
    LOOPID_THROW_UNLESS(markov[k].rows() == q && markov[k].cols() == w,
                        "Markov parameter " + std::to_string(k) + " is " + std::to_string(markov[k].rows()) + "x" +
                            std::to_string(markov[k].cols()) + ", the first " + std::to_string(q) + "x" +
                            std::to_string(w));
  int alpha = options.block_rows, beta = options.block_columns;
  if (alpha == 0 && beta == 0) {
    // Square-ish in blocks, using all trusted blocks (α + β + 1 ≤ available),
    // each dimension capped at 400 rows/columns.
    alpha = (available - 1) / 2;
    beta = available - 1 - alpha;
    alpha = std::min<int>(alpha, static_cast<int>(std::max<Eigen::Index>(1, 400 / q)));
    beta = std::min<int>(beta, static_cast<int>(std::max<Eigen::Index>(1, 400 / w)));
  } else if (alpha == 0) {
    alpha = available - 1 - beta;
  } else if (beta == 0) {
    beta = available - 1 - alpha;
  }
  if (alpha < 1 || beta < 1 || alpha + beta + 1 > available) {
    res.status = Status::kNotEnoughData;
    std::ostringstream s;
    s << "Hankel size alpha = " << alpha << ", beta = " << beta << " needs " << alpha + beta + 1
      << " Markov parameters, only " << available << " available";
    res.message = s.str();
    return res;
  }
  res.block_rows = alpha;
  res.block_columns = beta;
  // Growing sequences (open-loop-unstable plants) are discounted: G'_k = ρ^{−k} G_k
  // is the sequence of (A/ρ, B/ρ, C), so the Hankel singular values are not
  // swamped by the fastest-growing mode; A = ρ A', [B K] = ρ [B' K'] afterwards.
  // Automatic: realise undiscounted, and when that realisation is clearly
  // unstable redo it with ρ = 1.02 × its spectral radius.
  if (options.discount > 0.0) return era_discounted(markov, options, res, options.discount);
  const int span = res.block_rows + res.block_columns;
  EraResult plain = era_discounted(markov, options, res, 1.0);
  if (plain.status == Status::kRankDeficient) {
    // A given order beyond the numerical rank: a fast-growing mode can push
    // the others' singular values below the tolerance. Discount by the
    // sequence's own growth rate, ‖G_k‖ from the middle of the span to its end.
    const int k0 = std::max(1, span / 2), k1 = span + 1;
    const double growth = std::pow(markov[k1].norm() / std::max(markov[k0].norm(), 1e-300), 1.0 / (k1 - k0));
    if (std::isfinite(growth) && growth > 1.0) {
      EraResult grown = era_discounted(markov, options, res, 1.02 * growth);
      if (grown.status == Status::kSuccess) return grown;
    }
    return plain;
  }
  if (plain.status != Status::kSuccess || plain.A.size() == 0) return plain;
  const double radius = Eigen::EigenSolver<Eigen::MatrixXd>(plain.A, false).eigenvalues().cwiseAbs().maxCoeff();
  // Only when the fastest mode grows by more than 10× across the Hankel span
  // does it swamp the others; a lightly damped mode estimated just outside the
  // unit circle is left alone (discounting would down-weight the late Markov
  // parameters that carry its damping).
  if (!std::isfinite(radius) || !(std::log(std::max(radius, 1e-300)) * span > std::log(10.0))) return plain;
  EraResult discounted = era_discounted(markov, options, res, 1.02 * radius);
  return discounted.status == Status::kSuccess ? discounted : plain;
}

void era_realize(EraResult* r, int n) {
  LOOPID_THROW_UNLESS(n >= 1 && n <= r->U.cols(), "order " + std::to_string(n) + " outside 1.." + std::to_string(r->U.cols()));
  r->order = n;
  const Eigen::MatrixXd Un = r->U.leftCols(n);
  const Eigen::MatrixXd Vn = r->V.leftCols(n);
  const Eigen::VectorXd sq = r->hankel_singular_values.head(n).cwiseSqrt();
  const Eigen::VectorXd isq = sq.cwiseInverse();
  r->A = r->discount * (isq.asDiagonal() * (Un.transpose() * r->H1 * Vn) * isq.asDiagonal());
  r->Bw = r->discount * (sq.asDiagonal() * Vn.transpose()).leftCols(r->block_width);
  r->C = (Un * sq.asDiagonal()).topRows(r->block_height);
}

}  // namespace loopid
