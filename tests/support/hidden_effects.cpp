#include "support/hidden_effects.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <deque>
#include <iostream>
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
    case HiddenPlant::kMimoDeficient: return "2x2, B rank 1";
    case HiddenPlant::kMimo3x2: return "stable 3x2";
  }
  return "?";
}

const std::vector<HiddenPlant>& all_kinds() {
  static const std::vector<HiddenPlant> kinds = {HiddenPlant::kSisoStable, HiddenPlant::kSisoUnstable,
                                                 HiddenPlant::kMimo, HiddenPlant::kMimoDeficient,
                                                 HiddenPlant::kMimo3x2};
  return kinds;
}

namespace {

using Rng = std::mt19937_64;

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

// Value below which a share `frac` of the row's samples lie.
double quantile(const Eigen::RowVectorXd& row, double frac) {
  std::vector<double> v(row.data(), row.data() + row.size());
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(std::max(0.0, frac) * static_cast<double>(v.size())));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

// What an effect is drawn from.
struct DrawContext {
  bool broad = false;
  double strength = 1.0;  ///< broad only: 0 = barely visible, 1 = strong
  HiddenPlant kind = HiddenPlant::kSisoStable;
  const StateSpace* nominal = nullptr;
  Eigen::VectorXd ustd, ystd, umax;
  const Experiment* ex0 = nullptr;  ///< the nominal experiment (no effect)
  double dt = 1.0;
};

// The order the input stage applies its parts (diagnose.hpp, ExtendedModel):
// hooks are composed in this order.
int stage(Cause c) {
  switch (c) {
    case Cause::kInputDelay: return 0;
    case Cause::kInputOffset: return 1;
    case Cause::kInputSaturation: return 2;
    case Cause::kDeadZone: return 3;
    case Cause::kFriction: return 4;
    case Cause::kGainError: return 5;
    default: return 6;
  }
}

// Draws the parameters of `cause` into hc (truth, parameters) and the
// description; false (with `why`) when the draw must be redone. The narrow
// family's draws are those of its first version, in the same order.
bool draw_effect(Cause cause, const DrawContext& dc, Rng& rng, HiddenCase* hc, std::ostream& d, std::string* why) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  auto uniform = [&](double a, double b) { return a + (b - a) * unit(rng); };
  auto signed_uniform = [&](double a, double b) { return (unit(rng) < 0.5 ? -1.0 : 1.0) * uniform(a, b); };
  const double s = dc.strength;
  // A ratio away from 1 by a relative deviation: below or above.
  auto ratio_draw = [&]() {
    if (!dc.broad) return unit(rng) < 0.5 ? uniform(0.6, 0.8) : uniform(1.25, 1.6);
    const double dev = 0.08 + 0.5 * s * uniform(0.8, 1.0);
    return unit(rng) < 0.5 ? 1.0 / (1.0 + dev) : 1.0 + dev;
  };
  const StateSpace& nominal = *dc.nominal;
  const int m = nominal.num_inputs(), q = nominal.num_outputs();
  std::vector<double> nominal_angles;
  for (const Mode& md : modes(nominal)) nominal_angles.push_back(std::abs(std::arg(md.eigenvalue)));
  auto far_from_modes = [&](double w, double gap) {
    for (double a : nominal_angles)
      if (std::abs(a - w) < gap) return false;
    return true;
  };
  ExtendedModel& t = hc->truth;
  switch (cause) {
    case Cause::kNone: d << "nothing"; return true;
    case Cause::kMissingMode: {
      double w = 0;
      for (int k = 0; k < 100; ++k) {
        w = dc.broad ? uniform(0.15, 2.5) : uniform(0.3, 2.2);
        if (far_from_modes(w, dc.broad ? 0.2 : 0.3)) break;
      }
      const double zeta = dc.broad ? std::exp(uniform(std::log(0.01), std::log(0.15))) : uniform(0.02, 0.08);
      const double radius = std::exp(-zeta * w / std::sqrt(1 - zeta * zeta));
      Eigen::MatrixXd Am(2, 2);
      Am << radius * std::cos(w), radius * std::sin(w), -radius * std::sin(w), radius * std::cos(w);
      Eigen::MatrixXd Bm = gaussian(2, m, rng), Cm = gaussian(q, 2, rng);
      // An unstable plant's loop, designed without the mode, tolerates less of it.
      const bool unstable = dc.kind == HiddenPlant::kSisoUnstable;
      const double share = dc.broad ? (unstable ? 0.05 + 0.2 * s : 0.1 + 0.6 * s)
                                    : (unstable ? uniform(0.1, 0.25) : uniform(0.4, 0.7));
      const double scale = std::sqrt(share * share * markov_energy(nominal.A, nominal.B, nominal.C, 60) /
                                     markov_energy(Am, Bm, Cm, 60));
      Bm *= scale;
      StateSpace p = t.plant;
      const Eigen::Index n = p.order();
      p.A = Eigen::MatrixXd::Zero(n + 2, n + 2);
      p.A.topLeftCorner(n, n) = t.plant.A;
      p.A.bottomRightCorner(2, 2) = Am;
      p.B.resize(n + 2, m);
      p.B << t.plant.B, Bm;
      p.C.resize(q, n + 2);
      p.C << t.plant.C, Cm;
      t.plant = p;
      StateSpace one;
      one.dt = dc.dt;
      one.A = Am;
      one.B = Eigen::MatrixXd::Zero(2, 1);
      one.C = Eigen::MatrixXd::Zero(1, 2);
      one.D = Eigen::MatrixXd::Zero(1, 1);
      const Mode md = modes(one).back();
      hc->parameters["frequency_hz"] = {md.frequency_hz};
      hc->parameters["damping_ratio"] = {md.damping_ratio};
      d << "mode at " << md.frequency_hz << " Hz (" << w << " rad), damping " << md.damping_ratio << ", share "
        << share;
      return true;
    }
    case Cause::kInputDelay: {
      // One transport delay per input (a 2x2 rig has two actuators, each
      // with its own dead time).
      Eigen::VectorXi delay(m);
      for (int j = 0; j < m; ++j)
        delay(j) = static_cast<int>(dc.broad ? uniform(1.0, 2.0 + (dc.kind == HiddenPlant::kSisoUnstable ? 4.0 : 9.0) * s - 1e-9)
                                             : uniform(2.0, 8.999));
      t.delay = delay.minCoeff();
      if (m > 1) t.input_delays = delay;
      std::vector<double> samples_true(static_cast<size_t>(m));
      for (int j = 0; j < m; ++j) samples_true[static_cast<size_t>(j)] = delay(j);
      hc->parameters["samples"] = samples_true;
      d << "delay " << delay.transpose() << " samples";
      return true;
    }
    case Cause::kOutputOffset: {
      Eigen::VectorXd off(q);
      for (int i = 0; i < q; ++i)
        off(i) = (dc.broad ? signed_uniform(0.1 + 1.5 * s, 0.15 + 1.9 * s) : signed_uniform(0.5, 2.0)) * dc.ystd(i);
      t.output_offset = off;
      hc->parameters["offset"] = std::vector<double>(off.data(), off.data() + q);
      d << "output offset " << off.transpose();
      return true;
    }
    case Cause::kInputOffset: {
      Eigen::VectorXd off(m);
      for (int j = 0; j < m; ++j)
        off(j) = (dc.broad ? signed_uniform(0.1 + 1.5 * s, 0.15 + 1.9 * s) : signed_uniform(0.5, 2.0)) * dc.ustd(j);
      if (dc.kind != HiddenPlant::kSisoUnstable) {
        // Visible at the output: a static shift of at least 0.3 (broad: 0.1)
        // output standard deviations (else the effect is below the noise; redraw).
        const Eigen::VectorXd shift =
            nominal.C * (Eigen::MatrixXd::Identity(nominal.order(), nominal.order()) - nominal.A)
                            .partialPivLu()
                            .solve(nominal.B * off) +
            nominal.D * off;
        if ((shift.cwiseAbs().array() < (dc.broad ? 0.1 : 0.3) * dc.ystd.array()).all() ||
            (!dc.broad && (shift.cwiseAbs().array() < 0.3 * dc.ystd.array()).any())) {
          *why = "input offset invisible at the output";
          return false;
        }
        hc->parameters["output_shift"] = std::vector<double>(shift.data(), shift.data() + q);
      }
      t.input_offset = off;
      hc->parameters["offset"] = std::vector<double>(off.data(), off.data() + m);
      d << "input offset " << off.transpose();
      return true;
    }
    case Cause::kGainError: {
      Eigen::VectorXd ratio(m);
      for (int j = 0; j < m; ++j) ratio(j) = ratio_draw();
      t.input_gain = ratio;
      hc->parameters["ratio"] = std::vector<double>(ratio.data(), ratio.data() + m);
      d << "gain ratio " << ratio.transpose();
      return true;
    }
    case Cause::kInputSaturation: {
      Eigen::VectorXd limit(m);
      for (int j = 0; j < m; ++j)
        limit(j) = (dc.broad ? 0.9 - 0.55 * s * uniform(0.9, 1.0) : uniform(0.35, 0.6)) * dc.umax(j);
      t.saturation = limit;
      hc->parameters["limit"] = std::vector<double>(limit.data(), limit.data() + m);
      d << "saturation at " << limit.transpose() << " (max |u| " << dc.umax.transpose() << ")";
      return true;
    }
    case Cause::kFriction: {
      Eigen::VectorXd level(m);
      for (int j = 0; j < m; ++j) level(j) = (dc.broad ? 0.05 + 0.55 * s * uniform(0.9, 1.0) : uniform(0.3, 0.6)) * dc.ustd(j);
      t.friction = level;
      t.velocity_output = 0;
      hc->parameters["level"] = std::vector<double>(level.data(), level.data() + m);
      d << "Coulomb friction " << level.transpose() << " against the motion of y1";
      return true;
    }
    case Cause::kTimeVariation: {
      const double ratio = ratio_draw();
      const Eigen::Index N = dc.ex0->data.samples();
      const Eigen::Index change = static_cast<Eigen::Index>(
          (dc.broad ? uniform(0.15, 0.6) : uniform(0.2, 0.55)) * static_cast<double>(N));
      t.change_sample = change;
      t.change_ratio = Eigen::VectorXd::Constant(m, ratio);
      hc->parameters["change_sample"] = {static_cast<double>(change)};
      hc->parameters["ratio"] = std::vector<double>(static_cast<size_t>(m), ratio);
      d << "gain x" << ratio << " from sample " << change;
      return true;
    }
    case Cause::kPeriodicDisturbance: {
      double w = 0;
      for (int k = 0; k < 100; ++k) {
        w = 2 * M_PI * (dc.broad ? uniform(0.01, 0.45) : uniform(0.02, 0.45));
        if (far_from_modes(w, dc.broad ? 0.05 : 0.15)) break;
      }
      Eigen::VectorXd amp(q), phase(q);
      for (int i = 0; i < q; ++i) {
        amp(i) = (dc.broad ? 0.05 + 0.95 * s * uniform(0.8, 1.0) : uniform(0.3, 1.0)) * dc.ystd(i);
        phase(i) = uniform(0.0, 2 * M_PI);
      }
      // amp sin(w k + φ) = amp sin φ cos(w k) + amp cos φ sin(w k).
      t.disturbance_omega = w;
      t.disturbance_amplitude.resize(q, 2);
      t.disturbance_amplitude.col(0) = amp.cwiseProduct(phase.array().sin().matrix());
      t.disturbance_amplitude.col(1) = amp.cwiseProduct(phase.array().cos().matrix());
      hc->parameters["frequency_hz"] = {w / (2 * M_PI * dc.dt)};
      hc->parameters["amplitude"] = std::vector<double>(amp.data(), amp.data() + q);
      d << "sinusoid at " << w / (2 * M_PI) << " cycles/sample, amplitude " << amp.transpose();
      return true;
    }
    case Cause::kOutputSaturation: {
      // The sensor's range: one side (or both) clips a share of the samples
      // of the nominal record, 1 % (barely visible) to 30 % (strong).
      t.output_low = Eigen::VectorXd::Constant(q, -HUGE_VAL);
      t.output_high = Eigen::VectorXd::Constant(q, HUGE_VAL);
      std::vector<double> limit(static_cast<size_t>(q));
      const int sides = unit(rng) < 0.3 ? 2 : 1;
      const bool high = unit(rng) < 0.5;
      for (int i = 0; i < q; ++i) {
        const double share = (0.01 + 0.29 * s) * uniform(0.8, 1.0);
        const Eigen::RowVectorXd y = dc.ex0->data.y.row(i);
        if (sides == 2 || high) t.output_high(i) = quantile(y, 1.0 - share);
        if (sides == 2 || !high) t.output_low(i) = quantile(y, share);
        limit[static_cast<size_t>(i)] = (sides == 2 || high) ? t.output_high(i) : t.output_low(i);
      }
      hc->parameters["limit"] = limit;
      d << "output clipped to [" << t.output_low.transpose() << "] .. [" << t.output_high.transpose() << "]";
      return true;
    }
    case Cause::kDeadZone: {
      Eigen::VectorXd width(m);
      for (int j = 0; j < m; ++j) width(j) = (0.05 + 0.6 * s * uniform(0.9, 1.0)) * dc.ustd(j);
      if (!dc.broad)
        for (int j = 0; j < m; ++j) width(j) = uniform(0.3, 0.6) * dc.ustd(j);
      t.dead_zone = width;
      hc->parameters["width"] = std::vector<double>(width.data(), width.data() + m);
      d << "dead zone of half-width " << width.transpose();
      return true;
    }
  }
  return true;
}

