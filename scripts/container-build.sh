#!/bin/sh
# Build steps of the container image, usable outside Docker too (CI, a
# developer machine with the Debian bookworm packages installed).
#
#   scripts/container-build.sh deps build|runtime   apt-get install the package list docker/packages-<kind>.txt
#   scripts/container-build.sh build                configure and build loopid-server (and the loopid CLI)
#   scripts/container-build.sh test                 run the test suite of that build (ctest)
#   scripts/container-build.sh install PREFIX       copy the programs to PREFIX/bin
#   scripts/container-build.sh smoke [PREFIX]       start the installed server on a free port, check /livez and /readyz, stop it
#
# Environment: BUILD_DIR (default build), JOBS (default: number of CPUs),
# BUILD_TYPE (default Release), LOOPID_BUILD_TESTS (ON for `test`, else OFF).
set -eu

SRC=$(cd "$(dirname "$0")/.." && pwd)
BUILD_DIR=${BUILD_DIR:-$SRC/build}
JOBS=${JOBS:-$(nproc 2>/dev/null || echo 2)}
BUILD_TYPE=${BUILD_TYPE:-Release}

die() { echo "container-build: $*" >&2; exit 1; }

cmd=${1:-build}
[ $# -gt 0 ] && shift

case "$cmd" in
  deps)
    kind=${1:-build}
    list="$SRC/docker/packages-$kind.txt"
    [ -f "$list" ] || die "no package list $list"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update
    # shellcheck disable=SC2046
    apt-get install -y --no-install-recommends $(grep -v '^#' "$list")
    rm -rf /var/lib/apt/lists/*
    ;;
  build)
    cmake -S "$SRC" -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE="$BUILD_TYPE" \
      -DLOOPID_BUILD_TESTS="${LOOPID_BUILD_TESTS:-OFF}"
    targets=loopid-server
    [ -f "$SRC/tools/loopid_main.cpp" ] && targets="$targets loopid"
    # shellcheck disable=SC2086
    cmake --build "$BUILD_DIR" -j "$JOBS" --target $targets
    ;;
  test)
    LOOPID_BUILD_TESTS=ON
    cmake -S "$SRC" -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE="$BUILD_TYPE" -DLOOPID_BUILD_TESTS=ON
    cmake --build "$BUILD_DIR" -j "$JOBS"
    ctest --test-dir "$BUILD_DIR" --output-on-failure -j "$JOBS"
    ;;
  install)
    prefix=${1:?install needs a PREFIX}
    install -d "$prefix/bin"
    install -m 0755 "$BUILD_DIR/loopid-server" "$prefix/bin/loopid-server"
    [ -x "$BUILD_DIR/loopid" ] && install -m 0755 "$BUILD_DIR/loopid" "$prefix/bin/loopid"
    echo "installed into $prefix/bin"
    ;;
  smoke)
    bin=${1:+$1/bin/}loopid-server
    [ -n "${1:-}" ] || bin="$BUILD_DIR/loopid-server"
    dir=$(mktemp -d)
    "$bin" --listen 127.0.0.1:0 --store "sqlite:$dir/loopid.db" --workers 1 >"$dir/out" 2>"$dir/log" &
    pid=$!
    i=0
    while ! grep -q '^listening on ' "$dir/out" 2>/dev/null; do
      i=$((i + 1))
      [ $i -gt 100 ] && { kill "$pid" 2>/dev/null; cat "$dir/log" >&2; die "server did not start"; }
      sleep 0.1
    done
    url=$(sed -n 's/^listening on //p' "$dir/out")
    "$bin" --check "$url/livez" || { kill "$pid"; die "/livez failed"; }
    "$bin" --check "$url/readyz" || { kill "$pid"; die "/readyz failed"; }
    kill -TERM "$pid"
    wait "$pid" || die "server exited non-zero after SIGTERM"
    rm -rf "$dir"
    echo "smoke test passed ($url)"
    ;;
  *)
    die "unknown command '$cmd' (deps, build, test, install, smoke)"
    ;;
esac
