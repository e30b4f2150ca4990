#!/usr/bin/env bash
# Several loopid-server replicas on one job store, as native processes: the
# topology of docker/compose.replicas.yaml (without the proxy), for tests and
# for trying it by hand.
#
#   scripts/replicas.sh [start] [OPTIONS] [-- SERVER-OPTIONS...]
#       starts the replicas on 127.0.0.1, each on a free port, all at once, and
#       waits until each one listens and answers /readyz; prints their URLs,
#       one per line (the folder they run in goes to stderr).
#         -n, --replicas N  how many (default 3)
#         --store URL       the store they share (e.g. postgresql://USER@HOST:PORT/DB; a password
#                           belongs in PGPASSFILE, not in the URL, which every `ps` shows);
#                           default: a throwaway PostgreSQL cluster of scripts/pg-cluster.sh in DIR/pg
#         --dir DIR         where the logs and the state go (default: a new folder under /tmp)
#         --timeout S       how long each replica may take to start (default 30)
#       SERVER-OPTIONS go to every replica (e.g. --workers 2 --api-keys FILE).
#   scripts/replicas.sh stop DIR
#       SIGTERM to every replica (running jobs drain, --drain-timeout), SIGKILL
#       to those still running after 60 s, then stops the cluster in DIR/pg.
#
# DIR holds, per replica N: replica-N.log (the server's log, stderr),
# replica-N.out (its stdout), replica-N.pid; urls (the URLs) and store (the
# store's URL). The replicas are given --store and --listen; other settings
# come from SERVER-OPTIONS or the LOOPID_* variables of the environment.
#
# Environment: LOOPID_SERVER, the server binary (default build/loopid-server
# of the checkout); PG_BIN, as for scripts/pg-cluster.sh.
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
PG_CLUSTER="$ROOT/scripts/pg-cluster.sh"
STOP_WAIT=60

die() { echo "replicas: $*" >&2; exit 1; }
note() { echo "replicas: $*" >&2; }
usage() {
  echo "usage:" >&2
  sed -n '/^#   scripts\/replicas.sh \[start\]/,/^#$/p' "$0" | sed -e '/^#$/d' -e 's/^#//' >&2
  exit 2
}

