#include "support/hidden_effects.hpp"

#include <cmath>
#include <cstdlib>
#include <iostream>
#include <deque>
#include <memory>
#include <random>
#include <sstream>
#include <stdexcept>

namespace loopid {
namespace testing {

const char* to_string(HiddenPlant kind) {
  switch (kind) {
    case HiddenPlant::kSisoStable: return "stable SISO";
    case HiddenPlant::kSisoUnstable: return "unstable SISO";
    case HiddenPlant::kMimo: return "stable 2x2";
  }
  return "?";
}

namespace {

double row_std(const Eigen::RowVectorXd& s) { return std::sqrt((s.array() - s.mean()).square().mean()); }

// Markov energy Σ_k ‖C A^k B‖² over `count` terms.
double markov_energy(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B, const Eigen::MatrixXd& C, int count) {
  double e = 0;
  Eigen::MatrixXd X = B;
  for (int k = 0; k < count; ++k) {
    e += (C * X).squaredNorm();
    X = A * X;
  }
  return e;
}

bool well_behaved(const Experiment& ex, const Experiment& nominal) {
  if (!ex.data.y.allFinite() || !ex.data.u.allFinite()) return false;
  for (Eigen::Index i = 0; i < ex.data.y.rows(); ++i)
    if (!(ex.data.y.row(i).cwiseAbs().maxCoeff() < 100 * row_std(nominal.data.y.row(i)) + 1e-9)) return false;
  for (Eigen::Index j = 0; j < ex.data.u.rows(); ++j)
    if (!(ex.data.u.row(j).cwiseAbs().maxCoeff() < 100 * row_std(nominal.data.u.row(j)) + 1e-9)) return false;
  return true;
}

}  // namespace

HiddenCase hidden_case(Cause cause, HiddenPlant kind, std::uint64_t seed, Eigen::Index samples) {
  std::seed_seq seq{seed, std::uint64_t{0xd1a9}, static_cast<std::uint64_t>(cause), static_cast<std::uint64_t>(kind)};
  std::mt19937_64 rng(seq);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  auto uniform = [&](double a, double b) { return a + (b - a) * unit(rng); };
  auto signed_uniform = [&](double a, double b) { return (unit(rng) < 0.5 ? -1.0 : 1.0) * uniform(a, b); };
  auto ratio_draw = [&]() { return unit(rng) < 0.5 ? uniform(0.6, 0.8) : uniform(1.25, 1.6); };

  PlantOptions po = kind == HiddenPlant::kSisoStable     ? siso_stable(4)
                    : kind == HiddenPlant::kSisoUnstable ? siso_unstable(4)
                                                         : mimo_2x2(4);
  ExperimentOptions o;
  o.samples = samples;
  o.burn_in = 0;  // the rig starts at rest
  std::string last_failure;
  for (int attempt = 0; attempt < 40; ++attempt) {
    HiddenCase hc;
    hc.cause = cause;
    hc.kind = kind;
    StateSpace nominal;
    try {
      nominal = random_plant(po, rng);
    } catch (const std::runtime_error&) {
      continue;
    }
    nominal.dt = o.dt;
    const std::uint64_t run_seed = rng();
    Experiment ex0;
    try {
      ex0 = run_closed_loop(nominal, o, run_seed);
    } catch (const std::runtime_error&) {
      continue;
    }
    const int m = nominal.num_inputs(), q = nominal.num_outputs();
    Eigen::VectorXd ustd(m), ystd(q), umax(m);
    for (int j = 0; j < m; ++j) {
      ustd(j) = row_std(ex0.data.u.row(j));
      umax(j) = ex0.data.u.row(j).cwiseAbs().maxCoeff();
    }
    for (int i = 0; i < q; ++i) ystd(i) = row_std(ex0.data.y.row(i));
    hc.nominal = nominal;
    hc.nominal.K.resize(0, 0);
    hc.nominal.F.resize(0, 0);
    hc.controller = observer_state_feedback(nominal, ex0.truth.plant.F, ex0.truth.L);
    hc.truth.plant = hc.nominal;
    ExperimentOptions oe = o;
    std::ostringstream d;
    d << to_string(cause) << " hidden in a " << to_string(kind) << " plant (seed " << seed << ", attempt " << attempt
      << "): ";
    std::vector<double> nominal_angles;
    for (const Mode& md : modes(nominal)) nominal_angles.push_back(std::abs(std::arg(md.eigenvalue)));
    auto far_from_modes = [&](double w, double gap) {
      for (double a : nominal_angles)
        if (std::abs(a - w) < gap) return false;
      return true;
    };
    switch (cause) {
      case Cause::kNone: d << "nothing"; break;
      case Cause::kMissingMode: {
        double w = 0;
        for (int t = 0; t < 100; ++t) {
          w = uniform(0.3, 2.2);
          if (far_from_modes(w, 0.3)) break;
        }
        const double zeta = uniform(0.02, 0.08);
        const double radius = std::exp(-zeta * w / std::sqrt(1 - zeta * zeta));
        Eigen::MatrixXd Am(2, 2);
        Am << radius * std::cos(w), radius * std::sin(w), -radius * std::sin(w), radius * std::cos(w);
        Eigen::MatrixXd Bm = gaussian(2, m, rng), Cm = gaussian(q, 2, rng);
        // An unstable plant's loop, designed without the mode, tolerates less of it.
        const double share = kind == HiddenPlant::kSisoUnstable ? uniform(0.1, 0.25) : uniform(0.4, 0.7);
        const double scale = std::sqrt(share * share * markov_energy(nominal.A, nominal.B, nominal.C, 60) /
                                       markov_energy(Am, Bm, Cm, 60));
        Bm *= scale;
        StateSpace t = hc.nominal;
        const Eigen::Index n = t.order();
        t.A = Eigen::MatrixXd::Zero(n + 2, n + 2);
        t.A.topLeftCorner(n, n) = nominal.A;
        t.A.bottomRightCorner(2, 2) = Am;
        t.B.resize(n + 2, m);
        t.B << nominal.B, Bm;
        t.C.resize(q, n + 2);
        t.C << nominal.C, Cm;
        oe.true_plant = t;
        hc.truth.plant = t;
        const double theta = std::acos(std::clamp(std::cos(w) * 1.0, -1.0, 1.0));
        StateSpace one;
        one.dt = o.dt;
        one.A = Am;
        one.B = Eigen::MatrixXd::Zero(2, 1);
        one.C = Eigen::MatrixXd::Zero(1, 2);
        one.D = Eigen::MatrixXd::Zero(1, 1);
        const Mode md = modes(one).back();
        hc.parameters["frequency_hz"] = {md.frequency_hz};
        hc.parameters["damping_ratio"] = {md.damping_ratio};
        d << "mode at " << md.frequency_hz << " Hz (" << theta << " rad), damping " << md.damping_ratio << ", share "
          << share;
        break;
      }
      case Cause::kInputDelay: {
        // One transport delay per input (a 2x2 rig has two actuators, each
        // with its own dead time), 2-8 samples each.
        Eigen::VectorXi delay(m);
        for (int j = 0; j < m; ++j) delay(j) = static_cast<int>(uniform(2.0, 8.999));
        const int longest = delay.maxCoeff();
        auto buffer = std::make_shared<std::deque<Eigen::VectorXd>>();
        oe.input_transform = [buffer, delay, longest, m](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
          // buffer->back() is u(k), buffer->at(size - 1 - d) is u(k - d); zero before the start.
          buffer->push_back(u);
          if (static_cast<int>(buffer->size()) > longest + 1) buffer->pop_front();
          Eigen::VectorXd out = Eigen::VectorXd::Zero(m);
          const int have = static_cast<int>(buffer->size());
          for (int j = 0; j < m; ++j)
            if (have - 1 - delay(j) >= 0) out(j) = (*buffer)[static_cast<size_t>(have - 1 - delay(j))](j);
          return out;
        };
        hc.truth.delay = delay.minCoeff();
        if (m > 1) hc.truth.input_delays = delay;
        std::vector<double> samples_true(static_cast<size_t>(m));
        for (int j = 0; j < m; ++j) samples_true[static_cast<size_t>(j)] = delay(j);
        hc.parameters["samples"] = samples_true;
        d << "delay " << delay.transpose() << " samples";
        break;
      }
      case Cause::kOutputOffset: {
        Eigen::VectorXd off(q);
        for (int i = 0; i < q; ++i) off(i) = signed_uniform(0.5, 2.0) * ystd(i);
        oe.output_disturbance = [off](Eigen::Index) { return off; };
        hc.truth.output_offset = off;
        hc.parameters["offset"] = std::vector<double>(off.data(), off.data() + q);
        d << "output offset " << off.transpose();
        break;
      }
      case Cause::kInputOffset: {
        Eigen::VectorXd off(m);
        for (int j = 0; j < m; ++j) off(j) = signed_uniform(0.5, 2.0) * ustd(j);
        if (kind != HiddenPlant::kSisoUnstable) {
          // Visible at the output: a static shift of at least 0.3 output
          // standard deviations (else the effect is below the noise; redraw).
          const Eigen::VectorXd shift =
              nominal.C * (Eigen::MatrixXd::Identity(nominal.order(), nominal.order()) - nominal.A)
                              .partialPivLu()
                              .solve(nominal.B * off) +
              nominal.D * off;
          if ((shift.cwiseAbs().array() < 0.3 * ystd.array()).any()) {
            last_failure = "input offset invisible at the output";
            continue;
          }
        }
        oe.input_transform = [off](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
          return Eigen::VectorXd(u + off);
        };
        hc.truth.input_offset = off;
        hc.parameters["offset"] = std::vector<double>(off.data(), off.data() + m);
        d << "input offset " << off.transpose();
        break;
      }
      case Cause::kGainError: {
        Eigen::VectorXd ratio(m);
        for (int j = 0; j < m; ++j) ratio(j) = ratio_draw();
        oe.input_transform = [ratio](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
          return Eigen::VectorXd(u.cwiseProduct(ratio));
        };
        hc.truth.input_gain = ratio;
        hc.parameters["ratio"] = std::vector<double>(ratio.data(), ratio.data() + m);
        d << "gain ratio " << ratio.transpose();
        break;
      }
      case Cause::kInputSaturation: {
        Eigen::VectorXd limit(m);
        for (int j = 0; j < m; ++j) limit(j) = uniform(0.35, 0.6) * umax(j);
        oe.input_transform = [limit](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
          return Eigen::VectorXd(u.cwiseMax(-limit).cwiseMin(limit));
        };
        hc.truth.saturation = limit;
        hc.parameters["limit"] = std::vector<double>(limit.data(), limit.data() + m);
        d << "saturation at " << limit.transpose() << " (max |u| " << umax.transpose() << ")";
        break;
      }
      case Cause::kFriction: {
        Eigen::VectorXd level(m);
        for (int j = 0; j < m; ++j) level(j) = uniform(0.3, 0.6) * ustd(j);
        auto prev = std::make_shared<std::pair<bool, double>>(false, 0.0);
        const Eigen::RowVectorXd c0 = nominal.C.row(0);
        oe.input_transform = [level, prev, c0](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd& x) {
          const double pos = c0.dot(x);
          const double v = prev->first ? pos - prev->second : 0.0;
          *prev = {true, pos};
          const double s = v > 0 ? 1.0 : (v < 0 ? -1.0 : 0.0);
          return Eigen::VectorXd(u - level * s);
        };
        hc.truth.friction = level;
        hc.truth.velocity_output = 0;
        hc.parameters["level"] = std::vector<double>(level.data(), level.data() + m);
        d << "Coulomb friction " << level.transpose() << " against the motion of y1";
        break;
      }
      case Cause::kTimeVariation: {
        const double ratio = ratio_draw();
        const Eigen::Index change = static_cast<Eigen::Index>(uniform(0.2, 0.55) * static_cast<double>(samples));
        StateSpace changed = hc.nominal;
        changed.B *= ratio;
        changed.D *= ratio;
        oe.change_sample = change;
        oe.changed_plant = changed;
        hc.truth.change_sample = change;
        hc.truth.change_ratio = Eigen::VectorXd::Constant(m, ratio);
        hc.parameters["change_sample"] = {static_cast<double>(change)};
        hc.parameters["ratio"] = std::vector<double>(static_cast<size_t>(m), ratio);
        d << "gain x" << ratio << " from sample " << change;
        break;
      }
      case Cause::kPeriodicDisturbance: {
        double w = 0;
        for (int t = 0; t < 100; ++t) {
          w = 2 * M_PI * uniform(0.02, 0.45);
          if (far_from_modes(w, 0.15)) break;
        }
        Eigen::VectorXd amp(q), phase(q);
        for (int i = 0; i < q; ++i) {
          amp(i) = uniform(0.3, 1.0) * ystd(i);
          phase(i) = uniform(0.0, 2 * M_PI);
        }
        oe.output_disturbance = [w, amp, phase](Eigen::Index k) {
          Eigen::VectorXd v(amp.size());
          for (Eigen::Index i = 0; i < amp.size(); ++i) v(i) = amp(i) * std::sin(w * static_cast<double>(k) + phase(i));
          return v;
        };
        hc.truth.disturbance_omega = w;
        hc.parameters["frequency_hz"] = {w / (2 * M_PI * o.dt)};
        hc.parameters["amplitude"] = std::vector<double>(amp.data(), amp.data() + q);
        d << "sinusoid at " << w / (2 * M_PI) << " cycles/sample, amplitude " << amp.transpose();
        break;
      }
    }
    Experiment ex;
    try {
      ex = run_closed_loop(nominal, oe, run_seed);
    } catch (const std::runtime_error& e) {
      last_failure = e.what();
      continue;
    }
    if (std::getenv("LOOPID_HIDDEN_DEBUG"))
      std::cerr << d.str() << ": max|y| " << ex.data.y.cwiseAbs().maxCoeff() << " vs std " << ystd.transpose()
                << ", max|u| " << ex.data.u.cwiseAbs().maxCoeff() << " vs std " << ustd.transpose() << "\n";
    if (!well_behaved(ex, ex0)) {
      last_failure = "the loop with the effect diverged or grew 100x: " + d.str();
      continue;
    }
    hc.experiment = std::move(ex);
    hc.description = d.str();
    return hc;
  }
  throw std::runtime_error("hidden_case: no well-behaved draw in 40 attempts; last: " + last_failure);
}

}  // namespace testing
}  // namespace loopid
