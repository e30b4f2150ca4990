// Cause `friction`: a Coulomb level per input opposing the motion, the motion
// being one output's sample difference (measured or simulated).

#include <cmath>
#include <optional>
#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"

namespace loopid::diagnosis {

namespace {

// The correlation of the baseline's output residual j with the sign of the
// simulated motion of output j (for the evidence); none when either is zero.
std::optional<double> sign_correlation(const DiagnosisContext& c, int j) {
  const Eigen::RowVectorXd& ys = c.before.fit.signals.y.row(j);
  Eigen::RowVectorXd sg(c.N);
  sg(0) = 0;
  for (Eigen::Index k = 1; k < c.N; ++k) sg(k) = sign(ys(k) - ys(k - 1));
  const Eigen::RowVectorXd e0 = c.residual.ey.row(j).array() - c.residual.ey.row(j).mean();
  const double den = std::sqrt(e0.squaredNorm() * sg.squaredNorm());
  if (!(den > 0)) return std::nullopt;
  return e0.dot(sg) / den;
}

}  // namespace

std::vector<Candidate> fit_friction(const DiagnosisContext& c) {
  const ExtendedModel& base = c.base;
  Fitted best;
  int best_j = -1;
  bool best_measured = false;
  for (int j = 0; j < c.q; ++j)
    for (bool measured : {true, false}) {
      Family f;
      f.cause = Cause::kFriction;
      f.theta0 = Eigen::VectorXd::Zero(c.m);
      f.typical = c.ustd;
      f.make = [&base, j, measured](const Eigen::VectorXd& th) {
        ExtendedModel e = base;
        e.friction = th.cwiseAbs();
        e.velocity_output = j;
        e.velocity_measured = measured;
        return e;
      };
      Fitted r = fit_family(f, c, c.options.max_iterations, &c.base_basis);
      if (r.cost < best.cost) {
        best = std::move(r);
        best_j = j;
        best_measured = measured;
      }
      c.check();
    }
  if (best_j < 0) return {};
  const Eigen::VectorXd level = best.theta.cwiseAbs();
  std::ostringstream ev;
  ev << "fitted Coulomb level [" << vec_list(level) << "] opposing the motion of " << c.out_name(best_j) << " (its "
     << (best_measured ? "measured" : "simulated") << " sample difference)";
  if (c.residual.finite) {
    if (const std::optional<double> rho = sign_correlation(c, best_j))
      ev << "; residual correlation with the sign of the motion " << fmt(*rho, 2);
  }
  return {Candidate{Cause::kFriction, best.model, best.cost, {{"level", to_vec(level)}},
                    c.out_name(best_j) + (best_measured ? " difference (measured)" : " difference (simulated)"),
                    ev.str()}};
}

}  // namespace loopid::diagnosis
