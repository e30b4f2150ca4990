// The screen of long records (core/diagnosis/screen.hpp).

#include "core/diagnosis/screen.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

namespace loopid::diagnosis {

double magnitude_quantile(const Eigen::RowVectorXd& s, double share) {
  if (s.size() == 0) return 0.0;
  std::vector<double> a(static_cast<size_t>(s.size()));
  for (Eigen::Index k = 0; k < s.size(); ++k) a[static_cast<size_t>(k)] = std::abs(s(k));
  const double pos = std::clamp(share, 0.0, 1.0) * static_cast<double>(a.size() - 1);
  const auto at = a.begin() + static_cast<std::ptrdiff_t>(std::lround(pos));
  std::nth_element(a.begin(), at, a.end());
  return *at;
}

std::vector<Probe> entry_probes(const ExtendedModel& start, Eigen::VectorXd ExtendedModel::*field,
                                const Eigen::VectorXd& rest, const std::function<double(Eigen::Index)>& value,
                                bool one_sided) {
  std::vector<Probe> out;
  for (Eigen::Index j = 0; j < rest.size(); ++j) {
    Probe p{start};
    p.model.*field = rest;
    (p.model.*field)(j) = value(j);
    p.one_sided = one_sided;
    out.push_back(std::move(p));
  }
  return out;
}

DiagnosisResult::Screened screen_cause(const DiagnosisContext& c, const CauseEntry& entry) {
  DiagnosisResult::Screened s;
  s.cause = entry.cause;
  const Eigen::Index rows = c.q + (c.closed ? c.m : 0);
  double best = 1.0;
  if (entry.probes != nullptr) {
    s.test = "probes";
    const std::vector<Probe> probes = entry.probes(c);
    // A probe's change is small: the baseline's whitening serves.
    const SharedWhitening shared = shared_whitening(c.before, rows, c.N, c.cancel);
    for (const Probe& p : probes) {
      const Evaluation e = evaluate(p.model, c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
      // A probe whose simulation diverges (a delay or a clip that
      // destabilises the loop) tells nothing.
      if (!std::isfinite(e.fit.cost)) continue;
      const MatchedStatistic ms = matched_statistic(e, c.before, rows, c.N, c.cancel, &shared);
      if (ms.valid && std::isfinite(ms.statistic)) {
        const double tail = p.one_sided ? normal_upper_tail(ms.statistic) : 2.0 * normal_upper_tail(std::abs(ms.statistic));
        best = std::min(best, tail * std::max(1.0, p.looks));
      }
      c.check();
    }
    best *= static_cast<double>(std::max<size_t>(1, probes.size()));
  } else if (entry.screen != nullptr) {
    s.test = "residual";
    best = entry.screen(c);
  } else {
    s.test = "fit";
    for (const Candidate& cand : entry.fit(c)) {
      const Evaluation e = evaluate(cand.model, c.ident, c.controller, 0, false, nullptr, c.cancel);
      const Significance sig = significance(e, c.before, rows, c.N, entry.parameters(c.m, c.q), c.cancel);
      best = std::min(best, sig.p_value * std::max(1.0, cand.search_multiplicity));
      c.check();
    }
  }
  s.p_value = std::min(1.0, best);
  s.passed = s.p_value <= c.options.screen_level;
  return s;
}

}  // namespace loopid::diagnosis
