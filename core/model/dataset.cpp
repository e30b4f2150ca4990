#include "core/model/dataset.hpp"

#include <sstream>
#include <stdexcept>

#include "core/model/status.hpp"

namespace loopid {

Eigen::MatrixXd Dataset::feedback() const {
  if (has_feedback()) return uf;
  if (has_reference()) return u - r;
  return Eigen::MatrixXd(0, samples());
}

Eigen::MatrixXd Dataset::reference() const {
  if (has_reference()) return r;
  if (has_feedback()) return u - uf;
  return Eigen::MatrixXd(0, samples());
}

void Dataset::check_consistent() const {
  const Eigen::Index n = y.cols();
  std::ostringstream why;
  if (u.cols() != n) why << "u has " << u.cols() << " samples, y has " << n << "; ";
  if (r.rows() > 0 && (r.cols() != n || r.rows() != u.rows()))
    why << "r is " << r.rows() << "x" << r.cols() << ", expected " << u.rows() << "x" << n << "; ";
  if (uf.rows() > 0 && (uf.cols() != n || uf.rows() != u.rows()))
    why << "uf is " << uf.rows() << "x" << uf.cols() << ", expected " << u.rows() << "x" << n << "; ";
  if (!(dt > 0)) why << "dt = " << dt << " must be positive; ";
  const std::string s = why.str();
  LOOPID_THROW_UNLESS(s.empty(), s);
}

static void fill_names(std::vector<std::string>* names, Eigen::Index count, const char* prefix) {
  if (static_cast<Eigen::Index>(names->size()) == count) return;
  names->clear();
  for (Eigen::Index i = 0; i < count; ++i) names->push_back(prefix + std::to_string(i + 1));
}

void Dataset::fill_default_names() {
  fill_names(&input_names, u.rows(), "u");
  fill_names(&output_names, y.rows(), "y");
  fill_names(&reference_names, r.rows(), "r");
  fill_names(&feedback_names, uf.rows(), "uf");
}

Dataset Dataset::segment(Eigen::Index start, Eigen::Index length) const {
  LOOPID_THROW_UNLESS(start >= 0 && length >= 0 && start + length <= samples(),
                      "segment [" + std::to_string(start) + ", " + std::to_string(start + length) +
                          ") outside 0.." + std::to_string(samples()));
  // Only the selected samples are copied (not the whole record first).
  Dataset out;
  out.dt = dt;
  out.t0 = t0 + static_cast<double>(start) * dt;
  out.input_names = input_names;
  out.output_names = output_names;
  out.reference_names = reference_names;
  out.feedback_names = feedback_names;
  out.u = u.middleCols(start, length);
  out.y = y.middleCols(start, length);
  out.r = has_reference() ? Eigen::MatrixXd(r.middleCols(start, length)) : Eigen::MatrixXd(r.rows(), length);
  out.uf = has_feedback() ? Eigen::MatrixXd(uf.middleCols(start, length)) : Eigen::MatrixXd(uf.rows(), length);
  return out;
}

static Eigen::VectorXd row_means(const Eigen::MatrixXd& x) {
  if (x.rows() == 0 || x.cols() == 0) return Eigen::VectorXd(x.rows()).setZero();
  return x.rowwise().mean();
}

Dataset remove_means(const Dataset& data, const DetrendInfo& m) {
  // Copy and subtract in one pass per signal.
  Dataset out;
  out.dt = data.dt;
  out.t0 = data.t0;
  out.input_names = data.input_names;
  out.output_names = data.output_names;
  out.reference_names = data.reference_names;
  out.feedback_names = data.feedback_names;
  auto sub = [](const Eigen::MatrixXd& x, const Eigen::VectorXd& mean, Eigen::MatrixXd* dst) {
    if (x.rows() > 0 && mean.size() == x.rows()) *dst = x.colwise() - mean;
    else *dst = x;
  };
  sub(data.u, m.u_mean, &out.u);
  sub(data.y, m.y_mean, &out.y);
  sub(data.r, m.r_mean, &out.r);
  sub(data.uf, m.uf_mean, &out.uf);
  return out;
}

DetrendInfo channel_means(const Dataset& data) {
  DetrendInfo m;
  m.u_mean = row_means(data.u);
  m.y_mean = row_means(data.y);
  m.r_mean = row_means(data.r);
  m.uf_mean = row_means(data.uf);
  // Keep u = r + u_f consistent: when u_f is derived from u − r, its mean is
  // that of u − r, which the separate means already satisfy.
  return m;
}

Dataset detrend(const Dataset& data, DetrendInfo* info) {
  const DetrendInfo m = channel_means(data);
  if (info) *info = m;
  return remove_means(data, m);
}

namespace {

/// Identification length of a split (the validation part is the rest).
Eigen::Index split_point(Eigen::Index n, double holdout) {
  LOOPID_THROW_UNLESS(holdout > 0.0 && holdout < 1.0, "holdout " + std::to_string(holdout) + " not in (0, 1)");
  const Eigen::Index n_val = static_cast<Eigen::Index>(static_cast<double>(n) * holdout + 0.5);
  const Eigen::Index n_id = n - n_val;
  LOOPID_THROW_UNLESS(n_id > 0 && n_val > 0, "cannot split " + std::to_string(n) + " samples");
  return n_id;
}

}  // namespace

void split(const Dataset& data, double holdout, Dataset* identification, Dataset* validation) {
  const Eigen::Index n_id = split_point(data.samples(), holdout);
  if (identification) *identification = data.segment(0, n_id);
  if (validation) *validation = data.segment(n_id, data.samples() - n_id);
}

void split_in_place(Dataset* data, double holdout, Dataset* validation) {
  const Eigen::Index n_id = split_point(data->samples(), holdout);
  *validation = data->segment(n_id, data->samples() - n_id);
  // Samples are columns: dropping the last ones keeps the leading storage
  // (a shrinking reallocation, no copy of what stays).
  for (Eigen::MatrixXd* x : {&data->u, &data->y, &data->r, &data->uf}) x->conservativeResize(x->rows(), n_id);
}

}  // namespace loopid
