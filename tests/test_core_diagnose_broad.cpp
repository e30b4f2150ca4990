// Diagnosis on the broad hidden-effect family (tests/support/hidden_effects.hpp,
// broad_hidden_case): every cause of the vocabulary on plants, controllers,
// sample times, record lengths, noise levels, validation records and effect
// sizes drawn from the seed. A case counts as right when the top finding
// names the hidden cause with its parameters within the cause's tolerance
// (tests/support/diagnosis_runs.cpp), confirmed with a gain on the held-out
// data or unconfirmed. Rates are judged on the findable cases (the truth
// model itself is significant on the data) and printed for all.
//
// Default: a bounded sample ("[broad]"). Long mode ("[broad-long]", hidden):
// LOOPID_BROAD_SEEDS=a-b (default 1-30) per cause and plant kind,
// LOOPID_CLEAN_SEEDS=N clean records per kind and seed (default 2: 300 over
// 30 seeds),
// LOOPID_EXPLORE_CAUSE=name,... a subset, LOOPID_SHARD=i/n every n-th case
// from the i-th (to run n processes); prints a line per case, the confusion
// matrix, the rates per cause and per plant kind, and the worst cases.

#include <catch2/catch.hpp>
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <iomanip>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "support/diagnosis_runs.hpp"
#include "support/hidden_effects.hpp"

using namespace loopid;
using namespace loopid::testing;

