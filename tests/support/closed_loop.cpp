#include "support/closed_loop.hpp"

#include <memory>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace loopid {
namespace testing {

namespace {

constexpr double kPi = 3.14159265358979323846;

double uniform(std::mt19937_64& rng, double lo, double hi) {
  std::uniform_real_distribution<double> dist(lo, hi);
  return dist(rng);
}

/// Well-conditioned random basis: orthogonal factor times a diagonal in [e^-0.5, e^0.5].
Eigen::MatrixXd random_basis(int n, std::mt19937_64& rng) {
  const Eigen::MatrixXd g = gaussian(n, n, rng);
  Eigen::HouseholderQR<Eigen::MatrixXd> qr(g);
  Eigen::MatrixXd q = qr.householderQ() * Eigen::MatrixXd::Identity(n, n);
  Eigen::VectorXd s(n);
  for (int i = 0; i < n; ++i) s[i] = std::exp(uniform(rng, -0.5, 0.5));
  return q * s.asDiagonal();
}

Eigen::MatrixXd pole_matrix(const std::vector<double>& reals, const std::vector<std::pair<double, double>>& pairs) {
  const int n = static_cast<int>(reals.size() + 2 * pairs.size());
  Eigen::MatrixXd J = Eigen::MatrixXd::Zero(n, n);
  int i = 0;
  for (const auto& pr : pairs) {
    const double re = pr.first * std::cos(pr.second), im = pr.first * std::sin(pr.second);
    J(i, i) = re;
    J(i, i + 1) = -im;
    J(i + 1, i) = im;
    J(i + 1, i + 1) = re;
    i += 2;
  }
  for (double r : reals) {
    J(i, i) = r;
    ++i;
  }
  return J;
}

/// Angles for `count` pairs in [0.15, 1.4] rad, at least 0.15 rad apart.
std::vector<double> pair_angles(int count, std::mt19937_64& rng) {
  for (int attempt = 0; attempt < 1000; ++attempt) {
    std::vector<double> a;
    for (int i = 0; i < count; ++i) a.push_back(uniform(rng, 0.15, 1.4));
    std::vector<double> s = a;
    std::sort(s.begin(), s.end());
    bool ok = true;
    for (size_t i = 1; i < s.size(); ++i) ok = ok && (s[i] - s[i - 1] >= 0.15);
    if (ok) return a;
  }
  throw std::runtime_error("pair_angles: could not place the pole angles");
}

Eigen::MatrixXd symmetric_sqrt_factor(const Eigen::MatrixXd& S) {
  Eigen::LLT<Eigen::MatrixXd> llt(S);
  if (llt.info() != Eigen::Success) throw std::runtime_error("covariance is not positive definite");
  return llt.matrixL();
}

}  // namespace

Eigen::MatrixXd gaussian(Eigen::Index rows, Eigen::Index cols, std::mt19937_64& rng, double sigma) {
  std::normal_distribution<double> dist(0.0, sigma);
  Eigen::MatrixXd m(rows, cols);
  for (Eigen::Index j = 0; j < cols; ++j)
    for (Eigen::Index i = 0; i < rows; ++i) m(i, j) = dist(rng);
  return m;
}

double spectral_radius(const Eigen::MatrixXd& A) {
  if (A.size() == 0) return 0.0;
  return Eigen::EigenSolver<Eigen::MatrixXd>(A, false).eigenvalues().cwiseAbs().maxCoeff();
}

std::vector<Eigen::MatrixXd> markov_sequence(const Eigen::MatrixXd& A, const Eigen::MatrixXd& G,
                                             const Eigen::MatrixXd& C, const Eigen::MatrixXd& G0, int count) {
  std::vector<Eigen::MatrixXd> out;
  out.reserve(static_cast<size_t>(count) + 1);
  out.push_back(G0);
  Eigen::MatrixXd AkG = G;  // A^{k-1} G
  for (int k = 1; k <= count; ++k) {
    out.push_back(C * AkG);
    AkG = A * AkG;
  }
  return out;
}

Eigen::VectorXd hankel_singular_values(const std::vector<Eigen::MatrixXd>& markov, int rows, int cols) {
  if (static_cast<int>(markov.size()) < rows + cols) throw std::invalid_argument("hankel_singular_values: too few blocks");
  const Eigen::Index q = markov[1].rows(), w = markov[1].cols();
  Eigen::MatrixXd H(q * rows, w * cols);
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < cols; ++j) H.block(i * q, j * w, q, w) = markov[static_cast<size_t>(i + j + 1)];
  return Eigen::BDCSVD<Eigen::MatrixXd>(H).singularValues();
}

