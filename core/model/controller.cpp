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

Eigen::MatrixXd closed_loop_matrix(const StateSpace& p, const Controller& k) {
  const Eigen::Index n = p.order(), m = p.num_inputs(), q = p.num_outputs();
  const Eigen::MatrixXd D = p.D.size() ? p.D : Eigen::MatrixXd::Zero(q, m);
  if (k.form == Controller::Form::kStateSpace) {
    const Eigen::Index nc = k.Ac.rows();
    const Eigen::MatrixXd Dy = k.Dc.rightCols(q), Bcy = k.Bc.rightCols(q);
    // u = M (Cc xc + Dy C x), M = (I − Dy D)⁻¹.
    const Eigen::FullPivLU<Eigen::MatrixXd> lu(Eigen::MatrixXd::Identity(m, m) - Dy * D);
    if (!lu.isInvertible()) return Eigen::MatrixXd();
    const Eigen::MatrixXd M = lu.inverse();
    const Eigen::MatrixXd Ux = M * Dy * p.C, Uc = M * k.Cc;  // u in terms of x and xc
    Eigen::MatrixXd T(n + nc, n + nc);
    T.topLeftCorner(n, n) = p.A + p.B * Ux;
    T.topRightCorner(n, nc) = p.B * Uc;
    T.bottomLeftCorner(nc, n) = Bcy * (p.C + D * Ux);
    T.bottomRightCorner(nc, nc) = k.Ac + Bcy * D * Uc;
    return T;
  }
  if (k.form != Controller::Form::kArx) return Eigen::MatrixXd();
  // u(k) = H z(k) over the histories, y(k) = C x(k) + D u(k).
  const Eigen::Index P = static_cast<Eigen::Index>(k.arx_d.size());
  const Eigen::Index hu = n, hy = n + P * m, N = n + P * (m + q);
  Eigen::MatrixXd H = Eigen::MatrixXd::Zero(m, N);
  for (Eigen::Index i = 0; i < P; ++i) {
    H.block(0, hu + i * m, m, m) = k.arx_d[static_cast<size_t>(i)];
    H.block(0, hy + i * q, m, q) = k.arx_c[static_cast<size_t>(i)];
  }
  Eigen::MatrixXd T = Eigen::MatrixXd::Zero(N, N);
  T.topLeftCorner(n, n) = p.A;
  T.topRows(n) += p.B * H;
  if (P > 0) {
    T.block(hu, 0, m, N) = H;  // the newest u
    for (Eigen::Index i = 1; i < P; ++i) T.block(hu + i * m, hu + (i - 1) * m, m, m).setIdentity();
    T.block(hy, 0, q, n) = p.C;  // the newest y
    T.block(hy, 0, q, N) += D * H;
    for (Eigen::Index i = 1; i < P; ++i) T.block(hy + i * q, hy + (i - 1) * q, q, q).setIdentity();
  }
  return T;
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
    p_ = static_cast<Eigen::Index>(controller.arx_d.size());
    theta_.resize(m, p_ * (m + q));
    for (Eigen::Index i = 1; i <= p_; ++i) {
      const Eigen::Index col = (p_ - i) * (m + q);
      theta_.block(0, col, m, m) = controller.arx_d[static_cast<size_t>(i - 1)];
      theta_.block(0, col + m, m, q) = controller.arx_c[static_cast<size_t>(i - 1)];
    }
    hist_.setZero(m + q, p_ + samples);
  }
}

Eigen::VectorXd ControllerRunner::feedforward(const Eigen::VectorXd& r) const {
  Eigen::VectorXd u(c_.num_references);
  feedforward_into(r.data(), u);
  return u;
}

void ControllerRunner::feedforward_into(const double* r, Eigen::VectorXd& u) const {
  const Eigen::Index m = c_.num_references;
  if (u.size() != m) u.resize(m);
  if (c_.form == Controller::Form::kStateSpace) {
    u.noalias() = c_.Cc * xc_;
    u.noalias() += Dr_ * Eigen::Map<const Eigen::VectorXd>(r, Dr_.cols());
    return;
  }
  u = Eigen::Map<const Eigen::VectorXd>(r, m);
  // Columns k .. k+p−1 of hist_ are samples k−p .. k−1.
  if (p_ > 0) u.noalias() += theta_ * Eigen::Map<const Eigen::VectorXd>(hist_.data() + k_ * hist_.rows(), theta_.cols());
}

void ControllerRunner::update(const Eigen::VectorXd& r, const Eigen::VectorXd& y, const Eigen::VectorXd& u) {
  if (c_.form == Controller::Form::kStateSpace) {
    ry_ << r, y;
    xn_.resize(xc_.size());
    xn_.noalias() = c_.Ac * xc_;
    xn_.noalias() += c_.Bc * ry_;
    xc_.swap(xn_);
  } else {
    LOOPID_THROW_UNLESS(p_ + k_ < hist_.cols(), "controller stepped past its sample count");
    const Eigen::Index m = u.size();
    hist_.col(p_ + k_).head(m) = u;
    hist_.col(p_ + k_).tail(hist_.rows() - m) = y;
  }
  ++k_;
}

}  // namespace loopid
