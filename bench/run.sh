#!/usr/bin/env bash
# Benchmark: loopid against Octave's control package on the same files, in the
# same run (bench/README.md). Not part of the test suite.
#
#   bash bench/run.sh            # N = 1e4, 1e5, 1e6; DaISy; service
#   SIZES="10000 100000" bash bench/run.sh
#
# Environment: BUILD_DIR (default build-perf), OUT (default $BUILD_DIR/bench-out),
# SIZES, REPEATS (loopid runs per size, best kept; default 3), REAL (the DaISy
# folder, default data/real), PORT (service,
# default 18093), SKIP_OCTAVE=1, SKIP_SERVICE=1.
# Installs octave and octave-control with apt-get when octave-cli is missing
# (root or sudo), builds loopid, loopid-server and the bench programs in
# BUILD_DIR (Release, -DLOOPID_BUILD_BENCH=ON).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BUILD_DIR="${BUILD_DIR:-$ROOT/build-perf}"
OUT="${OUT:-$BUILD_DIR/bench-out}"
SIZES="${SIZES:-10000 100000 1000000}"
REPEATS="${REPEATS:-3}"
PORT="${PORT:-18093}"
REAL="${REAL:-$ROOT/data/real}"
export SIZES

sudo_if_needed() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

if [ -z "${SKIP_OCTAVE:-}" ] && ! command -v octave-cli >/dev/null 2>&1; then
  echo "== installing octave and octave-control (apt-get)"
  sudo_if_needed apt-get update -qq
  sudo_if_needed env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq octave octave-control >/dev/null
fi
if [ ! -x /usr/bin/time ]; then
  sudo_if_needed env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq time >/dev/null
fi

echo "== building in $BUILD_DIR"
cmake -S "$ROOT" -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release -DLOOPID_BUILD_BENCH=ON >/dev/null
targets=(loopid bench_core bench_gen_closed_loop)
[ -z "${SKIP_SERVICE:-}" ] && targets+=(loopid-server)
cmake --build "$BUILD_DIR" -j2 --target "${targets[@]}" >/dev/null

mkdir -p "$OUT"
LOOPID="$BUILD_DIR/loopid"
CORE="$BUILD_DIR/bench/bench_core"
GEN="$BUILD_DIR/bench/bench_gen_closed_loop"

# best_run TIME_FILE JSON_OUT env [VAR=VALUE..] -- COMMAND..: runs COMMAND
# --out JSON_OUT --quiet REPEATS times under /usr/bin/time -v and keeps the
# time report of the fastest run (wall clock) in TIME_FILE; sets $best.
best_run() {
  local time_file="$1" json="$2"
  shift 2
  [ "$1" = env ] && shift
  local vars=()
  while [ "$1" != -- ]; do vars+=("$1"); shift; done
  shift
  best=""
  for i in $(seq "$REPEATS"); do
    env "${vars[@]}" /usr/bin/time -v "$@" --out "$json" --quiet 2>"$OUT/time_try.txt"
    local w
    w=$(python3 -c "import re,sys;t=re.search(r'wall clock.*: (\S+)',open(sys.argv[1]).read()).group(1).split(':');print(sum(float(p)*60**i for i,p in enumerate(reversed(t))))" "$OUT/time_try.txt")
    if [ -z "$best" ] || python3 -c "import sys;sys.exit(0 if float(sys.argv[1])<float(sys.argv[2]) else 1)" "$w" "$best"; then
      best="$w"; cp "$OUT/time_try.txt" "$time_file"
    fi
  done
}

