#pragma once
/// \file screen.hpp
/// Internal to core/diagnosis: the screen of long records
/// (DiagnosisOptions::screen_samples). On a window of the identification
/// data, each cause gets a cheap test of whether the baseline's residual
/// shows any trace of it:
///  - by its probes (CauseEntry::probes): small changes of the baseline in
///    the cause's directions. For each, the matched-filter statistic S of the
///    whitened baseline residual along the change the probe makes
///    (matched_statistic: N(0, 1) without the effect), two-sided; the
///    cause's p-value is the smallest probe's times its looks, times the
///    number of probes (Bonferroni). A real effect correlates with the probe
///    in its direction even when its size or place differs (a limit that
///    clips 10 % of the samples with the probe that clips 2 %).
///  - or by its own fit on the window, tested as diagnose() tests it
///    (significance, times the alternatives searched), for a cause whose
///    fit is cheap or quits early there.
/// A cause passes at DiagnosisOptions::screen_level; only those are fitted
/// on the whole data.

#include "core/diagnosis/causes.hpp"

namespace loopid::diagnosis {

/// Screens `entry` on `window` (a context whose baseline and residual are
/// analysed, see diagnose.cpp).
DiagnosisResult::Screened screen_cause(const DiagnosisContext& window, const CauseEntry& entry);

}  // namespace loopid::diagnosis
