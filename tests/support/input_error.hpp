#pragma once
/// \file input_error.hpp
/// Test helper: runs `f` and returns the api::InputError it throws (failing
/// the test when it throws nothing, or an error without details).

#include <catch2/catch.hpp>
#include <stdexcept>

#include "api/errors.hpp"

namespace loopid::testing {

template <class F>
api::InputError expect_input_error(F&& f) {
  try {
    f();
  } catch (const api::InputError& e) {
    REQUIRE_FALSE(e.details().empty());
    return e;
  }
  FAIL("expected loopid::api::InputError");
  throw std::logic_error("unreachable");
}

}  // namespace loopid::testing
