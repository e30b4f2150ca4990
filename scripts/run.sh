#!/usr/bin/env bash
# The main job: installs what is missing, builds (the flags of scripts/test.sh,
# so the test command reuses these objects), starts loopid-server on its
# embedded SQLite store (./loopid-data/loopid.db), submits the bundled
# closed-loop example with the Python client and prints the result summary and
# the job URL. The server keeps serving until Ctrl-C (or exits after the demo
# with --once).
#   LOOPID_LISTEN=127.0.0.1:8080 scripts/run.sh [--once]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
launcher=()
if command -v ccache >/dev/null 2>&1; then
  export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$(cd .. && pwd)}"
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
fi
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release -DLOOPID_WERROR=ON -DLOOPID_BUILD_TESTS=OFF "${launcher[@]}" >/dev/null
cmake --build build -j "$(nproc)" --target loopid loopid-server

listen="${LOOPID_LISTEN:-127.0.0.1:8080}"
mkdir -p loopid-data
log=loopid-data/server.log
build/loopid-server --listen "$listen" --store sqlite:./loopid-data/loopid.db 2>"$log" >loopid-data/server.out &
server=$!
trap 'kill -TERM $server 2>/dev/null; wait $server 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do
  grep -q '^listening on ' loopid-data/server.out 2>/dev/null && break
  kill -0 $server 2>/dev/null || { echo "loopid-server failed to start:"; cat "$log"; exit 1; }
  sleep 0.1
done
url=$(sed -n 's/^listening on //p' loopid-data/server.out | head -1)
echo "loopid-server listening on $url (store: loopid-data/loopid.db, log: $log)"
echo "submitting examples/closed_loop_siso.csv ..."
python3 clients/python/loopid_client.py --url "$url" submit examples/closed_loop_siso.csv --method ocid --wait
if [ "${1:-}" = "--once" ]; then exit 0; fi
echo "server running at $url — Ctrl-C to stop"
wait $server
