#!/usr/bin/env bash
# Builds loopid with its tests and runs the whole suite (Catch2 unit tests, CLI
# tests and service tests against a real loopid-server over loopback), then
# the fuzz targets for a bounded time.
#   scripts/test.sh              Release build in build/, warnings as errors
#   scripts/test.sh --sanitize   ASan+UBSan build in build-asan/
# Fails when a test fails, when no test is registered, and when fewer tests ran
# than `ctest -N` lists (a configure that silently dropped a group of tests
# cannot pass). Prints the time of each stage.
set -euo pipefail
cd "$(dirname "$0")/.."
t0=$SECONDS
stage() { echo "== [$((SECONDS - t0)) s] $*"; }

stage "dependencies"
bash scripts/install-deps.sh
bash scripts/install-test-deps.sh
build=build
extra=()
if [ "${1:-}" = "--sanitize" ]; then
  build=build-asan
  extra=(-DLOOPID_SANITIZE=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo)
  export ASAN_OPTIONS=detect_leaks=0:abort_on_error=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
fi
# ccache, when installed, keeps a rebuild of unchanged files short (paths are
# rewritten relative to the folder above the checkout, so clones share it).
launcher=()
if command -v ccache >/dev/null 2>&1; then
  export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$(cd .. && pwd)}"
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
fi
stage "configure $build (tests on)"
# Tests and the server are switched on explicitly: the run command builds the
# same folder without tests, and the CMake cache would otherwise keep that.
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DLOOPID_WERROR=ON \
  -DLOOPID_BUILD_TESTS=ON -DLOOPID_BUILD_SERVER=ON "${launcher[@]}" "${extra[@]}"
stage "build"
cmake --build "$build" -j "$(nproc)"
cd "$build"
listed=$(ctest -N | sed -n 's/^Total Tests: *\([0-9]*\)$/\1/p')
if [ -z "$listed" ] || [ "$listed" -eq 0 ]; then
  echo "test.sh: ctest lists no tests in $build: the suite was not configured" >&2
  exit 1
fi
stage "run $listed tests"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
ctest --no-tests=error --output-on-failure -j "$(nproc)" --timeout 900 2>&1 | tee "$log"
ran=$(sed -n 's/.*tests passed, [0-9]* tests\{0,1\} failed out of \([0-9]*\)$/\1/p' "$log" | tail -1)
if [ "${ran:-0}" -ne "$listed" ]; then
  echo "test.sh: ${ran:-0} tests ran, ctest -N lists $listed" >&2
  exit 1
fi
# Bounded fuzzing (docs/hardening.md "Fuzzing"): every target for
# FUZZ_SECONDS (default 20) from its corpus, in the folder the ctest
# fuzz.regressions built; LOOPID_SKIP_FUZZ=1 skips it. Not with --sanitize.
if [ "$build" = build ] && [ "${LOOPID_SKIP_FUZZ:-0}" != 1 ]; then
  cd ..
  stage "fuzz: ${FUZZ_SECONDS:-20} s per target"
  FUZZ_SECONDS="${FUZZ_SECONDS:-20}" FUZZ_BUILD_DIR="$build/fuzz-build" FUZZ_CORE_LIBRARY="$build/libloopid_core.a" \
    bash scripts/fuzz.sh
fi
stage "done: $ran tests passed"
