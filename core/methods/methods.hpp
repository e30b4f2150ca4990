#pragma once
/// \file methods.hpp
/// Package core/methods: the identification methods besides the OKID/OCID
/// chain (docs/methods.md), each run in the skeleton of core/okid/pipeline.hpp.
///
///  - recursive.hpp  matchable-observable model with Kalman-filter parameter
///                   tracking (`recursive_estimate`, `identify_recursive`,
///                   `detect_parameter_change`); sources in recursive/
///  - frequency.hpp  frequency-response data, the Welch FRF estimate,
///                   LMFD/RMFD fits → Markov → ERA (`estimate_frf`,
///                   `identify_frequency`, `identify_frequency_frf`,
///                   `identify_frequency_data`); sources in frequency/
///
/// Depends on core/model and core/okid (the defaults of the recursive method
/// come from an OKID/OCID run, and ERA realises both).

#include "core/methods/frequency.hpp"
#include "core/methods/recursive.hpp"
