// refine_frf_model of core/methods/frequency.hpp: Levenberg–Marquardt on the
// weighted output error of an FRF over the parameters of a real modal
// realisation (the derivation is in the header).
#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"
#include "core/model/checks.hpp"

namespace loopid {

using frequency_detail::cd;
using frequency_detail::weight;

bool FrfRefineOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.at_least("refine_iterations", max_iterations, 0);
  check.that(relative_tolerance >= 0.0 && relative_tolerance < 1.0, "relative_tolerance", relative_tolerance,
             "in [0, 1)");
  return check.result(why);
}

namespace {

/// A real modal realisation: blocks of size 1 (a real pole λ) or 2
/// ([σ ω; −ω σ], poles σ ± jω); θ = [mode parameters (n), vec B, vec C, vec D].
struct Modal {
  std::vector<int> start, size;  ///< per block
  int n = 0, m = 0, q = 0;
  bool feedthrough = true;
  Eigen::Index parameters() const { return n + n * m + q * n + (feedthrough ? q * m : 0); }
};

/// Real modal coordinates of `s`: false when A has no well-conditioned
/// eigenvector basis (a defective or nearly defective A).
bool to_modal(const StateSpace& s, bool feedthrough, Modal* md, Eigen::VectorXd* theta, std::string* why) {
  const Eigen::Index n = s.order();
  md->n = static_cast<int>(n);
  md->m = s.num_inputs();
  md->q = s.num_outputs();
  md->feedthrough = feedthrough;
  Eigen::EigenSolver<Eigen::MatrixXd> es(s.A);
  if (es.info() != Eigen::Success) {
    *why = "the eigenvalue decomposition of A did not converge";
    return false;
  }
  const Eigen::VectorXcd lam = es.eigenvalues();
  const Eigen::MatrixXcd V = es.eigenvectors();
  Eigen::MatrixXd T(n, n);
  std::vector<double> mode_params;
  int col = 0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const cd l = lam(i);
    if (l.imag() < 0.0) continue;  // the conjugate of a pair taken with it
    if (l.imag() == 0.0) {
      if (col + 1 > n) break;
      T.col(col) = V.col(i).real().normalized();
      md->start.push_back(col);
      md->size.push_back(1);
      mode_params.push_back(l.real());
      col += 1;
    } else {
      if (col + 2 > n) break;
      // A (v_r + j v_i) = (σ + jω)(v_r + j v_i): A [v_r v_i] = [v_r v_i] [σ ω; −ω σ].
      const double sc = V.col(i).norm();
      T.col(col) = V.col(i).real() / sc;
      T.col(col + 1) = V.col(i).imag() / sc;
      md->start.push_back(col);
      md->size.push_back(2);
      mode_params.push_back(l.real());
      mode_params.push_back(l.imag());
      col += 2;
    }
  }
  if (col != n) {
    *why = "the eigenvalues of A do not come in conjugate pairs";
    return false;
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(T);
  const Eigen::VectorXd sv = svd.singularValues();
  if (!(sv(n - 1) > 1e-10 * sv(0))) {
    std::ostringstream s2;
    s2 << "A has no well-conditioned eigenvector basis (condition " << sv(0) / std::max(sv(n - 1), 1e-300)
       << " > 1e10: repeated or nearly repeated poles)";
    *why = s2.str();
    return false;
  }
  Eigen::PartialPivLU<Eigen::MatrixXd> lu(T);
  const Eigen::MatrixXd Bm = lu.solve(s.B), Cm = s.C * T;
  theta->resize(md->parameters());
  for (int i = 0; i < md->n; ++i) (*theta)(i) = mode_params[static_cast<std::size_t>(i)];
  Eigen::Index o = n;
  theta->segment(o, n * md->m) = Eigen::Map<const Eigen::VectorXd>(Bm.data(), n * md->m);
  o += n * md->m;
  theta->segment(o, md->q * n) = Eigen::Map<const Eigen::VectorXd>(Cm.data(), md->q * n);
  o += md->q * n;
  if (feedthrough) theta->segment(o, md->q * md->m) = Eigen::Map<const Eigen::VectorXd>(s.D.data(), md->q * md->m);
  return true;
}

StateSpace from_modal(const Modal& md, const Eigen::VectorXd& th, const StateSpace& like) {
  StateSpace s = like;
  const int n = md.n, m = md.m, q = md.q;
  s.A = Eigen::MatrixXd::Zero(n, n);
  for (std::size_t b = 0; b < md.start.size(); ++b) {
    const int i = md.start[b];
    if (md.size[b] == 1) {
      s.A(i, i) = th(i);
    } else {
      s.A(i, i) = s.A(i + 1, i + 1) = th(i);
      s.A(i, i + 1) = th(i + 1);
      s.A(i + 1, i) = -th(i + 1);
    }
  }
  s.B = Eigen::Map<const Eigen::MatrixXd>(th.data() + n, n, m);
  s.C = Eigen::Map<const Eigen::MatrixXd>(th.data() + n + n * m, q, n);
  s.D = md.feedthrough ? Eigen::MatrixXd(Eigen::Map<const Eigen::MatrixXd>(th.data() + n + n * m + q * n, q, m))
                       : Eigen::MatrixXd::Zero(q, m);
  if (s.K.size() > 0) s.K = Eigen::MatrixXd::Zero(n, q);
  return s;
}

/// Largest pole modulus of θ's modal A.
double spectral_radius(const Modal& md, const Eigen::VectorXd& th) {
  double r = 0.0;
  for (std::size_t b = 0; b < md.start.size(); ++b) {
    const int i = md.start[b];
    r = std::max(r, md.size[b] == 1 ? std::abs(th(i)) : std::hypot(th(i), th(i + 1)));
  }
  return r;
}

/// Reflects every pole outside the unit circle to 1/λ̄ (same frequency).
void reflect_unstable(const Modal& md, Eigen::VectorXd* th) {
  for (std::size_t b = 0; b < md.start.size(); ++b) {
    const int i = md.start[b];
    if (md.size[b] == 1) {
      if (std::abs((*th)(i)) >= 1.0) (*th)(i) = 1.0 / (*th)(i);
    } else {
      const double r2 = (*th)(i) * (*th)(i) + (*th)(i + 1) * (*th)(i + 1);
      if (r2 >= 1.0) {
        (*th)(i) /= r2;
        (*th)(i + 1) /= r2;
      }
    }
  }
}

/// The per-entry weight of entry (l, j) at frequency k (1 without `entry_weights`).
double entry(const FrfRefineOptions& o, Eigen::Index k, int l, int j) {
  return o.entry_weights.empty() ? 1.0 : o.entry_weights[static_cast<std::size_t>(k)](l, j);
}

/// Residual e = w vec(G − Ĝ) (real, Re then Im per entry) and, when `J` is
/// not null, its Jacobian J = w ∂ vec Ĝ/∂θ (so that e(θ + δ) ≈ e − J δ).
void residual(const FrequencyData& data, const FrfRefineOptions& options, const Modal& md, const Eigen::VectorXd& th,
              Eigen::VectorXd* e, Eigen::MatrixXd* J, const CancelToken* cancel) {
  const int n = md.n, m = md.m, q = md.q;
  const Eigen::Index K = data.f.size(), P = md.parameters();
  const Eigen::Index per = 2 * q * m;
  e->resize(K * per);
  if (J) J->setZero(K * per, P);
  const Eigen::Map<const Eigen::MatrixXd> B(th.data() + n, n, m), C(th.data() + n + n * m, q, n);
  Eigen::MatrixXd D = Eigen::MatrixXd::Zero(q, m);
  if (md.feedthrough) D = Eigen::Map<const Eigen::MatrixXd>(th.data() + n + n * m + q * n, q, m);
  CancelPoller poller(cancel, "FRF refinement residual");
  const Eigen::MatrixXcd Bc = B.cast<cd>(), Cc = C.cast<cd>();
  Eigen::MatrixXcd CR(q, n), RB(n, m);
  std::vector<Eigen::MatrixXcd> dmode(static_cast<std::size_t>(n));  // ∂Ĝ/∂(mode parameter)
  for (Eigen::Index k = 0; k < K; ++k) {
    poller.work(static_cast<double>(n * (q + m) * 4 + (J ? P * q * m * 2 : 0)));
    const double wk = weight(data, k);
    const cd z = frequency_detail::unit_circle_point(data, k);
    for (std::size_t b = 0; b < md.start.size(); ++b) {
      const int i = md.start[b];
      if (md.size[b] == 1) {
        const cd h = 1.0 / (z - th(i));
        CR.col(i) = Cc.col(i) * h;
        RB.row(i) = Bc.row(i) * h;
        if (J) dmode[static_cast<std::size_t>(i)] = CR.col(i) * RB.row(i);  // C_i h² B_i
      } else {
        const double s = th(i), w = th(i + 1);
        const cd a = z - s, det = a * a + w * w;
        Eigen::Matrix2cd R;  // (zI − M)⁻¹ = [z−σ, ω; −ω, z−σ] / ((z−σ)² + ω²)
        R << a / det, w / det, -w / det, a / det;
        CR.middleCols(i, 2) = Cc.middleCols(i, 2) * R;
        RB.middleRows(i, 2) = R * Bc.middleRows(i, 2);
        if (J) {
          // ∂R/∂σ = R·I·R, ∂R/∂ω = R E R, E = ∂M/∂ω = [0 1; −1 0].
          Eigen::Matrix2cd E;
          E << 0.0, 1.0, -1.0, 0.0;
          dmode[static_cast<std::size_t>(i)] = CR.middleCols(i, 2) * RB.middleRows(i, 2);
          dmode[static_cast<std::size_t>(i + 1)] = CR.middleCols(i, 2) * E * RB.middleRows(i, 2);
        }
      }
    }
    const Eigen::MatrixXcd Gh = Cc * RB + D.cast<cd>();
    const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
    const Eigen::Index r0 = k * per;
    for (int j = 0; j < m; ++j)
      for (int l = 0; l < q; ++l) {
        const cd d = wk * entry(options, k, l, j) * (G(l, j) - Gh(l, j));
        (*e)(r0 + 2 * (j * q + l)) = d.real();
        (*e)(r0 + 2 * (j * q + l) + 1) = d.imag();
      }
    if (!J) continue;
    auto put = [&](Eigen::Index col, int l, int j, cd v) {
      const double wt = wk * entry(options, k, l, j);
      (*J)(r0 + 2 * (j * q + l), col) = wt * v.real();
      (*J)(r0 + 2 * (j * q + l) + 1, col) = wt * v.imag();
    };
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < m; ++j)
        for (int l = 0; l < q; ++l) put(i, l, j, dmode[static_cast<std::size_t>(i)](l, j));
    // ∂Ĝ/∂B(i, j) = (C R)(:, i) e_jᵀ;  ∂Ĝ/∂C(l, i) = e_l (R B)(i, :);  ∂Ĝ/∂D(l, j) = e_l e_jᵀ.
    for (int j = 0; j < m; ++j)
      for (int i = 0; i < n; ++i)
        for (int l = 0; l < q; ++l) put(n + i + n * j, l, j, CR(l, i));
    for (int i = 0; i < n; ++i)
      for (int l = 0; l < q; ++l)
        for (int j = 0; j < m; ++j) put(n + n * m + l + q * i, l, j, RB(i, j));
    if (md.feedthrough)
      for (int j = 0; j < m; ++j)
        for (int l = 0; l < q; ++l) put(n + n * m + q * n + l + q * j, l, j, cd(1.0, 0.0));
  }
}

}  // namespace

