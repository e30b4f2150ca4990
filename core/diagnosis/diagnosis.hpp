#pragma once
/// \file diagnosis.hpp
/// Package core/diagnosis: what the analytical (or identified) model gets
/// wrong, and why (docs/diagnosis.md). The public header is diagnose.hpp
/// (`diagnose`, `DiagnosisOptions`, `ExtendedModel`, `simulate_extended`);
/// the package's own files:
///
///  - extended_model.cpp  the baseline with the parts a cause adds, and its
///                        simulator (open or closed loop)
///  - evaluation.hpp      initial state by least squares, the cost of a model
///  - family.hpp          Levenberg–Marquardt fit of a cause's parameters
///  - residuals.hpp       periodogram line, correlation time, whitening, the
///                        significance test
///  - causes.hpp          `DiagnosisContext`, the table of causes; one file
///                        per cause in causes/ (docs/adding-a-cause.md)
///  - diagnose.cpp        the baseline, the loop over the table, the ranking
///
/// Depends on core/model and core/okid (validation's simulation choice).

#include "core/diagnosis/diagnose.hpp"