bool riccati_iteration_kalman(const Eigen::MatrixXd& A, const Eigen::MatrixXd& C, const Eigen::MatrixXd& Q,
                              const Eigen::MatrixXd& R, const Eigen::MatrixXd& S, Eigen::MatrixXd* K,
                              Eigen::MatrixXd* P, int max_iterations) {
  const Eigen::Index n = A.rows(), q = C.rows();
  const Eigen::MatrixXd Sx = S.size() == 0 ? Eigen::MatrixXd::Zero(n, q) : S;
  Eigen::MatrixXd p = Q;
  double change = 1.0;
  for (int it = 0; it < max_iterations; ++it) {
    const Eigen::MatrixXd M = A * p * C.transpose() + Sx;
    const Eigen::MatrixXd Ry = C * p * C.transpose() + R;
    Eigen::MatrixXd next = A * p * A.transpose() + Q - M * Ry.ldlt().solve(M.transpose());
    next = 0.5 * (next + next.transpose()).eval();
    change = (next - p).norm() / std::max(next.norm(), 1e-300);
    p = next;
    if (change < 1e-15) break;
  }
  const Eigen::MatrixXd Ry = C * p * C.transpose() + R;
  if (K) *K = (A * p * C.transpose() + Sx) * Ry.inverse();
  if (P) *P = p;
  return change < 1e-12 && p.allFinite();
}

bool riccati_iteration_lqr(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& Q,
                           const Eigen::MatrixXd& R, Eigen::MatrixXd* F, int max_iterations) {
  Eigen::MatrixXd Kd;
  const bool ok = riccati_iteration_kalman(A.transpose(), B.transpose(), Q, R,
                                           Eigen::MatrixXd::Zero(A.rows(), B.cols()), &Kd, nullptr, max_iterations);
  if (F) *F = Kd.transpose();
  return ok;
}

PlantOptions siso_stable(int order) {
  PlantOptions o;
  o.order = order;
  return o;
}

PlantOptions siso_unstable(int order) {
  PlantOptions o;
  o.order = order;
  o.kind = PlantKind::kUnstableReal;
  return o;
}

PlantOptions mimo_2x2(int order, PlantKind kind) {
  PlantOptions o;
  o.order = order;
  o.inputs = 2;
  o.outputs = 2;
  o.kind = kind;
  return o;
}