// Installs the effect of `cause` (its parameters in `truth`) into `oe`,
// composing with the hooks already there. `nominal` is the plant the
// controller was designed on; `change_at` the change sample in this run.
void install_effect(Cause cause, const ExtendedModel& truth, const StateSpace& nominal, ExperimentOptions* oe,
                    Eigen::Index change_at) {
  using Transform = std::function<Eigen::VectorXd(Eigen::Index, const Eigen::VectorXd&, const Eigen::VectorXd&)>;
  const Transform prev = oe->input_transform;
  auto chain = [oe, prev](std::function<Eigen::VectorXd(Eigen::Index, const Eigen::VectorXd&, const Eigen::VectorXd&)> f) {
    if (!prev) {
      oe->input_transform = f;
      return;
    }
    oe->input_transform = [prev, f](Eigen::Index k, const Eigen::VectorXd& u, const Eigen::VectorXd& x) {
      return f(k, prev(k, u, x), x);
    };
  };
  auto add_output = [oe](std::function<Eigen::VectorXd(Eigen::Index)> f) {
    const auto before = oe->output_disturbance;
    if (!before) {
      oe->output_disturbance = f;
      return;
    }
    oe->output_disturbance = [before, f](Eigen::Index k) { return Eigen::VectorXd(before(k) + f(k)); };
  };
  const int m = nominal.num_inputs();
  switch (cause) {
    case Cause::kNone: break;
    case Cause::kMissingMode: oe->true_plant = truth.plant; break;
    case Cause::kInputDelay: {
      Eigen::VectorXi delay(m);
      for (int j = 0; j < m; ++j) delay(j) = truth.input_delay(j);
      const int longest = delay.maxCoeff();
      auto buffer = std::make_shared<std::deque<Eigen::VectorXd>>();
      chain([buffer, delay, longest, m](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
        // buffer->back() is u(k), buffer->at(size - 1 - d) is u(k - d); zero before the start.
        buffer->push_back(u);
        if (static_cast<int>(buffer->size()) > longest + 1) buffer->pop_front();
        Eigen::VectorXd out = Eigen::VectorXd::Zero(m);
        const int have = static_cast<int>(buffer->size());
        for (int j = 0; j < m; ++j)
          if (have - 1 - delay(j) >= 0) out(j) = (*buffer)[static_cast<size_t>(have - 1 - delay(j))](j);
        return out;
      });
      break;
    }
    case Cause::kOutputOffset: {
      const Eigen::VectorXd off = truth.output_offset;
      add_output([off](Eigen::Index) { return off; });
      break;
    }
    case Cause::kInputOffset: {
      const Eigen::VectorXd off = truth.input_offset;
      chain([off](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) { return Eigen::VectorXd(u + off); });
      break;
    }
    case Cause::kGainError: {
      const Eigen::VectorXd ratio = truth.input_gain;
      chain([ratio](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
        return Eigen::VectorXd(u.cwiseProduct(ratio));
      });
      break;
    }
    case Cause::kInputSaturation: {
      const Eigen::VectorXd limit = truth.saturation;
      chain([limit](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
        return Eigen::VectorXd(u.cwiseMax(-limit).cwiseMin(limit));
      });
      break;
    }
    case Cause::kDeadZone: {
      const Eigen::VectorXd width = truth.dead_zone;
      chain([width](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd&) {
        Eigen::VectorXd out = u;
        for (Eigen::Index j = 0; j < u.size(); ++j)
          out(j) = (u(j) > 0 ? 1.0 : -1.0) * std::max(std::abs(u(j)) - width(j), 0.0);
        return out;
      });
      break;
    }
    case Cause::kFriction: {
      const Eigen::VectorXd level = truth.friction;
      auto last = std::make_shared<std::pair<bool, double>>(false, 0.0);
      const Eigen::RowVectorXd c0 = nominal.C.row(0);
      chain([level, last, c0](Eigen::Index, const Eigen::VectorXd& u, const Eigen::VectorXd& x) {
        const double pos = c0.dot(x.head(c0.size()));
        const double v = last->first ? pos - last->second : 0.0;
        *last = {true, pos};
        const double sg = v > 0 ? 1.0 : (v < 0 ? -1.0 : 0.0);
        return Eigen::VectorXd(u - level * sg);
      });
      break;
    }
    case Cause::kTimeVariation: {
      StateSpace changed = oe->true_plant.order() > 0 ? oe->true_plant : nominal;
      changed.K.resize(0, 0);
      changed.F.resize(0, 0);
      changed.B = changed.B * truth.change_ratio.asDiagonal();
      changed.D = changed.D * truth.change_ratio.asDiagonal();
      oe->change_sample = change_at;
      oe->changed_plant = changed;
      break;
    }
    case Cause::kPeriodicDisturbance: {
      const double w = truth.disturbance_omega;
      const Eigen::MatrixXd a = truth.disturbance_amplitude;
      add_output([w, a](Eigen::Index k) {
        const double wk = w * static_cast<double>(k);
        return Eigen::VectorXd(a.col(0) * std::cos(wk) + a.col(1) * std::sin(wk));
      });
      break;
    }
    case Cause::kOutputSaturation: {
      const Eigen::VectorXd lo = truth.output_low, hi = truth.output_high;
      oe->output_transform = [lo, hi](Eigen::Index, const Eigen::VectorXd& y) {
        return Eigen::VectorXd(y.cwiseMax(lo).cwiseMin(hi));
      };
      break;
    }
  }
}

