#include "core/model/controller.hpp"

#include <sstream>

#include "core/model/status.hpp"

namespace loopid {

int Controller::order() const {
  if (form == Form::kStateSpace) return static_cast<int>(Ac.rows());
  if (form == Form::kArx) return static_cast<int>(arx_d.size()) * (num_references + num_outputs);
  return 0;
}

void Controller::check_consistent() const {
  const int w = num_references + num_outputs;
  std::ostringstream why;
  if (form == Form::kStateSpace) {
    const Eigen::Index nc = Ac.rows();
    if (Ac.cols() != nc) why << "Ac not square; ";
    if (Bc.rows() != nc || Bc.cols() != w) why << "Bc is " << Bc.rows() << "x" << Bc.cols() << ", expected " << nc << "x" << w << "; ";
    if (Cc.cols() != nc || Cc.rows() != num_references) why << "Cc is " << Cc.rows() << "x" << Cc.cols() << "; ";
    if (Dc.rows() != num_references || Dc.cols() != w) why << "Dc is " << Dc.rows() << "x" << Dc.cols() << "; ";
  } else if (form == Form::kArx) {
    if (arx_d.size() != arx_c.size()) why << "d and c lengths differ; ";
    for (size_t i = 0; i < arx_d.size(); ++i) {
      if (arx_d[i].rows() != num_references || arx_d[i].cols() != num_references) why << "d_" << i + 1 << " size; ";
      if (arx_c[i].rows() != num_references || arx_c[i].cols() != num_outputs) why << "c_" << i + 1 << " size; ";
    }
  }
  const std::string s = why.str();
  LOOPID_THROW_UNLESS(s.empty(), s);
}

Controller observer_state_feedback(const StateSpace& plant, const Eigen::MatrixXd& F, const Eigen::MatrixXd& L) {
  const Eigen::Index n = plant.order(), m = plant.num_inputs(), q = plant.num_outputs();
  LOOPID_THROW_UNLESS(F.rows() == m && F.cols() == n,
                      "F is " + std::to_string(F.rows()) + "x" + std::to_string(F.cols()) + ", expected " +
                          std::to_string(m) + "x" + std::to_string(n));
  LOOPID_THROW_UNLESS(L.rows() == n && L.cols() == q,
                      "L is " + std::to_string(L.rows()) + "x" + std::to_string(L.cols()) + ", expected " +
                          std::to_string(n) + "x" + std::to_string(q));
  // u = r − F x̂;  x̂+ = A x̂ + B u + L (y − C x̂) = (A − B F − L C) x̂ + B r + L y.
  Controller c;
  c.origin = "given observer_state_feedback";
  c.form = Controller::Form::kStateSpace;
  c.num_references = static_cast<int>(m);
  c.num_outputs = static_cast<int>(q);
  c.Ac = plant.A - plant.B * F - L * plant.C;
  c.Bc.resize(n, m + q);
  c.Bc << plant.B, L;
  c.Cc = -F;
  c.Dc = Eigen::MatrixXd::Zero(m, m + q);
  c.Dc.leftCols(m).setIdentity();
  return c;
}

Controller state_space_controller(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& C,
                                  const Eigen::MatrixXd& D, const std::vector<int>& input_map, int m, int q) {
  LOOPID_THROW_UNLESS(B.cols() == static_cast<Eigen::Index>(input_map.size()) &&
                          D.cols() == static_cast<Eigen::Index>(input_map.size()),
                      "controller has " + std::to_string(B.cols()) + " inputs but " +
                          std::to_string(input_map.size()) + " are listed");
  LOOPID_THROW_UNLESS(C.rows() == m && D.rows() == m,
                      "controller has " + std::to_string(C.rows()) + " outputs, the plant " + std::to_string(m) +
                          " inputs");
  Controller c;
  c.origin = "given state_space";
  c.form = Controller::Form::kStateSpace;
  c.num_references = m;
  c.num_outputs = q;
  c.Ac = A;
  c.Cc = C;
  c.Bc = Eigen::MatrixXd::Zero(A.rows(), m + q);
  c.Dc = Eigen::MatrixXd::Zero(m, m + q);
  for (size_t j = 0; j < input_map.size(); ++j) {
    const int idx = input_map[j];
    LOOPID_THROW_UNLESS(idx >= 0 && idx < m + q, "controller input index " + std::to_string(idx) + " out of range");
    c.Bc.col(idx) += B.col(static_cast<Eigen::Index>(j));
    c.Dc.col(idx) += D.col(static_cast<Eigen::Index>(j));
  }
  c.check_consistent();
  return c;
}

Controller arx_controller(const std::vector<Eigen::MatrixXd>& d, const std::vector<Eigen::MatrixXd>& c) {
  LOOPID_THROW_UNLESS(!d.empty() && d.size() == c.size(), "d and c must have the same nonzero length");
  Controller k;
  k.origin = "identified (OCID feedback regression)";
  k.form = Controller::Form::kArx;
  k.num_references = static_cast<int>(d[0].rows());
  k.num_outputs = static_cast<int>(c[0].cols());
  k.arx_d = d;
  k.arx_c = c;
  k.check_consistent();
  return k;
}

ControllerRunner::ControllerRunner(const Controller& controller, Eigen::Index samples, const Eigen::VectorXd& xc0)
    : c_(controller) {
  LOOPID_THROW_UNLESS(!controller.empty(), "no controller to close the loop with");
  const int m = controller.num_references, q = controller.num_outputs;
  if (controller.form == Controller::Form::kStateSpace) {
    Dr_ = controller.Dc.leftCols(m);
    Dy_ = controller.Dc.rightCols(q);
    if (xc0.size() == 0) {
      xc_ = Eigen::VectorXd::Zero(controller.Ac.rows());
    } else {
      LOOPID_THROW_UNLESS(xc0.size() == controller.Ac.rows(), "controller initial state has " +
                                                                 std::to_string(xc0.size()) + " entries, expected " +
                                                                 std::to_string(controller.Ac.rows()));
      xc_ = xc0;
    }
    ry_.resize(m + q);
  } else {
    Dy_ = Eigen::MatrixXd::Zero(m, q);
    u_hist_.setZero(m, samples);
    y_hist_.setZero(q, samples);
  }
}

Eigen::VectorXd ControllerRunner::feedforward(const Eigen::VectorXd& r) const {
  if (c_.form == Controller::Form::kStateSpace) return c_.Cc * xc_ + Dr_ * r;
  Eigen::VectorXd u = r;
  const Eigen::Index p = static_cast<Eigen::Index>(c_.arx_d.size());
  for (Eigen::Index i = 1; i <= p && i <= k_; ++i) {
    u.noalias() += c_.arx_d[i - 1] * u_hist_.col(k_ - i);
    u.noalias() += c_.arx_c[i - 1] * y_hist_.col(k_ - i);
  }
  return u;
}

void ControllerRunner::update(const Eigen::VectorXd& r, const Eigen::VectorXd& y, const Eigen::VectorXd& u) {
  if (c_.form == Controller::Form::kStateSpace) {
    ry_ << r, y;
    xc_ = c_.Ac * xc_ + c_.Bc * ry_;
  } else {
    LOOPID_THROW_UNLESS(k_ < u_hist_.cols(), "controller stepped past its sample count");
    u_hist_.col(k_) = u;
    y_hist_.col(k_) = y;
  }
  ++k_;
}

}  // namespace loopid