StateSpace random_plant(const PlantOptions& options, std::mt19937_64& rng) {
  const int n = options.order, m = options.inputs, q = options.outputs;
  if (n < 1 || m < 1 || q < 1) throw std::invalid_argument("random_plant: sizes must be positive");
  if (options.kind == PlantKind::kUnstablePair && n < 2) throw std::invalid_argument("random_plant: unstable pair needs n >= 2");
  if (options.max_damping > 0.0 && !(options.max_damping < 1.0 && options.min_damping <= options.max_damping))
    throw std::invalid_argument("random_plant: damping range must satisfy 0 <= min_damping <= max_damping < 1");
  for (int attempt = 0; attempt < 200; ++attempt) {
    std::vector<double> reals;
    std::vector<std::pair<double, double>> pairs;
    int remaining = n;
    if (options.kind == PlantKind::kUnstableReal) {
      reals.push_back(uniform(rng, 1.02, 1.1));
      remaining -= 1;
    }
    int unstable_pairs = 0;
    if (options.kind == PlantKind::kUnstablePair) {
      unstable_pairs = 1;
      remaining -= 2;
    }
    if (remaining % 2 == 1) {
      reals.push_back(uniform(rng, 0.3, 0.85));
      remaining -= 1;
    }
    const int stable_pairs = remaining / 2;
    const std::vector<double> angles = pair_angles(stable_pairs + unstable_pairs, rng);
    for (int i = 0; i < stable_pairs + unstable_pairs; ++i) {
      double radius;
      if (i < unstable_pairs) {
        radius = uniform(rng, 1.02, 1.06);
      } else if (options.max_damping > 0.0) {
        const double lo = std::log(std::max(options.min_damping, 1e-6)), hi = std::log(options.max_damping);
        const double zeta = std::exp(uniform(rng, std::min(lo, hi), hi));
        radius = std::exp(-zeta * angles[static_cast<size_t>(i)] / std::sqrt(1.0 - zeta * zeta));
      } else if (i == unstable_pairs) {  // the first stable pair is lightly damped
        radius = uniform(rng, std::max(options.min_radius, options.max_radius - 0.05), options.max_radius);
      } else {
        radius = uniform(rng, options.min_radius, options.max_radius);
      }
      pairs.emplace_back(radius, angles[static_cast<size_t>(i)]);
    }
    const Eigen::MatrixXd T = random_basis(n, rng);
    StateSpace p;
    p.A = T * pole_matrix(reals, pairs) * T.inverse();
    p.B = gaussian(n, m, rng);
    p.C = gaussian(q, n, rng);
    p.D = options.feedthrough ? gaussian(q, m, rng, 0.5) : Eigen::MatrixXd::Zero(q, m);
    if (options.input_rank > 0 && options.input_rank < m)
      p.B = p.B.leftCols(options.input_rank) * gaussian(options.input_rank, m, rng);
    const int rows = std::max(options.hankel_rows, n + 1);
    const auto markov = markov_sequence(p.A, p.B, p.C, p.D, 2 * rows);
    const Eigen::VectorXd sv = hankel_singular_values(markov, rows, rows);
    if (sv[n - 1] >= options.min_hsv_ratio * sv[0]) return p;
  }
  throw std::runtime_error("random_plant: no draw with visible modes");
}

