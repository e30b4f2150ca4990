#!/usr/bin/env bash
# Builds the libFuzzer targets of fuzz/ with clang-15 (LOOPID_FUZZ=ON) and
# runs them (docs/hardening.md "Fuzzing"):
#   scripts/fuzz.sh                  replay, then fuzz each target FUZZ_SECONDS s (default 30)
#   scripts/fuzz.sh --long           the same with 600 s per target
#   scripts/fuzz.sh --replay-only    build and replay only (the ctest fuzz.regressions)
#   scripts/fuzz.sh ... fuzz_csv     only the targets named
# The replay runs every file of fuzz/regressions/<target>/ and the seeds of
# fuzz/corpus/<target>/ through the target once; inputs listed in
# fuzz/regressions/KNOWN (bugs whose fix is made elsewhere) are reported
# without failing. Fuzzing starts from the
# seeds and writes new corpus entries to a temporary folder, never into the
# repository. Fails when a replayed input fails, or when a target crashes,
# leaks, times out (-timeout=10) or exceeds -rss_limit_mb=2048; the inputs
# that did are copied to fuzz/regressions/<target>/ (commit them).
# Environment: FUZZ_SECONDS (per target), FUZZ_BUILD_DIR (default build-fuzz),
# FUZZ_CXX (default clang++-15), FUZZ_CORE_LIBRARY (a prebuilt core library). Prints each stage's time, and per target
# the executions run and the coverage reached.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
t0=$SECONDS
stage() { echo "== [$((SECONDS - t0)) s] $*"; }

seconds=${FUZZ_SECONDS:-30}
replay_only=0
targets=()
for arg in "$@"; do
  case "$arg" in
    --long) seconds=600 ;;
    --replay-only) replay_only=1 ;;
    fuzz_*) targets+=("$arg") ;;
    *) echo "fuzz.sh: unknown argument '$arg' (--long, --replay-only, target names)" >&2; exit 2 ;;
  esac
done
[ "${#targets[@]}" -gt 0 ] || targets=(fuzz_csv fuzz_job_spec fuzz_model_json fuzz_http fuzz_multipart)

# Longest input per target: a few rows of CSV or a small spec, HTTP headers
# and a body; longer inputs only slow the search down.
max_len() {
  case "$1" in
    fuzz_model_json) echo 4096 ;;
    *) echo 8192 ;;
  esac
}
# cpp-httplib is not instrumented, so libFuzzer cannot learn its tokens
# from comparisons: the HTTP targets get a dictionary.
dictionary() {
  case "$1" in
    fuzz_http | fuzz_multipart) echo "-dict=$root/fuzz/http.dict" ;;
  esac
}

cxx=${FUZZ_CXX:-clang++-15}
if ! command -v "$cxx" >/dev/null 2>&1; then
  echo "fuzz.sh: $cxx not found (scripts/install-test-deps.sh installs clang-15 and libfuzzer-15-dev)" >&2
  exit 1
fi
build=${FUZZ_BUILD_DIR:-build-fuzz}
launcher=()
if command -v ccache >/dev/null 2>&1; then
  export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$(cd .. && pwd)}"
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
fi

stage "configure $build ($cxx, LOOPID_FUZZ=ON)"
# Debug: assertions stay on; LOOPID_FUZZ adds -O1 and the sanitizers.
# FUZZ_CORE_LIBRARY: a prebuilt libloopid_core.a to link instead of
# compiling core with clang (scripts/test.sh passes its Release build's).
# Always passed: an empty value clears what an earlier configure of the same
# folder left in its cache.
core=(-DLOOPID_CORE_LIBRARY=)
[ -n "${FUZZ_CORE_LIBRARY:-}" ] && core=(-DLOOPID_CORE_LIBRARY="$(realpath "$FUZZ_CORE_LIBRARY")")
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_COMPILER="$cxx" -DLOOPID_FUZZ=ON \
  -DLOOPID_BUILD_TESTS=OFF -DLOOPID_BUILD_SERVER=ON -DLOOPID_WERROR=ON "${core[@]}" "${launcher[@]}" >/dev/null
stage "build ${targets[*]}"
cmake --build "$build" -j "$(nproc)" --target "${targets[@]}"