namespace {

const std::vector<HiddenPlant>& kKinds = all_kinds();


struct Tally {
  int cases = 0, findable = 0, right = 0, right_findable = 0, unconfirmed = 0;
};

// Interval checks of a run's findings: every numeric parameter of every
// finding but `none` has an interval per entry that contains the estimate
// (`complete`), and for the top finding when it names the hidden cause, the
// entries whose true value is inside (`covered` of `judged`).
struct IntervalCount {
  int findings = 0, complete = 0, judged = 0, covered = 0;
  int unbounded = 0;  ///< judged entries whose interval is infinite on a side
  /// Of them, on plants other than the rank-1 B one (whose per-input offsets
  /// and levels the data cannot separate: singular information, (−inf, inf)
  /// by design).
  int unbounded_regular = 0;
  std::string unbounded_list;  ///< cause.key (plant kind) of each
  std::string incomplete;
  std::map<std::string, std::pair<int, int>> per_parameter;  ///< cause.key -> (covered, judged)
  std::map<std::string, std::pair<int, int>> per_kind;       ///< plant kind -> (covered, judged)
  std::string outside;  ///< the top finding's entries whose truth is outside, one line each
  /// cause.key and cause.key/simulation -> each bounded entry's z, the
  /// truth's distance from the estimate in half-widths on its side (calibration()).
  std::map<std::string, std::vector<double>> z;
};

// The spread of an interval's errors against its claim: 1.96·median(z)/0.674
// (z = |truth − estimate| / half-width; a calibrated 95 % interval of a
// normal estimate has median |error| 0.674 σ, half-width 1.96 σ), about 1
// when the widths are right, above when they are too narrow. Robust to the
// few far misses a bias gives, unlike the coverage count's tail.
std::string calibration(const std::map<std::string, std::vector<double>>& z) {
  std::ostringstream o;
  for (const auto& [name, v] : z) {
    std::vector<double> s = v;
    std::nth_element(s.begin(), s.begin() + static_cast<std::ptrdiff_t>(s.size() / 2), s.end());
    o << " " << name << " " << std::setprecision(3) << 1.959963984540054 * s[s.size() / 2] / 0.6744897501960817
      << " (" << s.size() << ")";
  }
  return o.str();
}

void count_intervals(const DiagnosisRun& r, const DiagnosisVerdict& v, IntervalCount* ic) {
  for (const Finding& f : r.dx.findings) {
    if (f.cause == Cause::kNone) continue;
    ++ic->findings;
    bool ok = true;
    for (const auto& [key, values] : f.parameters) {
      const auto it = f.parameter_intervals.find(key);
      if (it == f.parameter_intervals.end() || it->second.low.size() != values.size()) {
        ok = false;
        ic->incomplete += std::string(to_string(f.cause)) + "." + key + " ";
        continue;
      }
      for (size_t i = 0; i < values.size(); ++i)
        if (std::isfinite(values[i]) && !(it->second.low[i] <= values[i] + 1e-9 * (1 + std::abs(values[i])) &&
                                          values[i] <= it->second.high[i] + 1e-9 * (1 + std::abs(values[i])))) {
          ok = false;
          ic->incomplete += std::string(to_string(f.cause)) + "." + key + "(outside) ";
        }
    }
    ic->complete += ok;
  }
  if (!v.cause || r.dx.findings.empty() || r.hc.causes.size() != 1) return;
  const Finding& top = r.dx.findings.front();
  for (const auto& [key, truth] : r.hc.parameters) {
    const auto it = top.parameter_intervals.find(key);
    if (it == top.parameter_intervals.end() || it->second.low.size() != truth.size()) continue;
    const auto est = top.parameters.find(key);
    for (size_t i = 0; i < truth.size(); ++i) {
      const bool in = it->second.low[i] <= truth[i] && truth[i] <= it->second.high[i];
      if (!std::isfinite(it->second.low[i]) || !std::isfinite(it->second.high[i])) {
        ++ic->unbounded;
        ic->unbounded_regular += r.hc.kind != HiddenPlant::kMimoDeficient;
        ic->unbounded_list += std::string(to_string(top.cause)) + "." + key + " (" + to_string(r.hc.kind) + ") ";
      }
      ++ic->judged;
      ic->covered += in;
      const std::string name = std::string(to_string(top.cause)) + "." + key;
      for (auto* pp : {&ic->per_parameter[name],
                       &ic->per_kind[to_string(r.hc.kind)]}) {
        pp->first += in;
        ++pp->second;
      }
      // z: the truth's distance from the estimate in half-widths on its side
      // (beyond 1 is outside; how far tells a narrow interval from a biased estimate).
      const double e = est != top.parameters.end() && i < est->second.size() ? est->second[i] : NAN;
      const double side = truth[i] > e ? it->second.high[i] - e : e - it->second.low[i];
      const double z = std::abs(truth[i] - e) / side;
      if (std::isfinite(side) && side > 0 && std::isfinite(e))
        for (const std::string& k : {name, name + "/" + to_string(r.dx.simulation)}) ic->z[k].push_back(z);
      if (!in) {
        std::ostringstream o;
        o << std::setprecision(9) << "  " << name << "[" << i << "] "
          << r.hc.description.substr(0, r.hc.description.find("): ") + 1) << " (" << to_string(r.dx.simulation)
          << " simulation): truth " << truth[i] << " est " << e << " interval ["
          << it->second.low[i] << ", " << it->second.high[i] << "] z " << std::setprecision(3) << z << "\n";
        ic->outside += o.str();
      }
    }
  }
}

struct Board {
  IntervalCount intervals;
  std::map<std::string, std::map<std::string, int>> confusion;  // true cause -> top cause -> count
  std::map<std::string, Tally> per_cause, per_kind;
  Tally all, clean;
  std::string misses;
  int skipped = 0;  ///< cases the generator could not draw (no well-behaved loop)

  void add(const DiagnosisRun& r, const DiagnosisVerdict& v) {
    const std::string truth = to_string(r.hc.cause);
    const bool right = v.cause && v.parameter && v.gain;
    confusion[truth][v.top.empty() ? "?" : v.top] += 1;
    for (Tally* t : {&per_cause[truth], &per_kind[to_string(r.hc.kind)], r.hc.cause == Cause::kNone ? &clean : &all}) {
      ++t->cases;
      t->findable += r.findable;
      t->right += right;
      t->right_findable += right && r.findable;
      t->unconfirmed += !r.dx.findings.empty() && r.dx.findings.front().status == FindingStatus::kUnconfirmed &&
                        r.dx.findings.front().cause != Cause::kNone;
    }
    if (!right && (r.findable || r.hc.cause == Cause::kNone)) misses += summary(r);
    count_intervals(r, v, &intervals);
  }