Experiment run_closed_loop(const StateSpace& plant, const ExperimentOptions& o, std::uint64_t seed) {
  plant.check_consistent();
  const Eigen::Index n = plant.A.rows(), m = plant.B.cols(), q = plant.C.rows();
  const Eigen::Index N = o.samples, total = o.burn_in + o.samples;
  if (N < 1 || o.burn_in < 0) throw std::invalid_argument("run_closed_loop: samples must be positive");
  if (o.reference.size() > 0 && (o.reference.rows() != m || o.reference.cols() != N))
    throw std::invalid_argument("run_closed_loop: reference must be m x samples");

  Experiment ex;
  Truth& t = ex.truth;
  t.plant = plant;
  t.plant.dt = o.dt;
  t.Q = o.process_noise * o.process_noise * Eigen::MatrixXd::Identity(n, n);
  t.R = o.measurement_noise * o.measurement_noise * Eigen::MatrixXd::Identity(q, q);

  // Controller design on the nominal model.
  Eigen::MatrixXd F, Ld;
  const Eigen::MatrixXd QF = plant.C.transpose() * plant.C + o.lqr_state_weight * Eigen::MatrixXd::Identity(n, n);
  if (!lqr_gain(plant.A, plant.B, QF, o.lqr_input_weight * Eigen::MatrixXd::Identity(m, m), &F))
    throw std::runtime_error("run_closed_loop: lqr_gain failed for F");
  if (!lqr_gain(plant.A.transpose(), plant.C.transpose(), o.observer_state_weight * Eigen::MatrixXd::Identity(n, n),
                o.observer_output_weight * Eigen::MatrixXd::Identity(q, q), &Ld))
    throw std::runtime_error("run_closed_loop: lqr_gain failed for the observer gain L");
  t.plant.F = F;
  t.L = Ld.transpose();
  Eigen::MatrixXd K, P;
  if (!kalman_gain(plant.A, plant.C, t.Q, t.R, Eigen::MatrixXd::Zero(n, q), &K, &P))
    throw std::runtime_error("run_closed_loop: kalman_gain failed");
  t.plant.K = K;
  t.P = P;
  t.Re = plant.C * P * plant.C.transpose() + t.R;
  t.closed_loop_radius = spectral_radius(plant.A - plant.B * F);
  t.observer_radius = spectral_radius(plant.A - t.L * plant.C);
  t.predictor_radius = spectral_radius(plant.A - K * plant.C);
  if (!(t.closed_loop_radius < 1.0) || !(t.observer_radius < 1.0) || !(t.predictor_radius < 1.0)) {
    std::ostringstream os;
    os << "run_closed_loop: design does not stabilise: |eig(A-BF)| = " << t.closed_loop_radius
       << ", |eig(A-LC)| = " << t.observer_radius << ", |eig(A-KC)| = " << t.predictor_radius;
    throw std::runtime_error(os.str());
  }

  // Independent streams: the excitation does not change with the noise settings.
  std::seed_seq seq_r{seed, std::uint64_t{0x5eed0001}};
  std::seed_seq seq_n{seed, std::uint64_t{0x5eed0002}};
  std::mt19937_64 rng_r(seq_r), rng_n(seq_n);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> unit(0.0, 1.0);

  const Eigen::MatrixXd Lv = std::sqrt(t.R(0, 0)) * Eigen::MatrixXd::Identity(q, q);
  const Eigen::MatrixXd Le = symmetric_sqrt_factor(t.Re);
  const bool innovations = o.noise == NoiseForm::kInnovations;

  ex.data.dt = o.dt;
  ex.data.u.resize(m, N);
  ex.data.y.resize(q, N);
  ex.data.r.resize(m, N);
  t.x.resize(n, N);
  t.xhat.resize(n, N);
  t.e = Eigen::MatrixXd::Zero(q, N);
  t.u_applied.resize(m, N);

  const StateSpace& running = o.true_plant.order() > 0 ? o.true_plant : plant;
  const Eigen::Index nt = running.order();
  if (nt != n && innovations)
    throw std::invalid_argument("run_closed_loop: a true plant of another order needs the standard noise form");
  if (o.change_sample >= 0 && o.changed_plant.order() != nt)
    throw std::invalid_argument("run_closed_loop: the changed plant must have the running plant's order");
  const Eigen::MatrixXd Lwt = std::sqrt(t.Q(0, 0)) * Eigen::MatrixXd::Identity(nt, nt);
  Eigen::VectorXd x = o.x0.size() > 0 ? o.x0 : Eigen::VectorXd::Zero(nt);
  if (x.size() != nt) throw std::invalid_argument("run_closed_loop: x0 must have one entry per plant state");
  t.x.resize(nt, N);
  Eigen::VectorXd xh = Eigen::VectorXd::Zero(n);
  Eigen::VectorXd prbs = Eigen::VectorXd::Constant(m, o.amplitude);
  auto draw = [&](Eigen::Index rows) {
    Eigen::VectorXd v(rows);
    for (Eigen::Index i = 0; i < rows; ++i) v[i] = normal(rng_n);
    return v;
  };

  std::unique_ptr<ControllerRunner> runner;
  if (o.controller != nullptr) {
    if (o.controller->num_references != m || o.controller->num_outputs != q)
      throw std::invalid_argument("run_closed_loop: the controller must map m references and q outputs to m inputs");
    if (running.D.size() > 0 && running.D.cwiseAbs().maxCoeff() > 0)
      throw std::invalid_argument("run_closed_loop: a general controller needs a plant with D = 0");
    runner = std::make_unique<ControllerRunner>(*o.controller, total);
  }
  for (Eigen::Index s = 0; s < total; ++s) {
    const Eigen::Index k = s - o.burn_in;
    Eigen::VectorXd r(m);
    if (o.reference.size() > 0) {
      r = k >= 0 ? Eigen::VectorXd(o.reference.col(k)) : Eigen::VectorXd::Zero(m);
    } else if (o.excitation == ExcitationKind::kWhite) {
      for (Eigen::Index i = 0; i < m; ++i) r[i] = o.amplitude * normal(rng_r);
    } else {
      for (Eigen::Index i = 0; i < m; ++i)
        if (unit(rng_r) < 1.0 / o.prbs_hold) prbs[i] = -prbs[i];
      r = prbs;
    }
    const StateSpace& p = (o.change_sample >= 0 && k >= o.change_sample) ? o.changed_plant : running;
    Eigen::VectorXd w = Eigen::VectorXd::Zero(nt), e = Eigen::VectorXd::Zero(q);
    // The sensor: noise, the output disturbance, the output transform.
    auto sense = [&](Eigen::VectorXd& yy) {
      if (!o.noise_free) {
        if (innovations) {
          e = Le * draw(q);
          w = K * e;
          yy += e;
        } else {
          w = Lwt * draw(nt);
          yy += Lv * draw(q);
        }
      }
      if (o.output_disturbance) yy += o.output_disturbance(k);
      if (o.output_transform) yy = o.output_transform(k, yy);
    };
    Eigen::VectorXd u, up, y;
    if (runner) {
      // A general controller: the measured y(k) first (D = 0), then u(k).
      y = p.C * x;
      sense(y);
      u = runner->feedforward(r) + runner->y_feedthrough() * y;
      up = o.input_transform ? o.input_transform(k, u, x) : u;
      runner->update(r, y, u);
    } else {
      u = r - F * xh;
      up = o.input_transform ? o.input_transform(k, u, x) : u;
      y = p.C * x + p.D * up;
      sense(y);
    }
    if (k >= 0) {
      ex.data.u.col(k) = o.record_applied_input ? up : u;
      ex.data.y.col(k) = y;
      ex.data.r.col(k) = r;
      t.x.col(k) = x;
      t.xhat.col(k) = xh;
      t.e.col(k) = e;
      t.u_applied.col(k) = up;
    }
    x = p.A * x + p.B * up + w;
    if (!runner) xh = plant.A * xh + plant.B * u + t.L * (y - plant.C * xh - plant.D * u);
  }
  ex.data.fill_default_names();
  return ex;
}

