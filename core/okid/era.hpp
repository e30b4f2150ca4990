#pragma once
/// \file era.hpp
/// Eigensystem Realization Algorithm (seed eqs. (28)–(29); MATH.md "ERA").
///
/// Markov blocks G_k (q × w, k ≥ 1; for the stacked system/Kalman sequence
/// G_k = [Y_k Z_k], w = m + q: "approach 4" of notes §7.3). Block Hankel H(j)
/// has (i, l) block G_{i+l+1+j}, i < α block rows, l < β block columns, so H(0)
/// is qα × wβ. With H(0) = U Σ Vᵀ and the first n singular triplets:
///   A = Σ_n^{−1/2} U_nᵀ H(1) V_n Σ_n^{−1/2},
///   [B K] = first w columns of Σ_n^{1/2} V_nᵀ,
///   C = first q rows of U_n Σ_n^{1/2},   D = Y_0.
/// The realisation is balanced (Hankel-wise). Markov parameters are per
/// sample: nothing is divided by dt. A growing sequence is discounted first
/// (`EraOptions::discount`), so the singular values reflect every mode.
///
/// Order selection from the Hankel singular values σ_1 ≥ σ_2 ≥ …
/// (`select_order`): candidates n = 1..n_max scored by the log gap
/// log(σ_n / σ_{n+1}), singular values below rank_tolerance·σ_1 floored
/// there; the largest n whose gap is at least max(½ largest gap, log 2) is
/// chosen (the largest gap when none reaches log 2). The rule and all
/// candidates are reported.

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "core/model/state_space.hpp"
#include "core/model/status.hpp"

namespace loopid {

struct EraOptions {
  /// Model order; 0 = automatic from the Hankel singular values. >= 0.
  int order = 0;
  /// Largest order considered by the automatic choice; the singular vectors
  /// of max(order, max_order) + 1 are kept for `era_realize`. >= 1.
  int max_order = 30;
  /// Block rows α; 0 = automatic (see `era`). >= 0.
  int block_rows = 0;
  /// Block columns β; 0 = automatic (see `era`). >= 0.
  int block_columns = 0;
  /// Discount ρ: the Hankel matrix is built from ρ^{−k} G_k (the sequence of
  /// A/ρ) and the realisation scaled back. 0 = automatic: realise with ρ = 1;
  /// when that realisation's spectral radius r grows more than 10× across the
  /// Hankel span (r^(α+β) > 10: open-loop-unstable plants), realise again with
  /// ρ = 1.02 r. When a given order exceeds the undiscounted Hankel matrix's
  /// numerical rank (a fast mode swamps the others), ρ = 1.02 g with g the
  /// growth of ‖G_k‖ over the second half of the span. 1 = none. 0 or finite
  /// and >= 1.
  double discount = 0.0;
  /// Singular values below rank_tolerance·σ_1 are numerically zero. In (0, 1).
  double rank_tolerance = 1e-10;
  /// True when every field is in its range; otherwise `why` (may be null)
  /// gets one message per violation ("order = -1, must be >= 0"), joined by "; ".
  bool is_valid(std::string* why) const;
};

struct OrderCandidate {
  int order = 0;
  /// log(σ_n/σ_{n+1}), σ_{n+1} floored at rank_tolerance·σ_1 (larger is a clearer gap).
  double hsv_gap = 0.0;
  /// Score of the rule that chose the order (here the HSV gap, larger is better).
  double score = 0.0;
};

struct EraResult {
  Status status = Status::kNotRun;
  std::string message;
  Eigen::VectorXd hankel_singular_values;  ///< all singular values of H(0)
  int block_rows = 0, block_columns = 0;    ///< α, β used
  double discount = 1.0;                    ///< ρ used (1 = none)
  int order = 0;
  std::string order_rule;  ///< how the order was chosen
  std::vector<OrderCandidate> candidates;
  /// Realisation: A (n×n), Bw = first w columns of Σ^{1/2}Vᵀ (n×w), C (q×n).
  Eigen::MatrixXd A, Bw, C;
  /// Kept so other orders can be realised without a new SVD (`era_realize`).
  Eigen::MatrixXd U, V, H1;
  int block_height = 0, block_width = 0;  ///< q and w
};

/// Realises order n from the SVD kept in `result` (1 ≤ n ≤ rank); sets A, Bw, C, order.
void era_realize(EraResult* result, int n);

/// Runs ERA on the Markov blocks.
///
/// \param markov   G_0, G_1, …, G_K, all q × w; G_0 is ignored (D is added by
///                 the caller). α + β + 1 ≤ K is needed; with block_rows and
///                 block_columns both 0, α ≈ β ≈ (K − 1)/2, each block
///                 dimension capped at 400 rows (columns); with one of them
///                 given, the other takes the remaining K − 1 blocks.
/// \param options  order (given or automatic), Hankel sizes, discount.
/// \return A, [B K] (`Bw`), C of the chosen order, the Hankel singular
///         values, the order rule and candidates, and the SVD kept for
///         `era_realize`. status:
///  - kSuccess;
///  - kInvalidInput: `options` invalid (the message of `is_valid`), or the
///    given order is not possible with the Hankel matrix's size;
///  - kNotEnoughData: fewer than 3 blocks after G_0, or too few for α, β;
///  - kUnstable: the (discounted) Markov parameters are not finite;
///  - kRankDeficient: the order exceeds the numerical rank of H(0)
///    (σ_n ≤ rank_tolerance·σ_1).
/// \throws std::invalid_argument when the blocks G_1 … G_K differ in size.
EraResult era(const std::vector<Eigen::MatrixXd>& markov, const EraOptions& options);

/// Picks an order from singular values. Exposed for tests and for the
/// diagnosis (HSV of residual models).
int select_order(const Eigen::VectorXd& sv, int max_order, double rank_tolerance,
                 std::vector<OrderCandidate>* candidates, std::string* rule);

}  // namespace loopid