work=$(mktemp -d "${TMPDIR:-/tmp}/loopid-fuzz.XXXXXX")
trap 'rm -rf "$work"' EXIT
# The HTTP targets keep their SQLite store under TMPDIR: inside $work, it
# goes with it even when a target dies.
export TMPDIR="$work"
export ASAN_OPTIONS="${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:symbolize=1}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}"
failed=()

# Copies what libFuzzer wrote for a failure into fuzz/regressions/<target>/.
keep_artifacts() {
  local target=$1 dir=$2 kept=0 f
  mkdir -p "fuzz/regressions/$target"
  for f in "$dir"/crash-* "$dir"/leak-* "$dir"/timeout-* "$dir"/oom-*; do
    [ -e "$f" ] || continue
    cp "$f" "fuzz/regressions/$target/"
    echo "   kept fuzz/regressions/$target/$(basename "$f")"
    kept=$((kept + 1))
  done
  [ "$kept" -gt 0 ] || echo "   (no input written: see the log above)"
}

# fuzz/regressions/KNOWN lists inputs that still fail, each with the fix it
# waits for (a file changed elsewhere): reported, but not a failure here.
known_reason() { sed -n "s|^$1[[:space:]]\{1,\}||p" fuzz/regressions/KNOWN 2>/dev/null | head -1; }

for target in "${targets[@]}"; do
  inputs=()
  known=()
  for dir in "fuzz/regressions/$target" "fuzz/corpus/$target"; do
    [ -d "$dir" ] || continue
    while IFS= read -r f; do
      if [ -n "$(known_reason "${f#fuzz/regressions/}")" ]; then known+=("$f"); else inputs+=("$f"); fi
    done < <(find "$dir" -type f ! -name '.*' | sort)
  done
  stage "replay $target: ${#inputs[@]} inputs, ${#known[@]} known failures"
  log="$work/$target.replay.log"
  if [ "${#inputs[@]}" -gt 0 ] && ! "$build/fuzz/$target" -rss_limit_mb=2048 -timeout=10 "${inputs[@]}" >"$log" 2>&1; then
    tail -n 60 "$log"
    echo "fuzz.sh: $target fails on a replayed input (the last 'Running:' line of the log above)" >&2
    failed+=("$target (replay)")
  fi
  for f in "${known[@]}"; do
    if "$build/fuzz/$target" -rss_limit_mb=2048 -timeout=10 "$f" >"$log" 2>&1; then
      echo "   NOW PASSES: $f (remove its line from fuzz/regressions/KNOWN)"
    else
      echo "   known failure: $f: $(known_reason "${f#fuzz/regressions/}")"
    fi
  done
done

if [ "$replay_only" -eq 0 ]; then
  for target in "${targets[@]}"; do
    stage "fuzz $target for $seconds s"
    out="$work/$target"
    mkdir -p "$out/corpus" "$out/artifacts"
    log="$out/fuzz.log"
    status=0
    # shellcheck disable=SC2046  # the dictionary option is one word or none
    "$build/fuzz/$target" -max_total_time="$seconds" -max_len="$(max_len "$target")" -rss_limit_mb=2048 \
      -timeout=10 -print_final_stats=1 -artifact_prefix="$out/artifacts/" $(dictionary "$target") \
      "$out/corpus" "fuzz/corpus/$target" >"$log" 2>&1 || status=$?
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    cov=$(grep -o 'cov: [0-9]* ft: [0-9]*' "$log" | tail -1)
    corpus=$(grep -o 'corp: [0-9]*/[0-9]*[a-zA-Z]*' "$log" | tail -1)
    echo "   $target: ${runs:-?} executions, ${cov:-cov: ?}, ${corpus:-corp: ?} (+$(find "$out/corpus" -type f | wc -l) new)"
    if [ "$status" -ne 0 ]; then
      grep -m1 -E '^==[0-9]+==ERROR|^SUMMARY|runtime error|ALARM|out-of-memory|==fuzz==' "$log" || true
      tail -n 60 "$log"
      keep_artifacts "$target" "$out/artifacts"
      failed+=("$target (exit $status)")
    fi
  done
fi

if [ "${#failed[@]}" -gt 0 ]; then
  stage "failed: ${failed[*]}"
  exit 1
fi
stage "done: ${targets[*]} passed"