Experiment make_experiment(const PlantOptions& plant_options, const ExperimentOptions& options, std::uint64_t seed) {
  std::seed_seq seq{seed, std::uint64_t{0x9a11}};
  std::mt19937_64 rng(seq);
  const StateSpace plant = random_plant(plant_options, rng);
  return run_closed_loop(plant, options, seed * 7919u + 17u);
}

const std::vector<FamilyMember>& closed_loop_family() {
  static const std::vector<FamilyMember> members = {
      {"SISO stable", 1, PlantKind::kStable, 0},
      {"SISO unstable real", 1, PlantKind::kUnstableReal, 0},
      {"SISO unstable pair", 1, PlantKind::kUnstablePair, 0},
      {"2x2 stable", 2, PlantKind::kStable, 0},
      {"2x2 unstable real", 2, PlantKind::kUnstableReal, 0},
      {"2x2 unstable pair", 2, PlantKind::kUnstablePair, 0},
      {"2x2 stable, B of rank 1", 2, PlantKind::kStable, 1},
  };
  return members;
}

PlantOptions family_plant(const FamilyMember& member, int order) {
  PlantOptions po;
  po.order = order;
  po.inputs = po.outputs = member.outputs;
  po.kind = member.kind;
  po.min_damping = 0.005;
  po.max_damping = 0.3;
  po.min_hsv_ratio = 1e-2;
  po.input_rank = member.input_rank;
  return po;
}

}  // namespace testing
}  // namespace loopid
