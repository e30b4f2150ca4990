#pragma once
/// \file okid.hpp
/// Package core/okid: the OKID/OCID chain (docs/math.md, docs/identification.md).
/// Start at identify.hpp, the pipeline that runs the stages in order:
///
///  - arx.hpp       observer (OKID) / observer-controller (OCID) ARX least
///                  squares, the observer order p by an information criterion
///  - markov.hpp    system, Kalman, controller Markov parameters from the ARX
///  - era.hpp       Hankel singular values, the order, the balanced realisation
///  - pem.hpp       prediction-error refinement of (A, B, C, D, K, x̂0)
///  - validate.hpp  fits, residual tests, the open/closed-loop simulation choice
///  - pipeline.hpp  the skeleton every identification pipeline runs in
///                  (option check, stage clock, prior checks, validation tail)
///  - identify.hpp  `identify`: ARX → Markov → ERA → refit/refinement → F →
///                  validation
///
/// Depends on core/model only.

#include "core/okid/arx.hpp"
#include "core/okid/era.hpp"
#include "core/okid/identify.hpp"
#include "core/okid/markov.hpp"
#include "core/okid/pem.hpp"
#include "core/okid/pipeline.hpp"
#include "core/okid/validate.hpp"
