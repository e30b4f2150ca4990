#include "support/coverage.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/recursive.hpp"
#include "core/okid/identify.hpp"
#include "support/closed_loop.hpp"

namespace loopid::testing {

const std::vector<CoverageFamily>& coverage_families() {
  static const std::vector<CoverageFamily> f = {
      {"SISO stable, white", 1, false, false},      {"SISO stable, coloured", 1, false, true},
      {"SISO unstable, white", 1, true, false},     {"SISO unstable, coloured", 1, true, true},
      {"2x2 stable, white", 2, false, false},       {"2x2 stable, coloured", 2, false, true},
      {"2x2 unstable, white", 2, true, false},      {"2x2 unstable, coloured", 2, true, true},
  };
  return f;
}

namespace {

/// One eigenvalue per mode: the ones with Im ≥ 0.
std::vector<std::complex<double>> mode_eigenvalues(const Eigen::VectorXcd& p) {
  std::vector<std::complex<double>> out;
  for (Eigen::Index i = 0; i < p.size(); ++i)
    if (p(i).imag() >= -1e-12) out.push_back(p(i));
  return out;
}

/// The minimum-distance assignment of `truth` to entries of `est`
/// (|est| ≥ |truth|; exhaustive over permutations for up to 8 candidates).
std::vector<int> assign(const std::vector<std::complex<double>>& truth, const std::vector<std::complex<double>>& est) {
  std::vector<int> idx(est.size());
  std::iota(idx.begin(), idx.end(), 0);
  std::vector<int> best(truth.size(), -1);
  if (est.size() < truth.size()) return best;
  double best_cost = std::numeric_limits<double>::infinity();
  std::sort(idx.begin(), idx.end());
  do {
    double c = 0;
    for (size_t i = 0; i < truth.size(); ++i) c += std::abs(truth[i] - est[static_cast<size_t>(idx[i])]);
    if (c < best_cost) {
      best_cost = c;
      for (size_t i = 0; i < truth.size(); ++i) best[i] = idx[i];
    }
  } while (std::next_permutation(idx.begin(), idx.end()));
  return best;
}

void judge(CoverageRun* run, const std::string& what, double truth, const Interval& in) {
  CoverageCount& c = run->counts[what];
  if (std::isinf(in.std)) {
    ++c.undetermined;
    return;
  }
  ++c.judged;
  const bool inside = in.low <= truth && truth <= in.high;
  c.covered += inside;
  const double z = in.std > 0 ? std::abs(in.value - truth) / in.std : (inside ? 0.0 : HUGE_VAL);
  if (z > run->worst_z) {
    run->worst_z = z;
    std::ostringstream s;
    s << what << " est " << in.value << " truth " << truth << " std " << in.std;
    run->worst = s.str();
  }
}

void frequency_damping(std::complex<double> z, double dt, double* f, double* zeta) {
  const std::complex<double> s = std::log(z) / dt;
  *f = std::abs(s) / (2 * M_PI);
  *zeta = std::abs(s) > 0 ? -s.real() / std::abs(s) : 1.0;
}

/// The intervals of `res` judged against `truth` (modes matched by
/// eigenvalue, DC gain, FRF magnitude at three frequencies) into `run`.
void judge_model(const StateSpace& truth, const IdentifyResult& res, CoverageRun* run) {
  // Modes: one per pair or real pole, matched by eigenvalue.
  const std::vector<std::complex<double>> tz = mode_eigenvalues(truth.poles());
  std::vector<std::complex<double>> ez;
  std::vector<size_t> entry;  // index into res.modes
  for (size_t i = 0; i < res.modes.size(); ++i)
    if (res.modes[i].eigenvalue.imag() >= -1e-12) {
      ez.push_back(res.modes[i].eigenvalue);
      entry.push_back(i);
    }
  const std::vector<int> a = ez.size() <= 8 ? assign(tz, ez) : std::vector<int>(tz.size(), -1);
  for (size_t i = 0; i < tz.size(); ++i) {
    double f, zeta;
    frequency_damping(tz[i], truth.dt, &f, &zeta);
    if (a[i] < 0) {
      ++run->counts["frequency_hz"].judged;
      ++run->counts["damping_ratio"].judged;
      continue;
    }
    const ModeUncertainty& mu = res.uncertainty.modes[entry[static_cast<size_t>(a[i])]];
    judge(run, "frequency_hz", f, mu.frequency_hz);
    // A real pole's "damping" is 1 (or -1 unstable) exactly: no information.
    if (std::abs(tz[i].imag()) > 1e-12) judge(run, "damping_ratio", zeta, mu.damping_ratio);
  }
  if (res.uncertainty.has_dc_gain) {
    const Eigen::MatrixXd g = truth.dc_gain();
    for (Eigen::Index i = 0; i < g.size(); ++i)
      judge(run, "dc_gain", g.reshaped()(i),
            interval(res.uncertainty.dc_gain.reshaped()(i),
                     std::pow(res.uncertainty.dc_gain_std.reshaped()(i), 2)));
  }
  // FRF magnitude at three frequencies across the band.
  Eigen::VectorXd f(3);
  f << 0.03 / truth.dt, 0.12 / truth.dt, 0.3 / truth.dt;
  const ResponseBand b = frequency_response_band(res.uncertainty.covariance, f);
  for (Eigen::Index k = 0; k < f.size(); ++k) {
    const Eigen::MatrixXcd G = truth.frequency_response(f(k));
    for (Eigen::Index c = 0; c < b.magnitude_db_low.rows(); ++c) {
      const double t = 20 * std::log10(std::abs(G(c / truth.num_inputs(), c % truth.num_inputs())));
      const double mid = 0.5 * (b.magnitude_db_low(c, k) + b.magnitude_db_high(c, k));
      judge(run, "frf_magnitude", t, interval(mid, std::pow(b.magnitude_db_std(c, k), 2)));
    }
  }
}

}  // namespace

Experiment coverage_experiment(const CoverageFamily& family, std::uint64_t seed, double* snr_out) {
  std::mt19937_64 rng(seed * 7919 + 17);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const int orders_siso[] = {2, 3, 4, 6}, orders_mimo[] = {2, 4};
  const int order = family.outputs == 1 ? orders_siso[rng() % 4] : orders_mimo[rng() % 2];
  FamilyMember member{"coverage", family.outputs, family.unstable ? PlantKind::kUnstableReal : PlantKind::kStable, 0};
  PlantOptions po = family_plant(member, order);
  if (family.unstable && order < 3) po.order = 3;
  ExperimentOptions eo;
  eo.samples = static_cast<Eigen::Index>(
      std::exp(std::log(family.min_samples) + unit(rng) * (std::log(family.max_samples) - std::log(family.min_samples))));
  eo.dt = std::pow(10.0, -3.0 + 3.0 * unit(rng));
  const double snr = std::pow(10.0, -1.5 + 1.0 * unit(rng));  // noise std 0.03 .. 0.3 of the excitation
  if (family.coloured) {
    eo.noise = NoiseForm::kStandard;
    eo.process_noise = snr;
    eo.measurement_noise = 0.2 * snr;
  } else {
    eo.noise = NoiseForm::kStandard;
    eo.process_noise = 0.05 * snr;
    eo.measurement_noise = snr;
  }
  if (snr_out != nullptr) *snr_out = snr;
  return make_experiment(po, eo, seed);
}

CoverageRun coverage_run(const CoverageFamily& family, std::uint64_t seed, Refinement refine, Method method) {
  CoverageRun run;
  double snr = 0.0;
  Experiment ex;
  try {
    ex = coverage_experiment(family, seed, &snr);
  } catch (const std::exception& e) {
    run.note = std::string("experiment: ") + e.what();
    return run;
  }
  run.samples = ex.data.samples();
  IdentifyOptions io;
  io.uncertainty.order_draws = 0;
  io.refine = refine;
  io.method = method;
  const IdentifyResult res =
      method == Method::kRecursive   ? identify_recursive(ex.data, nullptr, io, RecursiveOptions()).result
      : method == Method::kFrequency ? identify_frequency_data(ex.data, nullptr, io, FrequencyOptions(), WelchOptions()).result
                                     : identify(ex.data, nullptr, io);
  std::ostringstream desc;
  desc << to_string(method) << " " << family.name << " seed " << seed << " n " << ex.truth.plant.order() << " N "
       << ex.data.samples() << " dt " << ex.data.dt << " noise " << snr;
  if (res.status != Status::kSuccess || res.uncertainty.status != Status::kSuccess) {
    run.note = desc.str() + ": " + res.message + " / " + res.uncertainty.reason;
    return run;
  }
  run.identified = true;
  run.order_right = res.model.order() == ex.truth.plant.order();
  desc << " order " << res.model.order();
  run.note = desc.str();
  judge_model(ex.truth.plant, res, &run);
  return run;
}

CoverageRun frf_coverage_run(int outputs, std::uint64_t seed) {
  CoverageRun run;
  std::mt19937_64 rng(seed * 104729 + 3);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::normal_distribution<double> normal;
  const int orders_siso[] = {2, 3, 4, 6}, orders_mimo[] = {2, 4};
  const int order = outputs == 1 ? orders_siso[rng() % 4] : orders_mimo[rng() % 2];
  FamilyMember member{"frf coverage", outputs, PlantKind::kStable, 0};
  const PlantOptions po = family_plant(member, order);
  std::mt19937_64 plant_rng(seed);
  StateSpace truth;
  try {
    truth = random_plant(po, plant_rng);
  } catch (const std::exception& e) {
    run.note = std::string("plant: ") + e.what();
    return run;
  }
  truth.dt = std::pow(10.0, -3.0 + 3.0 * unit(rng));
  // 100–400 log-spaced frequencies from 1e-3 to 0.98 of Nyquist, each
  // entry with complex Gaussian relative error of std 0.3–10 %.
  const int F = 100 + static_cast<int>(rng() % 301);
  const double sigma = std::pow(10.0, -2.5 + 1.5 * unit(rng));
  FrequencyData d;
  d.dt = truth.dt;
  d.f.resize(F);
  const double nyquist = 0.5 / truth.dt;
  for (int k = 0; k < F; ++k) d.f(k) = nyquist * std::pow(10.0, -3.0 + (3.0 + std::log10(0.98)) * k / (F - 1.0));
  for (int k = 0; k < F; ++k) {
    Eigen::MatrixXcd G = truth.frequency_response(d.f(k));
    for (Eigen::Index i = 0; i < G.size(); ++i)
      G.data()[i] *= 1.0 + sigma * std::complex<double>(normal(rng), normal(rng)) / std::sqrt(2.0);
    d.G.push_back(G);
  }
  run.samples = F;
  IdentifyOptions io;
  io.estimate_feedthrough = truth.D.cwiseAbs().maxCoeff() > 0;
  FrequencyOptions fo;
  fo.era.order = truth.order();
  const FrequencyIdentifyResult fr = identify_frequency_frf(d, nullptr, io, fo);
  const IdentifyResult& res = fr.result;
  std::ostringstream desc;
  desc << "frf " << outputs << "x" << outputs << " seed " << seed << " n " << truth.order() << " F " << F << " dt "
       << truth.dt << " noise " << sigma;
  if (res.status != Status::kSuccess || res.uncertainty.status != Status::kSuccess) {
    run.note = desc.str() + ": " + res.message + " / " + res.uncertainty.reason;
    return run;
  }
  run.identified = true;
  run.order_right = res.model.order() == truth.order();
  desc << " order " << res.model.order();
  run.note = desc.str();
  judge_model(truth, res, &run);
  return run;
}

std::pair<double, double> wilson(int k, int n) {
  if (n == 0) return {0.0, 1.0};
  const double z = 1.959963984540054, p = static_cast<double>(k) / n, d = 1 + z * z / n;
  const double c = (p + z * z / (2.0 * n)) / d, h = z * std::sqrt(p * (1 - p) / n + z * z / (4.0 * n * n)) / d;
  return {c - h, c + h};
}

}  // namespace loopid::testing
