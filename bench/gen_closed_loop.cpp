// Closed-loop benchmark data: a fixed 6-state, 2-input, 2-output plant under an
// observer-based state-feedback controller, with process and measurement noise (process noise dominant, so the Kalman
// predictor is fast and p = 20 covers its transient).
//
//   plant:       x+ = A x + B u + w,   y = C x + v,   w ~ N(0, σw² I), v ~ N(0, σv² I)
//   controller:  u = r − F x̂,  x̂+ = A x̂ + B u + L (y − C x̂)
//   excitation:  r white Gaussian, unit variance per channel
//
// F is the LQR gain for (CᵀC + 0.1 I, I), L the predictor gain of a filter
// designed with weights (I, I) — deliberately not the Kalman gain of the true
// noise, as on a rig. The plant is identical for every N (fixed seed); the noise
// and excitation are seeded by `--seed`.
//
// Usage: bench_gen_closed_loop N OUT.csv TRUTH.txt [--seed S]
// Writes t,r1,r2,u1,u2,y1,y2 (dt = 0.01 s) and the true eigenvalues of A, one
// "re im" pair per line.

#include <Eigen/Dense>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <random>
#include <string>

#include "core/model/state_space.hpp"

namespace {

// Real 2×2 block with eigenvalues ρ e^{±iθ}.
Eigen::Matrix2d rotation_block(double rho, double theta) {
  Eigen::Matrix2d b;
  b << rho * std::cos(theta), -rho * std::sin(theta), rho * std::sin(theta), rho * std::cos(theta);
  return b;
}

void append(std::string* out, double v) {
  char buf[32];
  const auto res = std::to_chars(buf, buf + sizeof buf, v, std::chars_format::general, 10);
  out->append(buf, res.ptr);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 4) {
    std::cerr << "usage: bench_gen_closed_loop N OUT.csv TRUTH.txt [--seed S]\n";
    return 2;
  }
  const long N = std::atol(argv[1]);
  const std::string out_path = argv[2], truth_path = argv[3];
  unsigned long seed = 7;
  for (int i = 4; i + 1 < argc; ++i)
    if (std::strcmp(argv[i], "--seed") == 0) seed = std::strtoul(argv[i + 1], nullptr, 10);

  // The plant: three lightly to moderately damped pairs in a fixed random basis.
  const int n = 6, m = 2, q = 2;
  std::mt19937_64 plant_rng(20240601);
  std::normal_distribution<double> g(0.0, 1.0);
  Eigen::MatrixXd J = Eigen::MatrixXd::Zero(n, n);
  J.block<2, 2>(0, 0) = rotation_block(0.97, 0.25);
  J.block<2, 2>(2, 2) = rotation_block(0.90, 0.80);
  J.block<2, 2>(4, 4) = rotation_block(0.80, 1.70);
  Eigen::MatrixXd T(n, n);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) T(i, j) = (i == j ? 2.0 : 0.0) + 0.5 * g(plant_rng);
  const Eigen::MatrixXd A = T * J * T.inverse();
  Eigen::MatrixXd B(n, m), C(q, n);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < m; ++j) B(i, j) = g(plant_rng);
  for (int i = 0; i < q; ++i)
    for (int j = 0; j < n; ++j) C(i, j) = g(plant_rng);

  Eigen::MatrixXd F, L;
  if (!loopid::lqr_gain(A, B, C.transpose() * C + 0.1 * Eigen::MatrixXd::Identity(n, n),
                        Eigen::MatrixXd::Identity(m, m), &F) ||
      !loopid::kalman_gain(A, C, Eigen::MatrixXd::Identity(n, n), Eigen::MatrixXd::Identity(q, q),
                           Eigen::MatrixXd::Zero(n, q), &L)) {
    std::cerr << "controller design failed\n";
    return 1;
  }

  const double sigma_w = 0.5, sigma_v = 0.2, dt = 0.01;
  std::mt19937_64 rng(seed);
  Eigen::VectorXd x = Eigen::VectorXd::Zero(n), xh = Eigen::VectorXd::Zero(n);
  Eigen::VectorXd r(m), u(m), y(q), w(n), v(q);
  std::string out = "t,r1,r2,u1,u2,y1,y2\n";
  out.reserve(static_cast<std::size_t>(N) * 90 + 64);
  const long burn_in = 1000;
  std::FILE* f = std::fopen(out_path.c_str(), "wb");
  if (!f) {
    std::perror(out_path.c_str());
    return 1;
  }
  for (long k = -burn_in; k < N; ++k) {
    for (int j = 0; j < m; ++j) r(j) = g(rng);
    for (int j = 0; j < n; ++j) w(j) = sigma_w * g(rng);
    for (int j = 0; j < q; ++j) v(j) = sigma_v * g(rng);
    u = r - F * xh;
    y = C * x + v;
    if (k >= 0) {
      append(&out, static_cast<double>(k) * dt);
      for (int j = 0; j < m; ++j) out += ',', append(&out, r(j));
      for (int j = 0; j < m; ++j) out += ',', append(&out, u(j));
      for (int j = 0; j < q; ++j) out += ',', append(&out, y(j));
      out += '\n';
      if (out.size() > (1u << 24)) {
        std::fwrite(out.data(), 1, out.size(), f);
        out.clear();
      }
    }
    xh = A * xh + B * u + L * (y - C * xh);
    x = A * x + B * u + w;
  }
  std::fwrite(out.data(), 1, out.size(), f);
  std::fclose(f);

  // The Kalman predictor A − K C of this noise sets how large the observer
  // order p must be (docs/math.md: Ā^p ≈ 0); printed so the p = 20 of the benchmark
  // can be checked against it.
  Eigen::MatrixXd K;
  if (loopid::kalman_gain(A, C, sigma_w * sigma_w * Eigen::MatrixXd::Identity(n, n),
                          sigma_v * sigma_v * Eigen::MatrixXd::Identity(q, q), Eigen::MatrixXd::Zero(n, q), &K)) {
    const double rho = (A - K * C).eigenvalues().cwiseAbs().maxCoeff();
    std::fprintf(stderr, "rho(A - K C) = %.4f, rho^20 = %.2e\n", rho, std::pow(rho, 20));
  }
  std::FILE* t = std::fopen(truth_path.c_str(), "w");
  if (!t) {
    std::perror(truth_path.c_str());
    return 1;
  }
  const Eigen::VectorXcd ev = A.eigenvalues();
  for (int i = 0; i < n; ++i) std::fprintf(t, "%.17g %.17g\n", ev(i).real(), ev(i).imag());
  std::fclose(t);
  return 0;
}