// A decentralised discrete PID per input j on output j (j < m):
//   u_j = r_j − (Kp y_j + Ki s_j + Kd (y_j − y_j,prev)),  s_j+ = s_j + y_j,
// as a Controller from [r; y] (state [s_j; y_j,prev] per loop). Tuned on the
// nominal plant's DC gain by random search until the loop is stable with a
// margin (spectral radius <= 0.995); false when no tuning is.
bool pid_controller(const StateSpace& p, Rng& rng, Controller* out, std::string* text) {
  const int n = static_cast<int>(p.order()), m = p.num_inputs(), q = p.num_outputs();
  if (q < m || (p.D.size() && p.D.cwiseAbs().maxCoeff() > 0)) return false;
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const Eigen::MatrixXd G =
      p.C * (Eigen::MatrixXd::Identity(n, n) - p.A).partialPivLu().solve(p.B);
  for (int attempt = 0; attempt < 40; ++attempt) {
    const double shrink = std::pow(0.8, attempt / 4);
    Eigen::MatrixXd Ac = Eigen::MatrixXd::Zero(2 * m, 2 * m), Bc = Eigen::MatrixXd::Zero(2 * m, m + q),
                    Cc = Eigen::MatrixXd::Zero(m, 2 * m), Dc = Eigen::MatrixXd::Zero(m, m + q);
    std::ostringstream o;
    for (int j = 0; j < m; ++j) {
      const double g = std::abs(G(j, j)) > 1e-6 ? G(j, j) : 1.0;
      const double kp = shrink * (0.2 + 0.8 * unit(rng)) / g;
      const double ki = kp * (0.01 + 0.09 * unit(rng));
      const double kd = kp * 0.5 * unit(rng);
      Ac(2 * j, 2 * j) = 1.0;  // s+ = s + y_j; y_prev+ = y_j
      Bc(2 * j, m + j) = 1.0;
      Bc(2 * j + 1, m + j) = 1.0;
      Cc(j, 2 * j) = -ki;
      Cc(j, 2 * j + 1) = kd;
      Dc(j, j) = 1.0;
      Dc(j, m + j) = -(kp + kd);
      o << (j ? ", " : "") << "Kp " << kp << " Ki " << ki << " Kd " << kd;
    }
    // Closed loop: x+ = (A + B Dy C) x + B Cc xc, xc+ = Bcy C x + Ac xc.
    const Eigen::MatrixXd Dy = Dc.rightCols(q), Bcy = Bc.rightCols(q);
    Eigen::MatrixXd Acl(n + 2 * m, n + 2 * m);
    Acl << p.A + p.B * Dy * p.C, p.B * Cc, Bcy * p.C, Ac;
    if (spectral_radius(Acl) <= 0.995) {
      std::vector<int> map(static_cast<size_t>(m + q));
      for (int i = 0; i < m + q; ++i) map[static_cast<size_t>(i)] = i;
      *out = state_space_controller(Ac, Bc, Cc, Dc, map, m, q);
      out->origin = "PID";
      *text = "PID (" + o.str() + ")";
      return true;
    }
  }
  return false;
}

