#!/usr/bin/env bash
# The sanitizer runs (docs/hardening.md "Sanitizers"):
#   scripts/sanitize.sh asan   the whole suite under ASan+UBSan (build-asan/; = scripts/test.sh --sanitize)
#   scripts/sanitize.sh tsan   the service tests (real servers over loopback, on SQLite and PostgreSQL, with the C++ store and
#                              server unit tests) under ThreadSanitizer (build-tsan/)
#   scripts/sanitize.sh all    both, one after the other
# Debian's libcpp-httplib and libsqlite3 are prebuilt without instrumentation:
# their own memory accesses are not checked (calls into them, the locks they
# take through libc, and everything of ours around them are).
set -euo pipefail
cd "$(dirname "$0")/.."
mode="${1:-all}"
t0=$SECONDS
stage() { echo "== [$((SECONDS - t0)) s] $*"; }

run_tsan() {
  stage "dependencies"
  bash scripts/install-deps.sh
  bash scripts/install-test-deps.sh
  launcher=()
  if command -v ccache >/dev/null 2>&1; then
    export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$(cd .. && pwd)}"
    launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
  fi
  stage "configure build-tsan"
  cmake -S . -B build-tsan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DLOOPID_WERROR=ON -DLOOPID_TSAN=ON \
    -DLOOPID_BUILD_TESTS=ON -DLOOPID_BUILD_SERVER=ON "${launcher[@]}"
  stage "build the server and its tests"
  cmake --build build-tsan -j "$(nproc)" --target loopid-server loopid loopid_server_unit loopid_store_test loopid_pg_store_test
  # halt_on_error: the first race fails the server process, so its test fails.
  export TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 exitcode=66 suppressions=$PWD/tests/tsan.supp"
  # The instrumented server runs 10-20x slower: the tests' waits scale (tests/service/service_common.py).
  export LOOPID_TEST_SLOWDOWN="${LOOPID_TEST_SLOWDOWN:-20}"
  stage "service tests under ThreadSanitizer"
  (cd build-tsan && ctest --no-tests=error --output-on-failure -L service --timeout 1800)
}

case "$mode" in
  asan) bash scripts/test.sh --sanitize ;;
  tsan) run_tsan ;;
  all) bash scripts/test.sh --sanitize; run_tsan ;;
  *) echo "usage: scripts/sanitize.sh [asan|tsan|all]" >&2; exit 2 ;;
esac
stage "done"
