#pragma once
/// \file controller.hpp
/// The feedback law that ran during an experiment, as one general mechanism:
/// a discrete LTI system from [r; y] to the plant input u,
///   xc(k+1) = Ac xc(k) + Bc [r(k); y(k)],   u(k) = Cc xc(k) + Dc [r(k); y(k)].
/// Both controller forms of docs/api.md and the controller identified by OCID are
/// converted to this form.

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "core/model/state_space.hpp"

namespace loopid {

struct Controller {
  /// Where the controller came from ("given state_space", "given observer_state_feedback",
  /// "identified (OCID feedback regression)", ...), reported in results.
  std::string origin;
  /// kStateSpace uses Ac..Dc; kArx evaluates u(k) = r(k) + Σ d_i u(k−i) + c_i y(k−i)
  /// directly (same input/output map, O(p·m·(m+q)) per sample instead of a dense
  /// p(m+q)-state realisation).
  enum class Form { kNone, kStateSpace, kArx } form = Form::kNone;
  Eigen::MatrixXd Ac, Bc, Cc, Dc;  ///< nc×nc, nc×(m+q), m×nc, m×(m+q)
  std::vector<Eigen::MatrixXd> arx_d;  ///< d_i, m×m, i = 1..p (kArx)
  std::vector<Eigen::MatrixXd> arx_c;  ///< c_i, m×q, i = 1..p (kArx)
  int num_references = 0;          ///< m: the first m inputs are r
  int num_outputs = 0;             ///< q: the last q inputs are y

  bool empty() const { return form == Form::kNone; }
  /// State dimension: nc for kStateSpace, p(m+q) for kArx.
  int order() const;
  void check_consistent() const;
};

/// u = r − F x̂, x̂+ = A x̂ + B u + L (y − C x̂) with the plant's A, B, C (docs/api.md).
Controller observer_state_feedback(const StateSpace& plant, const Eigen::MatrixXd& F,
                                   const Eigen::MatrixXd& L);

/// A state-space controller whose inputs are an arbitrary selection of
/// references and outputs: `input_map[j]` gives, for the controller's j-th
/// input, the index in [r; y] (0..m−1 for r, m..m+q−1 for y). Unlisted signals
/// get zero columns.
Controller state_space_controller(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B,
                                  const Eigen::MatrixXd& C, const Eigen::MatrixXd& D,
                                  const std::vector<int>& input_map, int m, int q);

/// The controller identified by the OCID feedback regression
///   u(k) = r(k) + Σ_{i=1..p} ( d_i u(k−i) + c_i y(k−i) ),
/// evaluated directly (Form::kArx); its state is the last p samples of u and y.
/// `d[i−1]` is d_i (m×m), `c[i−1]` is c_i (m×q).
Controller arx_controller(const std::vector<Eigen::MatrixXd>& d, const std::vector<Eigen::MatrixXd>& c);

/// The state transition of the loop `plant` + `controller` with r = 0, on
/// the state [x; xc] (kStateSpace) or [x; u(k−1) … u(k−p); y(k−1) … y(k−p)]
/// (kArx): its eigenvalues are the closed-loop poles. Empty when the loop is
/// algebraic and I − Dy D is singular.
Eigen::MatrixXd closed_loop_matrix(const StateSpace& plant, const Controller& controller);

/// Runs a controller sample by sample (both forms), so every closed-loop
/// simulation (linear or with an input nonlinearity) steps it the same way:
///   u(k) = feedforward(r(k)) + Dy y(k);   then update(r(k), y(k), u(k)).
/// `feedforward` is everything but the direct y(k) term (state, r(k), and for
/// the ARX form the u/y history); Dy is the controller's y-feedthrough (zero
/// for the ARX form, whose y terms start at lag 1).
class ControllerRunner {
 public:
  /// `xc0` (empty = zero) is the initial state of a kStateSpace controller;
  /// the ARX form starts with a zero history.
  ControllerRunner(const Controller& controller, Eigen::Index samples, const Eigen::VectorXd& xc0 = Eigen::VectorXd());
  Eigen::VectorXd feedforward(const Eigen::VectorXd& r) const;
  /// The same into `u` (m entries, allocated by the caller: no allocation per sample).
  void feedforward_into(const double* r, Eigen::VectorXd& u) const;
  const Eigen::MatrixXd& y_feedthrough() const { return Dy_; }
  void update(const Eigen::VectorXd& r, const Eigen::VectorXd& y, const Eigen::VectorXd& u);

 private:
  const Controller& c_;
  Eigen::MatrixXd Dr_, Dy_;
  Eigen::VectorXd xc_, ry_, xn_;
  /// ARX form: theta_ = [d_p c_p … d_1 c_1] (m × p(m+q)) and the history
  /// [u; y] column by column after p zero columns (the rig at rest), so the
  /// last p samples are one contiguous vector: u(k) = r(k) + theta_ · hist.
  Eigen::MatrixXd theta_, hist_;
  Eigen::Index p_ = 0;
  Eigen::Index k_ = 0;
};

}  // namespace loopid