// A step test: each reference holds a random level ±amplitude for a random
// stretch (N/12 to N/5 samples).
Eigen::MatrixXd step_reference(int m, Eigen::Index N, double amplitude, Rng& rng) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  Eigen::MatrixXd r(m, N);
  for (int j = 0; j < m; ++j) {
    Eigen::Index k = 0;
    while (k < N) {
      const Eigen::Index len = std::max<Eigen::Index>(
          20, static_cast<Eigen::Index>((1.0 / 12 + unit(rng) * (1.0 / 5 - 1.0 / 12)) * static_cast<double>(N)));
      const double level = amplitude * (unit(rng) < 0.5 ? -1.0 : 1.0) * (0.5 + 0.5 * unit(rng));
      r.row(j).segment(k, std::min(len, N - k)).setConstant(level);
      k += len;
    }
  }
  return r;
}

// How the case is drawn (narrow: the first version's fixed choices).
struct Setup {
  PlantOptions plant;
  ExperimentOptions experiment;
  double strength = 1.0;
  bool pid = false;
  bool step_validation = false;
  double step_amplitude = 2.0;  ///< of the step test, in standard deviations of r
  std::uint64_t noise_redraw = 0;  ///< added to the recorded run's seed (broad_hidden_case)
};

HiddenCase draw_case(const std::vector<Cause>& causes_in, HiddenPlant kind, Rng& rng, const Setup& setup,
                     bool broad, std::uint64_t seed) {
  std::vector<Cause> causes = causes_in;
  std::stable_sort(causes.begin(), causes.end(), [](Cause a, Cause b) { return stage(a) < stage(b); });
  const ExperimentOptions& o = setup.experiment;
  std::string last_failure;
  for (int attempt = 0; attempt < 40; ++attempt) {
    HiddenCase hc;
    hc.cause = causes_in.empty() ? Cause::kNone : causes_in.front();
    hc.causes = causes_in;
    hc.kind = kind;
    // Broad: a draw that destabilises the loop is redrawn smaller after ten tries.
    const double strength = broad && attempt >= 10 ? setup.strength * std::pow(0.85, attempt - 9) : setup.strength;
    hc.strength = strength;
    StateSpace nominal;
    try {
      nominal = random_plant(setup.plant, rng);
    } catch (const std::runtime_error&) {
      continue;
    }
    nominal.dt = o.dt;
    const std::uint64_t run_seed = rng();
    ExperimentOptions base = o;
    Controller pid;
    std::string pid_text;
    const bool use_pid = setup.pid && pid_controller(nominal, rng, &pid, &pid_text);
    if (use_pid) base.controller = &pid;
    Experiment ex0;
    try {
      ex0 = run_closed_loop(nominal, base, run_seed);
    } catch (const std::runtime_error&) {
      continue;
    }
    const int m = nominal.num_inputs(), q = nominal.num_outputs();
    DrawContext dc;
    dc.broad = broad;
    dc.strength = strength;
    dc.kind = kind;
    dc.ex0 = &ex0;
    dc.dt = o.dt;
    dc.ustd.resize(m);
    dc.umax.resize(m);
    dc.ystd.resize(q);
    for (int j = 0; j < m; ++j) {
      dc.ustd(j) = row_std(ex0.data.u.row(j));
      dc.umax(j) = ex0.data.u.row(j).cwiseAbs().maxCoeff();
    }
    for (int i = 0; i < q; ++i) dc.ystd(i) = row_std(ex0.data.y.row(i));
    hc.nominal = nominal;
    hc.nominal.K.resize(0, 0);
    hc.nominal.F.resize(0, 0);
    dc.nominal = &hc.nominal;
    hc.controller = use_pid ? pid : observer_state_feedback(nominal, ex0.truth.plant.F, ex0.truth.L);
    hc.truth.plant = hc.nominal;
    std::ostringstream d;
    d << (causes_in.size() > 1 ? "effects hidden" : (causes_in.empty() ? "none" : to_string(causes_in[0])))
      << " in a " << to_string(kind) << " plant of order " << nominal.order() << " (seed " << seed << ", attempt "
      << attempt << ", dt " << o.dt << ", " << o.samples << " samples";
    if (broad) d << ", strength " << strength << ", " << (use_pid ? pid_text : "observer controller")
                 << ", validation " << (setup.step_validation ? "step test" : "holdout");
    d << "): ";
    bool drawn = true;
    for (size_t i = 0; i < causes.size() && drawn; ++i) {
      if (i) d << " + ";
      drawn = draw_effect(causes[i], dc, rng, &hc, d, &last_failure);
    }
    if (!drawn) continue;
    ExperimentOptions oe = base;
    for (Cause c : causes) install_effect(c, hc.truth, hc.nominal, &oe, hc.truth.change_sample);
    Experiment ex;
    try {
      ex = run_closed_loop(nominal, oe, run_seed + setup.noise_redraw);
    } catch (const std::runtime_error& e) {
      last_failure = e.what();
      continue;
    }
    if (std::getenv("LOOPID_HIDDEN_DEBUG"))
      std::cerr << d.str() << ": max|y| " << ex.data.y.cwiseAbs().maxCoeff() << " vs std " << dc.ystd.transpose()
                << ", max|u| " << ex.data.u.cwiseAbs().maxCoeff() << " vs std " << dc.ustd.transpose() << "\n";
    if (!well_behaved(ex, ex0)) {
      last_failure = "the loop with the effect diverged or grew 100x: " + d.str();
      continue;
    }
    if (setup.step_validation) {
      // A separate step test after the experiment: a new record from rest,
      // the same effects (a plant change has happened by then).
      hc.ident = ex.data;
      ExperimentOptions ov = base;
      ov.samples = std::max<Eigen::Index>(600, o.samples * 3 / 10);
      double rstd = 0;
      for (int j = 0; j < m; ++j) rstd = std::max(rstd, row_std(ex.data.r.row(j)));
      ov.reference = step_reference(m, ov.samples, setup.step_amplitude * rstd, rng);
      for (Cause c : causes) install_effect(c, hc.truth, hc.nominal, &ov, 0);
      Experiment exv;
      try {
        exv = run_closed_loop(nominal, ov, run_seed + 1);
      } catch (const std::runtime_error& e) {
        last_failure = e.what();
        continue;
      }
      if (!well_behaved(exv, ex0)) {
        last_failure = "the step test with the effect diverged: " + d.str();
        continue;
      }
      hc.valid = exv.data;
      hc.validation_continues = false;
    } else {
      split(ex.data, 0.3, &hc.ident, &hc.valid);
    }
    hc.experiment = std::move(ex);
    hc.description = d.str();
    return hc;
  }
  throw std::runtime_error("hidden case: no well-behaved draw in 40 attempts; last: " + last_failure);
}

}  // namespace