  std::string table() const {
    std::ostringstream o;
    auto pct = [](int k, int n) {
      std::ostringstream s;
      s << k << "/" << n << " (" << std::fixed << std::setprecision(1) << (n ? 100.0 * k / n : 0.0) << " %)";
      return s.str();
    };
    o << "confusion (rows: hidden cause, columns: top finding):\n";
    std::vector<std::string> cols;
    for (Cause c : all_causes()) cols.push_back(to_string(c));
    for (const auto& [truth, row] : confusion) {
      o << "  " << std::setw(20) << truth << ":";
      for (const auto& [top, count] : row) o << " " << top << "=" << count;
      o << "\n";
    }
    o << "per cause (right where findable | right of all | findable | top unconfirmed):\n";
    for (const auto& [name, t] : per_cause)
      o << "  " << std::setw(20) << name << ": " << pct(t.right_findable, t.findable) << " | " << pct(t.right, t.cases)
        << " | " << t.findable << " | " << t.unconfirmed << "\n";
    o << "per plant kind:\n";
    for (const auto& [name, t] : per_kind)
      o << "  " << std::setw(20) << name << ": " << pct(t.right_findable, t.findable) << " | " << pct(t.right, t.cases)
        << "\n";
    o << "effects: " << pct(all.right_findable, all.findable) << " right where findable, " << pct(all.right, all.cases)
      << " of all\nclean records: " << pct(clean.cases - clean.right, clean.cases) << " false alarms\n"
      << "intervals: " << pct(intervals.complete, intervals.findings) << " findings with an interval for every "
      << "parameter containing the estimate; true value inside the top finding's 95 % interval: "
      << pct(intervals.covered, intervals.judged) << ", unbounded " << pct(intervals.unbounded, intervals.judged)
      << (intervals.unbounded_list.empty() ? "" : " (" + intervals.unbounded_list + ")")
      << (intervals.incomplete.empty() ? "" : "; incomplete: " + intervals.incomplete)
      << "\n";
    o << "interval coverage per parameter of the top finding:";
    for (const auto& [name, cj] : intervals.per_parameter) o << " " << name << " " << pct(cj.first, cj.second);
    o << "\ninterval calibration per parameter (1.96 median z / 0.674, about 1 when calibrated; entries):"
      << calibration(intervals.z);
    o << "\ninterval coverage per plant kind:";
    for (const auto& [name, cj] : intervals.per_kind) o << " " << name << " " << pct(cj.first, cj.second);
    o << "\n";
    if (skipped > 0) o << "skipped: " << skipped << " cases the generator could not draw\n";
    return o.str();
  }
};

// Every n-th case from the i-th under LOOPID_SHARD=i/n.
bool in_shard(int index) {
  const char* env = std::getenv("LOOPID_SHARD");
  if (env == nullptr) return true;
  int i = 0, n = 1;
  if (std::sscanf(env, "%d/%d", &i, &n) != 2 || n < 1) return true;
  return index % n == i;
}

// Seed by seed (so that a run stopped early covers every cause and kind
// evenly): every cause on every plant kind, then `clean_per_seed` clean
// records per kind (seeds 1000 + clean_per_seed·s + j). With `print_lines`,
// a line per case and the table after each seed.
void run_board(const std::vector<std::uint64_t>& seeds, int clean_per_seed, Board* board, bool print_lines) {
  int index = 0;
  for (size_t si = 0; si < seeds.size(); ++si) {
    const std::uint64_t seed = seeds[si];
    for (Cause cause : all_causes()) {
      if (cause == Cause::kNone || !cause_selected(cause)) continue;
      for (HiddenPlant kind : kKinds) {
        if (!in_shard(index++)) continue;
        HiddenCase hc;
        try {
          hc = broad_hidden_case({cause}, kind, seed);
        } catch (const std::exception& e) {
          // The generator found no well-behaved draw (the loop with the
          // effect diverges): no case, said so.
          std::cout << "skip " << to_string(cause) << " | " << to_string(kind) << " | seed " << seed
                    << " | no case: " << e.what() << "\n" << std::flush;
          ++board->skipped;
          continue;
        }
        const DiagnosisRun r = run_diagnosis_case(std::move(hc));
        const DiagnosisVerdict v = judge(r);
        board->add(r, v);
        if (print_lines)
          std::cout << "case " << to_string(cause) << " | " << to_string(kind) << " | seed " << seed << " | top "
                    << v.top << " " << flags(v) << (r.findable ? "" : " (not findable)") << " | strength "
                    << r.hc.strength << " | " << r.ms << " ms\n"
                    << std::flush;
      }
    }
    if (cause_selected(Cause::kNone))
      for (HiddenPlant kind : kKinds)
        for (int j = 0; j < clean_per_seed; ++j) {
          if (!in_shard(index++)) continue;
          // By the seed's value, so that a run of a later range of seeds continues the same clean records.
          const std::uint64_t clean_seed =
              1000u + static_cast<std::uint64_t>(clean_per_seed) * (seed - 1) + static_cast<std::uint64_t>(j);
          const DiagnosisRun r = run_diagnosis_case(broad_hidden_case({}, kind, clean_seed));
          const DiagnosisVerdict v = judge(r);
          board->add(r, v);
          if (print_lines)
            std::cout << "clean | " << to_string(kind) << " | seed " << clean_seed << " | top " << v.top << "\n" << std::flush;
        }
    if (print_lines) std::cout << "after seed " << seed << ":\n" << board->table() << std::flush;
  }
}

}  // namespace

