#pragma once
/// \file stages.hpp
/// Internal to the recursive method: the stages of `recursive_estimate` in
/// stages.cpp (instrument choice, stage 2, the model from θ). Readers start at
/// core/methods/recursive.hpp.

#include <Eigen/Dense>
#include <vector>

#include "core/methods/recursive.hpp"
#include "core/methods/recursive/regressors.hpp"

namespace loopid::recursive_detail {

/// The instruments: resolves kAuto, builds z (`basis`) and the stage-1 ζ_i
/// (empty `zeta`: least squares); sets the instrument fields of `res`. False (status
/// kInvalidInput in `res`) when the reference is asked for and the data have none.
bool choose_instruments(const RecursiveOptions& options, const Dataset& d, const FreeRegressors& reg, Eigen::Index start,
                        const CancelToken* cancel, RecursiveResult* res, std::vector<Eigen::MatrixXd>* zeta, Eigen::MatrixXd* basis);

/// Stage 2 (when there are instruments and `refinement_passes` > 0): the
/// refined IV from the stage-1 `reduced` θ_i, with the noise-free simulated
/// regressors as instruments where the loop can be simulated; sets
/// theta_refined, prefilter_order, refinement_passes and refinement_rule.
void refine_stage(const RecursiveOptions& options, const Dataset& d, const FreeRegressors& reg,
                  const std::vector<Eigen::MatrixXd>& zeta, const std::vector<Eigen::MatrixXd>& phi_full, Eigen::Index start,
                  std::vector<Eigen::VectorXd>* reduced, RecursiveResult* res, const CancelToken* cancel);

/// The model from the chosen θ (refined, batch or final), the fixed pair, the
/// offsets c_i and the equilibrium they imply, then K (fitted or D(θ)).
void model_from_theta(const RecursiveOptions& options, const Dataset& d, Eigen::Index start, const CancelToken* cancel,
                      RecursiveResult* res);

}  // namespace loopid::recursive_detail