# The start time of process $1 (clock ticks since boot), to tell a replica
# from a later process that got its pid.
start_time() {
  local stat
  stat=$(cat "/proc/$1/stat" 2>/dev/null) || return 1
  stat=${stat##*) }
  # shellcheck disable=SC2086
  set -- $stat
  echo "${20}"
}

# Whether the replica of pid file $1 still runs (the same process).
replica_alive() {
  local pid started
  read -r pid started <"$1" 2>/dev/null || return 1
  [ -n "$pid" ] && [ "$(start_time "$pid" 2>/dev/null)" = "$started" ]
}

replica_pid() {
  local pid started
  read -r pid started <"$1"
  echo "$pid"
}

stop_replicas() {
  local dir=$1 f deadline
  local files=()
  for f in "$dir"/replica-*.pid; do
    [ -f "$f" ] || continue
    replica_alive "$f" || continue
    files+=("$f")
    kill -TERM "$(replica_pid "$f")" 2>/dev/null || true
  done
  [ "${#files[@]}" -gt 0 ] || return 0
  deadline=$((SECONDS + STOP_WAIT))
  while [ "$SECONDS" -lt "$deadline" ]; do
    local left=0
    for f in "${files[@]}"; do
      replica_alive "$f" && left=$((left + 1))
    done
    [ "$left" -gt 0 ] || return 0
    sleep 0.2
  done
  for f in "${files[@]}"; do
    if replica_alive "$f"; then
      note "$(basename "$f" .pid) still runs after ${STOP_WAIT} s: SIGKILL"
      kill -KILL "$(replica_pid "$f")" 2>/dev/null || true
    fi
  done
}

cmd_stop() {
  [ $# -eq 1 ] || usage
  local dir=$1
  [ -d "$dir" ] || die "no folder $dir"
  [ -f "$dir/store" ] || die "$dir holds no replicas of this script (no $dir/store)"
  stop_replicas "$dir"
  if [ -f "$dir/pg/cluster" ]; then
    bash "$PG_CLUSTER" stop "$dir/pg"
  fi
}

# Fails the start: stops what runs, shows the log of replica $1 (if any).
fail_start() {
  local n=$1
  shift
  if [ -n "$n" ] && [ -f "$dir/replica-$n.log" ]; then
    echo "---- last lines of $dir/replica-$n.log" >&2
    tail -n 20 "$dir/replica-$n.log" >&2 || true
  fi
  stop_replicas "$dir"
  if [ "$own_cluster" = 1 ]; then
    bash "$PG_CLUSTER" stop "$dir/pg" || true
  fi
  die "$* (logs in $dir)"
}

cmd_start() {
  local count=3 store="" timeout=30 server_args=()
  dir=""
  while [ $# -gt 0 ]; do
    case "$1" in
      -n | --replicas) [ $# -ge 2 ] || die "$1 needs a value"; count=$2; shift 2 ;;
      --replicas=*) count=${1#*=}; shift ;;
      --store) [ $# -ge 2 ] || die "$1 needs a value"; store=$2; shift 2 ;;
      --store=*) store=${1#*=}; shift ;;
      --dir) [ $# -ge 2 ] || die "$1 needs a value"; dir=$2; shift 2 ;;
      --dir=*) dir=${1#*=}; shift ;;
      --timeout) [ $# -ge 2 ] || die "$1 needs a value"; timeout=$2; shift 2 ;;
      --timeout=*) timeout=${1#*=}; shift ;;
      -h | --help) usage ;;
      --) shift; server_args=("$@"); break ;;
      *) echo "replicas: unknown option '$1' (server options go after --)" >&2; usage ;;
    esac
  done
  { [[ "$count" =~ ^[0-9]+$ ]] && [ "$count" -ge 1 ] && [ "$count" -le 64 ]; } ||
    die "the number of replicas must be 1 to 64, not '$count'"
  { [[ "$timeout" =~ ^[0-9]+$ ]] && [ "$timeout" -ge 1 ]; } || die "--timeout must be a whole number of seconds, not '$timeout'"
  if [ -n "$store" ]; then
    case "$store" in
      postgresql://* | postgres://* | sqlite:*) ;;
      *) die "--store '$store' is no store URL (postgresql://..., or sqlite:PATH)" ;;
    esac
  fi

  local bin=${LOOPID_SERVER:-$ROOT/build/loopid-server}
  [ -x "$bin" ] || die "no server binary $bin: build it (cmake --build build --target loopid-server) or set LOOPID_SERVER"
  bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")

  if [ -z "$dir" ]; then
    dir=$(mktemp -d /tmp/loopid-replicas.XXXXXX) || die "cannot create a folder under /tmp"
    # Reachable (not readable) by others: the cluster's user of
    # pg-cluster.sh keeps its data in DIR/pg when run as root.
    chmod 711 "$dir"
  else
    mkdir -p "$dir" || die "cannot create $dir"
    dir=$(cd "$dir" && pwd -P)
    local f
    for f in "$dir"/replica-*.pid; do
      [ -f "$f" ] || continue
      replica_alive "$f" && die "replicas of $dir still run: scripts/replicas.sh stop $dir first"
    done
    rm -f "$dir"/replica-*.pid "$dir"/replica-*.out "$dir/urls"
  fi

  own_cluster=0
  trap 'fail_start "" "interrupted"' INT TERM
  if [ -z "$store" ]; then
    own_cluster=1
    store=$(bash "$PG_CLUSTER" start "$dir/pg") || { own_cluster=0; die "the PostgreSQL cluster did not start (logs in $dir/pg)"; }
  fi
  printf '%s\n' "$store" >"$dir/store"

  # All at once, as replicas of a deployment start: the store sees them race.
  local n pid
  for n in $(seq 1 "$count"); do
    (cd "$dir" && exec setsid "$bin" --store "$store" --listen 127.0.0.1:0 "${server_args[@]}") \
      </dev/null >"$dir/replica-$n.out" 2>"$dir/replica-$n.log" &
    pid=$!
    # setsid replaces the subshell (not a process group leader): $! is the server.
    printf '%s %s\n' "$pid" "$(start_time "$pid" || echo 0)" >"$dir/replica-$n.pid"
  done

  # Each prints 'listening on http://HOST:PORT' on stdout once it listens
  # (tests/service/service_common.py waits for the same line).
  local deadline=$((SECONDS + timeout)) line url urls=()
  for n in $(seq 1 "$count"); do
    url=""
    while :; do
      line=""
      # A whole line only (a newline read), not one being written.
      if [ "$(wc -l <"$dir/replica-$n.out")" -ge 1 ]; then
        line=$(head -n 1 "$dir/replica-$n.out")
      fi
      case "$line" in
        "listening on http://"*) url=${line#listening on }; break ;;
      esac
      replica_alive "$dir/replica-$n.pid" || fail_start "$n" "replica $n exited before it listened"
      [ "$SECONDS" -lt "$deadline" ] || fail_start "$n" "replica $n did not listen within $timeout s"
      sleep 0.1
    done
    until "$bin" --check "$url/readyz" >/dev/null 2>&1; do
      replica_alive "$dir/replica-$n.pid" || fail_start "$n" "replica $n exited before it was ready"
      [ "$SECONDS" -lt "$deadline" ] || fail_start "$n" "replica $n ($url) was not ready (GET /readyz) within $timeout s"
      sleep 0.2
    done
    urls+=("$url")
  done
  trap - INT TERM
  printf '%s\n' "${urls[@]}" >"$dir/urls"
  note "$count replicas on $store; logs in $dir; stop them with: scripts/replicas.sh stop $dir"
  cat "$dir/urls"
}

case "${1:-}" in
  stop) shift; cmd_stop "$@" ;;
  start) shift; cmd_start "$@" ;;
  help) usage ;;
  *) cmd_start "$@" ;;
esac