// A bounded sample: seed 1 of every cause and plant kind (55 cases) and two
// clean records per kind. Over such a sample, 90 % of the findable cases
// right (one or two misses in 30–55 allowed for noise, while the long mode
// holds the 95 % goal) and no false alarm on the 10 clean records.
TEST_CASE("diagnosis on the broad hidden-effect family: a bounded sample", "[diagnose][broad]") {
  Board board;
  run_board({1u}, 2, &board, false);
  std::cout << board.table() << std::flush;
  INFO(board.table() << "\nmissed:\n" << board.misses);
  CHECK(board.all.cases >= 50);
  CHECK(board.all.right_findable >= 0.9 * board.all.findable);
  CHECK(board.clean.right == board.clean.cases);
  // Every finding carries an interval for each parameter, around its estimate,
  // bounded wherever the plant lets the data pin it down (an interval that
  // is infinite because its covariance failed numerically would count as
  // covering: the sandwich's time-domain recursion overflowed on
  // closed-loop simulations until 2026-12-24).
  CHECK(board.intervals.complete == board.intervals.findings);
  CHECK(board.intervals.unbounded_regular == 0);
  // A smoke test of the intervals' coverage (the long mode's table is in
  // docs/uncertainty.md, 94 % pooled): at least 85 % of the judged entries
  // hold the truth, as the issue asks of the bounded sample. About 100
  // entries (97/103 = 94 % at c1ad779): at a true 95 % a binomial standard
  // error of 2.2 points, so 85 % is 4.5 of them below, and above the 86 %
  // the intervals had with per-channel filters.
  INFO("top-finding intervals: " << board.intervals.covered << "/" << board.intervals.judged << "\n"
                                 << board.intervals.outside);
  CHECK(board.intervals.judged >= 30);
  CHECK(board.intervals.covered >= 0.85 * board.intervals.judged);
}