HiddenCase hidden_case(Cause cause, HiddenPlant kind, std::uint64_t seed, Eigen::Index samples) {
  std::seed_seq seq{seed, std::uint64_t{0xd1a9}, static_cast<std::uint64_t>(cause), static_cast<std::uint64_t>(kind)};
  Rng rng(seq);
  Setup setup;
  setup.plant = kind == HiddenPlant::kSisoStable     ? siso_stable(4)
                : kind == HiddenPlant::kSisoUnstable ? siso_unstable(4)
                                                     : mimo_2x2(4);
  setup.experiment.samples = samples;
  setup.experiment.burn_in = 0;  // the rig starts at rest
  std::vector<Cause> causes;
  if (cause != Cause::kNone) causes.push_back(cause);
  HiddenCase hc = draw_case(causes, kind, rng, setup, false, seed);
  hc.cause = cause;
  return hc;
}

HiddenCase hidden_case_step_test(Cause cause, HiddenPlant kind, std::uint64_t seed, double step_amplitude) {
  std::seed_seq seq{seed, std::uint64_t{0x57e9}, static_cast<std::uint64_t>(cause), static_cast<std::uint64_t>(kind)};
  Rng rng(seq);
  Setup setup;
  setup.plant = kind == HiddenPlant::kSisoStable     ? siso_stable(4)
                : kind == HiddenPlant::kSisoUnstable ? siso_unstable(4)
                                                     : mimo_2x2(4);
  setup.experiment.burn_in = 0;
  setup.step_validation = true;
  setup.step_amplitude = step_amplitude;
  HiddenCase hc = draw_case({cause}, kind, rng, setup, false, seed);
  return hc;
}