FrfRefinement refine_frf_model(const FrequencyData& data, bool feedthrough, const FrfRefineOptions& options,
                               StateSpace* model, const CancelToken* cancel) {
  FrfRefinement res;
  if (!check_options(options, &res)) return res;
  data.check_consistent();
  LOOPID_THROW_UNLESS(options.entry_weights.empty() || options.entry_weights.size() == data.G.size(),
                      std::to_string(options.entry_weights.size()) + " per-entry weights for " +
                          std::to_string(data.G.size()) + " frequencies");
  LOOPID_THROW_UNLESS(model != nullptr && model->num_inputs() == data.num_inputs() &&
                          model->num_outputs() == data.num_outputs(),
                      "the model to refine must have the FRF's channels");
  res.stability_rule = options.allow_unstable ? "unstable poles allowed"
                                              : "poles kept inside the unit circle (poles outside reflected to 1/conj(p) "
                                                "at the start, steps that leave the circle rejected)";
  if (options.max_iterations == 0 || model->order() == 0) {
    res.status = Status::kNotRun;
    res.message = options.max_iterations == 0 ? "refinement off (refine_iterations = 0)" : "no states to refine";
    return res;
  }
  Modal md;
  Eigen::VectorXd th;
  std::string why;
  if (!to_modal(*model, feedthrough, &md, &th, &why)) {
    res.status = Status::kRankDeficient;
    res.message = "not refined: " + why;
    return res;
  }
  double norm_g = 0.0;
  for (Eigen::Index k = 0; k < data.f.size(); ++k)
    for (int j = 0; j < data.num_inputs(); ++j)
      for (int l = 0; l < data.num_outputs(); ++l)
        norm_g += std::pow(weight(data, k) * entry(options, k, l, j), 2) * std::norm(data.G[static_cast<std::size_t>(k)](l, j));
  const auto relative = [&](double cost) { return norm_g > 0 ? std::sqrt(cost / norm_g) : std::sqrt(cost); };
  Eigen::VectorXd e, e_try;
  Eigen::MatrixXd J;
  residual(data, options, md, th, &e, nullptr, cancel);
  res.error_before = relative(e.squaredNorm());
  const bool start_unstable = spectral_radius(md, th) >= 1.0;
  if (!options.allow_unstable && start_unstable) {
    reflect_unstable(md, &th);
    residual(data, options, md, th, &e, nullptr, cancel);
  }
  double cost = e.squaredNorm();
  double mu = 1e-3;
  const Eigen::Index P = md.parameters();
  int it = 0;
  bool converged = false;
  for (; it < options.max_iterations && !converged; ++it) {
    residual(data, options, md, th, &e, &J, cancel);
    const Eigen::MatrixXd H = J.transpose() * J;
    const Eigen::VectorXd g = J.transpose() * e;
    const double dmax = std::max(H.diagonal().maxCoeff(), 1e-300);
    bool accepted = false;
    while (!accepted && mu < 1e12) {
      check_cancel(cancel);
      Eigen::MatrixXd A = H;
      for (Eigen::Index i = 0; i < P; ++i) A(i, i) += mu * std::max(H(i, i), 1e-12 * dmax);
      const Eigen::VectorXd delta = A.ldlt().solve(g);
      const Eigen::VectorXd trial = th + delta;
      if (!trial.allFinite() || (!options.allow_unstable && spectral_radius(md, trial) >= 1.0)) {
        mu *= 10.0;
        continue;
      }
      residual(data, options, md, trial, &e_try, nullptr, cancel);
      const double c = e_try.squaredNorm();
      if (c < cost) {
        converged = cost - c <= options.relative_tolerance * cost || c <= 1e-30 * norm_g;
        th = trial;
        cost = c;
        mu = std::max(mu / 3.0, 1e-12);
        accepted = true;
      } else {
        mu *= 10.0;
      }
    }
    if (!accepted) {
      converged = true;  // no step lowers the cost: a (constrained) minimum
      break;
    }
  }
  res.iterations = it;
  res.error_after = relative(cost);
  res.parameterization = "real modal form (" + std::to_string(md.start.size()) + " blocks), B, C" +
                         std::string(feedthrough ? ", D" : "") + ": " + std::to_string(P) + " parameters";
  // Applied when it lowers the error, and always when it made an unstable start stable.
  if (res.error_after <= res.error_before || (!options.allow_unstable && start_unstable)) {
    *model = from_modal(md, th, *model);
    res.applied = true;
  }
  std::ostringstream s;
  s << "Levenberg-Marquardt on the weighted FRF output error: relative error " << res.error_before << " -> "
    << res.error_after << " in " << it << " iterations" << (converged ? "" : " (iteration limit)");
  res.message = s.str();
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