// The screen of long records (DiagnosisOptions::screen_samples) keeps the
// answers: on broad-family cases whose identification part is longer than
// the screening window, the diagnosis with and without the screen is judged
// alike. The screen may only drop causes the window shows no trace of, so a
// case the unscreened diagnosis gets right and the screened one wrong is a
// fault of the screen (none allowed); the top finding's cause and status
// agree in at least 90 % of the cases (a cause the screen drops can reorder
// findings the unscreened diagnosis ranked by a hair).
struct ScreenBoard {
  int compared = 0, same_top = 0, lost = 0, gained = 0;
  double ms_screened = 0, ms_full = 0;
  std::ostringstream lines;
  void compare(const HiddenCase& hc) {
    if (hc.ident.samples() <= DiagnosisOptions().screen_samples) return;
    const DiagnosisRun screened = run_diagnosis_case(hc);
    const DiagnosisRun full = run_diagnosis_case(hc, 0);
    const DiagnosisVerdict vs = judge(screened), vf = judge(full);
    ++compared;
    same_top += screened.dx.findings.front().cause == full.dx.findings.front().cause &&
                screened.dx.findings.front().status == full.dx.findings.front().status;
    const bool right_s = vs.cause && vs.parameter, right_f = vf.cause && vf.parameter;
    lost += right_f && !right_s;
    gained += right_s && !right_f;
    ms_screened += screened.ms;
    ms_full += full.ms;
    std::ostringstream line;
    line << hc.description << ": screened " << vs.top << " " << flags(vs) << " (" << screened.ms << " ms), full "
         << vf.top << " " << flags(vf) << " (" << full.ms << " ms)\n";
    lines << line.str();
    if (print) std::cout << line.str() << std::flush;
  }
  bool print = false;
  std::string text() const {
    std::ostringstream os;
    os << "screen: " << compared << " cases compared, top finding alike in " << same_top
       << ", right only without the screen " << lost << ", only with it " << gained << "; time "
       << ms_screened / 1000 << " s screened, " << ms_full / 1000 << " s without\n";
    return os.str();
  }
  void check() const {
    INFO(lines.str());
    CHECK(lost == 0);
    CHECK(same_top >= 0.9 * compared);
  }
};

// Default: seed 2, each cause on one plant kind (in turn), one clean record per kind.
TEST_CASE("diagnosis screen of long records keeps the answers", "[diagnose][broad][screen]") {
  ScreenBoard b;
  int index = 0;
  for (Cause cause : all_causes())
    if (cause != Cause::kNone) b.compare(broad_hidden_case({cause}, kKinds[static_cast<size_t>(index++) % kKinds.size()], 2));
  for (HiddenPlant kind : kKinds) b.compare(broad_hidden_case({}, kind, 2000));
  std::cout << b.text() << std::flush;
  CHECK(b.compared >= 8);
  b.check();
}

// Long mode: every cause on every plant kind for the seeds of
// LOOPID_SCREEN_SEEDS (default 2-4), and as many clean records per kind.
TEST_CASE("diagnosis screen of long records keeps the answers: long mode", "[.][screen-long]") {
  const char* env = std::getenv("LOOPID_SCREEN_SEEDS");
  ScreenBoard b;
  b.print = true;
  for (std::uint64_t seed : parse_seeds(env != nullptr ? env : "2-4")) {
    for (Cause cause : all_causes())
      if (cause != Cause::kNone && cause_selected(cause))
        for (HiddenPlant kind : kKinds) b.compare(broad_hidden_case({cause}, kind, seed));
    if (cause_selected(Cause::kNone))
      for (HiddenPlant kind : kKinds) b.compare(broad_hidden_case({}, kind, 2000 + seed));
    std::cout << "after seed " << seed << ": " << b.text() << std::flush;
  }
  b.check();
}