for n in $SIZES; do
  echo "== N = $n"
  [ -f "$OUT/cl_$n.csv" ] || "$GEN" "$n" "$OUT/cl_$n.csv" "$OUT/truth_$n.txt"
  # loopid, whole process: read CSV + identify (with validation on the
  # holdout) + write JSON; the diagnosis, which runs by default when the
  # residual tests fail, is timed separately below (the peers have nothing
  # like it). Also the same without huge pages (loopid re-executes itself
  # with glibc's huge-page tunable unless LOOPID_HUGE_PAGES=0), and the ERA
  # chain alone (--refine off: no prediction-error refinement).
  best_run "$OUT/loopid_time_$n.txt" "$OUT/loopid_$n.json" env -- "$LOOPID" identify "$OUT/cl_$n.csv" \
    --method ocid --markov-order 20 --no-diagnose
  echo "   loopid identify: best ${best} s"
  best_run "$OUT/loopid_nothp_time_$n.txt" /dev/null env LOOPID_HUGE_PAGES=0 -- "$LOOPID" identify \
    "$OUT/cl_$n.csv" --method ocid --markov-order 20 --no-diagnose
  best_run "$OUT/loopid_era_time_$n.txt" "$OUT/loopid_era_$n.json" env -- "$LOOPID" identify "$OUT/cl_$n.csv" \
    --method ocid --markov-order 20 --no-diagnose --refine off
  # The cost of the default covariance (docs/uncertainty.md "Cost"): the
  # same job without it.
  best_run "$OUT/loopid_nounc_time_$n.txt" /dev/null env -- "$LOOPID" identify "$OUT/cl_$n.csv" \
    --method ocid --markov-order 20 --no-diagnose --uncertainty off
  python3 -c "import json,sys;j=json.load(open(sys.argv[1]));t=j['timings_ms'];u=t.get('uncertainty',0);print('   uncertainty: %.1f ms of %.1f ms (%.0f %% added)'%(u,t['total'],100*u/max(t['total']-u,1e-9)))" "$OUT/loopid_$n.json"
  # The default command line: the diagnosis runs when the residual tests fail
  # (best of REPEATS too; the table prints its ratio to --no-diagnose).
  best_run "$OUT/loopid_diag_time_$n.txt" "$OUT/loopid_diag_$n.json" env -- "$LOOPID" identify "$OUT/cl_$n.csv" \
    --method ocid --markov-order 20
  echo "   loopid identify (default, diagnosis when the residual tests fail): best ${best} s"
  "$CORE" synth "$OUT/cl_$n.csv" 20 "$REPEATS" >"$OUT/core_$n.txt"
  echo "   core: $(cut -d' ' -f1-5 "$OUT/core_$n.txt")"
  if [ -z "${SKIP_OCTAVE:-}" ]; then
    for tool in n4sid arx; do
      octave-cli -q "$ROOT/bench/octave_peer.m" "$OUT/cl_$n.csv" "$tool" "$OUT/${tool}_$n.txt" \
        >"$OUT/${tool}_$n.log" 2>&1 || true
      echo "   octave $tool: $(cut -d' ' -f1-2 "$OUT/${tool}_$n.txt" 2>/dev/null || echo failed)"
    done
  fi
done

# The report page of the largest record: its size and the time Chromium takes
# to open it (docs/report.md; needs scripts/install-test-deps.sh).
last=$(echo $SIZES | awk '{print $NF}')
echo "== report page (N = $last)"
"$LOOPID" identify "$OUT/cl_$last.csv" --method ocid --markov-order 20 --report "$OUT/report_$last.html" --quiet
if [ -d "$ROOT/tests/.node/node_modules/puppeteer-core" ] && [ -x "${LOOPID_CHROMIUM:-/usr/bin/chromium}" ]; then
  echo "bytes=$(stat -c %s "$OUT/report_$last.html") $(node "$ROOT/bench/report_open.js" "$OUT/report_$last.html" 3)" \
    >"$OUT/report_page.txt"
else
  echo "bytes=$(stat -c %s "$OUT/report_$last.html") load_ms=n/a (no chromium or puppeteer-core)" >"$OUT/report_page.txt"
fi
echo "   $(cat "$OUT/report_page.txt")"

echo "== DaISy"
"$CORE" daisy "$REAL" >"$OUT/daisy_loopid.txt"
if [ -z "${SKIP_OCTAVE:-}" ]; then
  octave-cli -q "$ROOT/bench/octave_daisy.m" "$REAL" 2>/dev/null | grep -v '^error: ignoring' >"$OUT/daisy_octave.txt" || true
fi

if [ -z "${SKIP_SERVICE:-}" ]; then
  echo "== service"
  first=$(echo $SIZES | cut -d' ' -f1)
  [ -f "$OUT/cl_2000.csv" ] || "$GEN" 2000 "$OUT/cl_2000.csv" "$OUT/truth_2000.txt"
  store="$OUT/service-store"
  rm -rf "$store"; mkdir -p "$store"
  "$BUILD_DIR/loopid-server" --listen "127.0.0.1:$PORT" --store "sqlite:$store/loopid.db" --workers 2 \
    >"$OUT/server.log" 2>&1 &
  server_pid=$!
  trap 'kill $server_pid 2>/dev/null || true' EXIT
  for _ in $(seq 100); do
    grep -q "listening on" "$OUT/server.log" && break
    sleep 0.1
  done
  core_ms=$(python3 -c "import sys;print([t.split('=')[1] for t in open(sys.argv[1]).read().split() if t.startswith('identify_ms=')][0])" "$OUT/core_$first.txt")
  python3 "$ROOT/bench/service_bench.py" "http://127.0.0.1:$PORT" "$OUT/cl_$first.csv" "$OUT/cl_2000.csv" "$core_ms" 10 8 \
    >"$OUT/service.txt"
  kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
  trap - EXIT
fi

echo "== machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
OCTAVE_VERSION="$(octave-cli --version 2>/dev/null | head -1 | awk '{print $4}')" python3 "$ROOT/bench/report.py" "$OUT"
