#pragma once
/// \file model.hpp
/// Package core/model: what every method works on. Start here.
///
///  - dataset.hpp      `Dataset` (u, y, r, u_f, dt; channel-major signals),
///                     channel means, segments, the operating point `DetrendInfo`
///  - state_space.hpp  `StateSpace` (A, B, C, D, K, F), Markov parameters,
///                     modes, the steady-state Kalman gain
///  - controller.hpp   `Controller`: the feedback law that ran (state-space or
///                     observer state feedback), as one LTI form
///  - simulate.hpp     free run, one-step predictor, closed loop, step responses,
///                     initial states by least squares
///  - status.hpp       `Status`, `CancelToken`, `LOOPID_THROW_UNLESS`
///  - checks.hpp       `OptionCheck` and `check_options`: how every options
///                     struct's `is_valid` is written
///
/// Depends on Eigen and the standard library only; no other package of core/
/// is included from here (docs/architecture.md).

#include "core/model/checks.hpp"
#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/simulate.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"