TEST_CASE("diagnosis on the broad hidden-effect family: long mode", "[.][broad-long]") {
  const char* env = std::getenv("LOOPID_BROAD_SEEDS");
  const char* clean = std::getenv("LOOPID_CLEAN_SEEDS");
  Board board;
  run_board(parse_seeds(env != nullptr ? env : "1-30"), clean != nullptr ? std::atoi(clean) : 2, &board, true);
  std::cout << board.table() << "\nmissed where findable:\n" << board.misses << "true values outside the top finding's interval:\n"
            << board.intervals.outside << std::flush;
  INFO(board.table());
  if (std::getenv("LOOPID_SHARD") == nullptr) {
    CHECK(board.all.right_findable >= 0.95 * board.all.findable);
    CHECK(board.clean.cases - board.clean.right <= 0.02 * board.clean.cases);
  }
}

// Two effects at once (rigs have more than one thing wrong): both named among
// the findings, the top one first, the extended model carrying both.
namespace {

const std::vector<std::vector<Cause>> kPairs = {
    {Cause::kInputDelay, Cause::kOutputOffset},
    {Cause::kFriction, Cause::kInputSaturation},
    {Cause::kMissingMode, Cause::kPeriodicDisturbance},
    {Cause::kGainError, Cause::kInputDelay},
};

struct PairCount {
  int cases = 0, findable = 0, both = 0, one = 0;
  std::string misses;
};

PairCount run_pairs(const std::vector<HiddenPlant>& kinds, const std::vector<std::uint64_t>& seeds, bool print) {
  PairCount pc;
  int index = 0;
  for (const std::vector<Cause>& pair : kPairs)
    for (HiddenPlant kind : kinds)
      for (std::uint64_t seed : seeds) {
        if (!in_shard(index++)) continue;
        const DiagnosisRun r = run_diagnosis_case(broad_hidden_case(pair, kind, seed));
        const DiagnosisVerdict v = judge(r);
        ++pc.cases;
        pc.findable += r.findable;
        pc.both += r.findable && v.both;
        pc.one += r.findable && v.cause;
        if (r.findable && !v.both) pc.misses += summary(r);
        if (print)
          std::cout << "pair " << to_string(pair[0]) << "+" << to_string(pair[1]) << " | " << to_string(kind)
                    << " | seed " << seed << " | " << (v.both ? "both" : v.cause ? "one" : "neither") << " | top "
                    << v.top << "\n"
                    << std::flush;
      }
  return pc;
}

}  // namespace

// Bounded: every pair on a stable SISO and a 2×2 plant, seed 1 (8 cases).
TEST_CASE("diagnosis names two hidden effects at once: a bounded sample", "[diagnose][broad][pairs]") {
  const PairCount pc = run_pairs({HiddenPlant::kSisoStable, HiddenPlant::kMimo}, {1u}, false);
  std::cout << "two effects: both named in " << pc.both << "/" << pc.findable << " findable cases, one in " << pc.one
            << "\n";
  INFO(pc.misses);
  CHECK(pc.cases == 8);
  // The goal is 80 % (long mode); on 8 cases, at most two misses.
  CHECK(pc.both >= pc.findable - 2);
}

TEST_CASE("diagnosis names two hidden effects at once: long mode", "[.][pairs-long]") {
  const char* env = std::getenv("LOOPID_BROAD_SEEDS");
  const PairCount pc = run_pairs(kKinds, parse_seeds(env != nullptr ? env : "1-10"), true);
  std::cout << "two effects: both named in " << pc.both << "/" << pc.findable << " findable cases ("
            << (pc.findable ? 100.0 * pc.both / pc.findable : 0.0) << " %), one of them on top in " << pc.one
            << "\n\nmissed:\n"
            << pc.misses << std::flush;
  if (std::getenv("LOOPID_SHARD") == nullptr) CHECK(pc.both >= 0.8 * pc.findable);
}