HiddenCase broad_hidden_case(const std::vector<Cause>& causes, HiddenPlant kind, std::uint64_t seed,
                             std::uint64_t noise_redraw) {
  std::vector<std::uint64_t> key{seed, std::uint64_t{0xb40ad}, static_cast<std::uint64_t>(kind)};
  for (Cause c : causes) key.push_back(static_cast<std::uint64_t>(c) + 1);
  std::seed_seq seq(key.begin(), key.end());
  Rng rng(seq);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  auto uniform = [&](double a, double b) { return a + (b - a) * unit(rng); };
  Setup setup;
  const bool mimo = kind == HiddenPlant::kMimo || kind == HiddenPlant::kMimoDeficient || kind == HiddenPlant::kMimo3x2;
  PlantOptions& po = setup.plant;
  po.order = mimo ? static_cast<int>(uniform(2.0, 6.999)) : static_cast<int>(uniform(2.0, 8.999));
  po.inputs = mimo ? 2 : 1;
  po.outputs = kind == HiddenPlant::kMimo3x2 ? 3 : po.inputs;
  po.kind = kind == HiddenPlant::kSisoUnstable ? (unit(rng) < 0.5 ? PlantKind::kUnstableReal : PlantKind::kUnstablePair)
                                               : PlantKind::kStable;
  if (po.kind == PlantKind::kUnstablePair) po.order = std::max(po.order, 3);
  po.min_damping = 0.01;
  po.max_damping = 0.3;
  po.min_hsv_ratio = 1e-2;
  po.input_rank = kind == HiddenPlant::kMimoDeficient ? 1 : 0;
  static const double kDt[] = {0.001, 0.002, 0.01, 0.05, 0.1, 1.0};
  ExperimentOptions& o = setup.experiment;
  o.dt = kDt[static_cast<int>(uniform(0.0, 5.999))];
  o.samples = static_cast<Eigen::Index>(uniform(4000.0, 12000.0));
  o.burn_in = 0;
  o.process_noise = std::exp(uniform(std::log(0.01), std::log(0.15)));
  o.measurement_noise = std::exp(uniform(std::log(0.01), std::log(0.15)));
  o.excitation = unit(rng) < 0.5 ? ExcitationKind::kWhite : ExcitationKind::kPrbs;
  setup.strength = unit(rng);
  setup.pid = unit(rng) < 0.4;
  setup.step_validation = unit(rng) < 0.4;
  setup.noise_redraw = noise_redraw;
  return draw_case(causes, kind, rng, setup, true, seed);
}

}  // namespace testing
}  // namespace loopid