// Strong plant changes on the 2×2 plants (stable, and B of rank 1), seeds
// 1–12 with strength ≥ 0.4 (12 of them named): where the top finding names
// the change, its ratios' 95 % intervals contain the truth in at least 85 %
// of the entries (on closed-loop data simulated on the measured
// u the plain ratio is biased toward 1 by the feedback, 8 % low on the
// strongest, outside its interval: the whitened refit must be kept there).
TEST_CASE("diagnosis of strong plant changes: the ratio's interval contains the truth", "[diagnose][broad]") {
  int cases = 0, judged = 0, covered = 0;
  double worst = 0;
  for (HiddenPlant kind : {HiddenPlant::kMimo, HiddenPlant::kMimoDeficient})
    for (std::uint64_t seed = 1; seed <= 12; ++seed) {
      HiddenCase hc;
      try {
        hc = broad_hidden_case({Cause::kTimeVariation}, kind, seed);
      } catch (const std::exception&) {
        continue;  // no well-behaved loop drawn
      }
      if (hc.strength < 0.4) continue;
      const DiagnosisRun r = run_diagnosis_case(hc);
      // Detection has its own rates (above); the intervals are judged where
      // the change is named.
      if (r.dx.findings.empty() || r.dx.findings.front().cause != Cause::kTimeVariation) continue;
      ++cases;
      const Finding& top = r.dx.findings.front();
      const std::vector<double>& truth = r.hc.parameters.at("ratio");
      const std::vector<double>& est = top.parameters.at("ratio");
      const ParameterInterval& in = top.parameter_intervals.at("ratio");
      for (size_t i = 0; i < truth.size(); ++i) {
        ++judged;
        // Bounded: the ratios are identifiable on both plants (a rank-1 B
        // scaled per input is still known per input).
        covered += std::isfinite(in.low[i]) && std::isfinite(in.high[i]) && in.low[i] <= truth[i] && truth[i] <= in.high[i];
        worst = std::max(worst, std::abs(est[i] / truth[i] - 1));
      }
    }
  std::cout << "strong plant changes: " << cases << " cases, ratio inside its interval " << covered << "/" << judged
            << ", worst relative error " << worst << "\n";
  CHECK(cases >= 6);
  CHECK(covered >= 0.85 * judged);
  // Within 5 % of the truth (2.5 % at worst measured; the biased plain
  // estimate was 8.7 % off).
  CHECK(worst <= 0.05);
}

// A direction the data do not determine leaves the others' intervals
// bounded: on the 3×2 plant of seed 6 one output's clip limit is estimated
// where no sample reaches it (a zero column of the information), and the
// other two limits must still get bounded intervals holding the truth (the
// whole covariance was (−inf, inf) when the information was singular
// anywhere).
TEST_CASE("diagnosis: an undetermined limit leaves the other limits' intervals bounded", "[diagnose][broad]") {
  const DiagnosisRun r = run_diagnosis_case(broad_hidden_case({Cause::kOutputSaturation}, HiddenPlant::kMimo3x2, 6));
  INFO(summary(r));
  REQUIRE_FALSE(r.dx.findings.empty());
  const Finding& top = r.dx.findings.front();
  REQUIRE(top.cause == Cause::kOutputSaturation);
  const std::vector<double>& truth = r.hc.parameters.at("limit");
  const ParameterInterval& in = top.parameter_intervals.at("limit");
  REQUIRE(in.low.size() == truth.size());
  int bounded_covering = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    const bool bounded = std::isfinite(in.low[i]) && std::isfinite(in.high[i]);
    INFO("limit " << i << ": truth " << truth[i] << ", interval [" << in.low[i] << ", " << in.high[i] << "]");
    bounded_covering += bounded && in.low[i] <= truth[i] && truth[i] <= in.high[i];
  }
  CHECK(bounded_covering >= 2);
}
