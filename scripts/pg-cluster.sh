#!/usr/bin/env bash
# A throwaway PostgreSQL 15 cluster for the tests of the PostgreSQL job store
# (and for trying that store by hand): listening on 127.0.0.1 only, on a free
# port, trust authentication, no durability (fsync, synchronous_commit and
# full_page_writes off). Never use it for data that matters.
#
#   scripts/pg-cluster.sh start [--fresh] DIR  create the cluster in DIR (the first time) and start it;
#                                              prints its URL, postgresql://USER@127.0.0.1:PORT/loopid,
#                                              and writes it to DIR/url. --fresh: destroy DIR's cluster first
#   scripts/pg-cluster.sh stop DIR             pg_ctl stop -m fast; succeeds when it is not running
#   scripts/pg-cluster.sh restart DIR          stop, then start on the same port with the same data
#   scripts/pg-cluster.sh url DIR              print the URL
#   scripts/pg-cluster.sh destroy DIR          stop it and delete DIR with the data
#
# DIR holds the data (DIR/data), the unix socket, the server log
# (DIR/postgres.log), the URL (DIR/url) and the cluster's state (DIR/cluster).
# PostgreSQL refuses to run as root: run as root, the script runs the cluster
# as the system user loopid-pg (created when missing) and connects as it;
# otherwise as the current user. When that user cannot reach DIR (e.g. a
# folder under /root) or DIR is too long a path for a unix socket, the data
# and the socket go to a folder made with mktemp under /tmp instead, named in
# DIR/cluster; DIR keeps the log and the URL either way. destroy removes that
# folder too; one left behind by a DIR deleted without destroy is stopped and
# removed by the next start.
#
# Environment: PG_BIN, the PostgreSQL programs (default /usr/lib/postgresql/15/bin).
set -euo pipefail

PG_BIN=${PG_BIN:-/usr/lib/postgresql/15/bin}
CLUSTER_USER=loopid-pg
DATABASE=loopid

die() { echo "pg-cluster: $*" >&2; exit 1; }
note() { echo "pg-cluster: $*" >&2; }
usage() {
  echo "usage:" >&2
  sed -n '/^#   scripts\/pg-cluster.sh start/,/^#$/p' "$0" | sed -e '/^#$/d' -e 's/^#//' >&2
  exit 2
}

# The caller's libpq settings must not redirect the script's own connections.
unset PGHOST PGHOSTADDR PGPORT PGDATABASE PGUSER PGPASSWORD PGPASSFILE PGSERVICE PGSERVICEFILE \
  PGOPTIONS PGSSLMODE PGREQUIRESSL PGGSSENCMODE PGTARGETSESSIONATTRS PGDATA PGCONNECT_TIMEOUT
export LC_ALL=C

is_root() { [ "$(id -u)" -eq 0 ]; }

# Runs a PostgreSQL program as the cluster's user, from a folder it can read.
as_owner() {
  if is_root; then
    (cd "$home" && runuser -u "$CLUSTER_USER" -- "$@")
  else
    (cd "$home" && "$@")
  fi
}

# Whether the cluster's user can create files in folder $1 (and reach it).
owner_can_write() {
  if is_root; then
    runuser -u "$CLUSTER_USER" -- test -w "$1" -a -x "$1" 2>/dev/null
  else
    [ -w "$1" ] && [ -x "$1" ]
  fi
}

ensure_cluster_user() {
  is_root || return 0
  command -v runuser >/dev/null 2>&1 || die "runuser not found (util-linux): needed to run PostgreSQL as $CLUSTER_USER"
  local i
  for i in 1 2 3 4 5 6 7 8 9 10; do
    id -u "$CLUSTER_USER" >/dev/null 2>&1 && return 0
    # Two scripts starting clusters at once may both get here: the loser's
    # useradd fails (user exists, or /etc/passwd locked) and the loop checks again.
    useradd --system --no-create-home --user-group --home-dir /nonexistent \
      --shell /usr/sbin/nologin "$CLUSTER_USER" 2>/dev/null && return 0
    sleep 0.3
  done
  id -u "$CLUSTER_USER" >/dev/null 2>&1 || die "cannot create the system user $CLUSTER_USER (useradd failed)"
}

cluster_user_name() {
  if is_root; then echo "$CLUSTER_USER"; else id -un; fi
}

# Percent-encodes what a URL's user part cannot hold as is.
url_encode() {
  local s=$1 out="" c i
  for ((i = 0; i < ${#s}; i++)); do
    c=${s:i:1}
    case "$c" in
      [A-Za-z0-9._~-]) out+=$c ;;
      *) out+=$(printf '%%%02X' "'$c") ;;
    esac
  done
  printf '%s' "$out"
}

free_port() {
  if command -v python3 >/dev/null 2>&1; then
    python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
  else
    echo $((20000 + RANDOM % 30000))
  fi
}

check_binaries() {
  local p
  for p in initdb pg_ctl pg_isready psql postgres; do
    [ -x "$PG_BIN/$p" ] || die "$PG_BIN/$p not found: install postgresql-15 (scripts/install-test-deps.sh) or set PG_BIN to the folder of the PostgreSQL 15 programs"
  done
}

# ---- DIR and its state ---------------------------------------------------------

set_dir() {
  [ -n "${1:-}" ] || usage
  dir=$1
}

# Reads DIR/cluster into home, port, user (empty when DIR holds no cluster).
load_state() {
  home="" port="" user=""
  if [ -d "$dir" ]; then
    dir=$(cd "$dir" && pwd -P)
  fi
  state="$dir/cluster"
  [ -f "$state" ] || return 1
  home=$(sed -n 's/^home=//p' "$state")
  port=$(sed -n 's/^port=//p' "$state")
  user=$(sed -n 's/^user=//p' "$state")
  { [ -n "$home" ] && [ -n "$user" ]; } || die "$state is damaged (no home= or user= line): destroy DIR and start again"
  data="$home/data"
  log="$dir/postgres.log"
  return 0
}

save_state() {
  printf 'home=%s\nport=%s\nuser=%s\n' "$home" "$port" "$user" >"$state.tmp"
  mv "$state.tmp" "$state"
  # A folder under /tmp names its DIR (written after DIR/cluster names the
  # folder, so gc_orphans never takes a folder being set up for an orphan).
  if [ "$home" != "$dir" ] && [ ! -f "$home/dir" ]; then
    printf '%s\n' "$dir" >"$home/dir"
  fi
}

# The folders under /tmp of clusters whose DIR was deleted without destroy
# (a test that removed its temporary folder): their servers are stopped and
# the folders removed.
gc_orphans() {
  local h d
  for h in /tmp/loopid-pg.*; do
    { [ -d "$h" ] && [ -f "$h/dir" ]; } || continue
    if is_root; then
      [ "$(stat -c %U "$h")" = "$CLUSTER_USER" ] || continue
    else
      [ -O "$h" ] || continue
    fi
    d=$(cat "$h/dir")
    if [ -f "$d/cluster" ] && [ "$(sed -n 's/^home=//p' "$d/cluster")" = "$h" ]; then
      continue
    fi
    if [ -f "$h/data/postmaster.pid" ]; then
      (home=$h && as_owner "$PG_BIN/pg_ctl" stop -m immediate -w -t 30 -D "$h/data" >/dev/null 2>&1) || true
    fi
    rm -rf "$h"
    note "removed $h, the data of a cluster whose folder $d is gone"
  done
}

url_of() {
  printf 'postgresql://%s@127.0.0.1:%s/%s\n' "$(url_encode "$user")" "$port" "$DATABASE"
}

# Picks where the data and the socket live: DIR itself when the cluster's user
# can write there and the socket path is short enough, else a new folder under /tmp.
choose_home() {
  if is_root; then
    chown "$CLUSTER_USER:" "$dir"
  fi
  # A unix socket path holds at most 107 bytes: HOME/.s.PGSQL.PORT.
  if [ "${#dir}" -le 90 ] && owner_can_write "$dir"; then
    home=$dir
  else
    home=$(mktemp -d /tmp/loopid-pg.XXXXXX) || die "cannot create a folder under /tmp"
    chmod 700 "$home"
    if is_root; then
      chown "$CLUSTER_USER:" "$home"
    fi
    note "$(cluster_user_name) cannot use $dir for the data and the socket (not reachable, or too long a path): they go to $home"
  fi
}

# ---- commands ------------------------------------------------------------------

running() {
  [ -f "$data/PG_VERSION" ] || return 1
  as_owner "$PG_BIN/pg_ctl" status -D "$data" >/dev/null 2>&1
}

init_cluster() {
  rm -rf "$data"
  if ! as_owner "$PG_BIN/initdb" -D "$data" -U "$user" -A trust -E UTF8 --locale=C --no-sync \
    --no-instructions >"$dir/initdb.log" 2>&1; then
    cat "$dir/initdb.log" >&2
    die "initdb failed (output above, also in $dir/initdb.log)"
  fi
  local sock=${home//\'/\'\'}
  cat >>"$data/postgresql.conf" <<EOF

# ---- scripts/pg-cluster.sh: a throwaway test cluster -----------------------
listen_addresses = '127.0.0.1'
unix_socket_directories = '$sock'
# No durability: a crash may lose or corrupt the data, which nobody keeps.
fsync = off
synchronous_commit = off
full_page_writes = off
# PostgreSQL's default, written out: the tests check the limit they run against.
max_connections = 100
shared_buffers = 32MB
EOF
}

# Starts the server on $port. Returns 0 when it runs, 2 when the port was taken, 1 otherwise.
start_server() {
  local mark
  mark=$( (wc -c <"$log") 2>/dev/null || echo 0)
  # pg_ctl's and the server's output go to the log; the server keeps that
  # descriptor (opened here, so the cluster's user need not reach DIR).
  if as_owner "$PG_BIN/pg_ctl" start -w -t 60 -D "$data" -o "-p $port" >>"$log" 2>&1 </dev/null; then
    return 0
  fi
  if tail -c +$((mark + 1)) "$log" | grep -q -e "could not bind" -e "Address already in use"; then
    return 2
  fi
  return 1
}

fail_start() {
  echo "---- last lines of $log" >&2
  tail -n 30 "$log" >&2 || true
  die "$*"
}

wait_ready() {
  local i
  for i in $(seq 1 150); do
    "$PG_BIN/pg_isready" -q -h 127.0.0.1 -p "$port" -U "$user" -d postgres -t 1 && return 0
    sleep 0.2
  done
  fail_start "the server on port $port did not become ready within 30 s"
}

psql_admin() {
  "$PG_BIN/psql" -X -q -v ON_ERROR_STOP=1 -h 127.0.0.1 -p "$port" -U "$user" -d postgres "$@"
}

create_database() {
  local found
  found=$(psql_admin -tAc "select 1 from pg_database where datname = '$DATABASE'") ||
    fail_start "cannot connect to the server on port $port as $user"
  if [ "$found" != 1 ]; then
    psql_admin -c "create database $DATABASE" >/dev/null || fail_start "cannot create the database $DATABASE"
  fi
}

cmd_destroy() {
  set_dir "${1:-}"
  [ -e "$dir" ] || return 0
  [ -d "$dir" ] || die "$dir is not a folder"
  if load_state; then
    cmd_stop "$dir"
    if [ "$home" != "$dir" ] && [ -d "$home" ]; then
      rm -rf "$home"
    fi
    rm -rf "$dir"
  elif [ -z "$(ls -A "$dir")" ]; then
    rmdir "$dir"
  else
    die "$dir holds no cluster of this script (no $dir/cluster) and is not empty: not deleting it"
  fi
}

cmd_start() {
  local fresh=0
  if [ "${1:-}" = "--fresh" ]; then
    fresh=1
    shift
  fi
  set_dir "${1:-}"
  [ $# -le 1 ] || usage
  check_binaries
  ensure_cluster_user
  gc_orphans
  [ "$fresh" = 0 ] || cmd_destroy "$dir"
  if [ -e "$dir" ] && [ ! -d "$dir" ]; then
    die "$dir is not a folder"
  fi
  mkdir -p "$dir" || die "cannot create $dir"
  if ! load_state; then
    [ -z "$(ls -A "$dir")" ] || die "$dir is not empty and holds no cluster of this script (no $dir/cluster): give an empty or new folder"
    user=$(cluster_user_name)
    choose_home
    port=""
    data="$home/data"
    log="$dir/postgres.log"
    save_state
  elif [ ! -d "$home" ]; then
    # The folder under /tmp went away (a reboot): a new, empty cluster.
    note "the data folder $home is gone: creating a new cluster"
    choose_home
    data="$home/data"
    save_state
  fi
  if running; then
    note "the cluster in $dir is already running"
    url_of | tee "$dir/url"
    return 0
  fi
  [ -f "$data/PG_VERSION" ] || init_cluster

  # The port of an earlier start first, then free ones; two clusters starting
  # at once may pick the same free port, and the loser tries another.
  local attempt rc
  for attempt in 1 2 3 4 5 6 7 8 9 10; do
    if [ -z "$port" ] || [ "$attempt" -gt 1 ]; then
      port=$(free_port)
    fi
    rc=0
    start_server || rc=$?
    [ "$rc" = 0 ] && break
    [ "$rc" = 2 ] || fail_start "the server did not start"
    note "port $port is taken; trying another"
  done
  [ "$rc" = 0 ] || fail_start "no free port found in 10 attempts"
  save_state
  wait_ready
  create_database
  url_of >"$dir/url"
  cat "$dir/url"
}

cmd_stop() {
  set_dir "${1:-}"
  [ $# -le 1 ] || usage
  if ! load_state; then
    note "no cluster in $dir: nothing to stop"
    return 0
  fi
  [ -d "$home" ] || return 0
  ensure_cluster_user
  running || return 0
  as_owner "$PG_BIN/pg_ctl" stop -m fast -w -t 60 -D "$data" >>"$log" 2>&1 ||
    { running && fail_start "pg_ctl stop failed"; }
  return 0
}

cmd_restart() {
  set_dir "${1:-}"
  [ $# -le 1 ] || usage
  check_binaries
  load_state || die "no cluster in $dir (no $dir/cluster): use start"
  [ -f "$data/PG_VERSION" ] || die "the cluster in $dir has no data ($data): use start"
  [ -n "$port" ] || die "the cluster in $dir never started: use start"
  cmd_stop "$dir"
  # Same port: a client reconnects to the URL it has. Another process may
  # hold the port for a moment; past 10 s that is an error.
  local deadline=$((SECONDS + 10)) rc
  while :; do
    rc=0
    start_server || rc=$?
    [ "$rc" = 0 ] && break
    [ "$rc" = 2 ] || fail_start "the server did not start again"
    [ "$SECONDS" -lt "$deadline" ] || break
    sleep 0.5
  done
  [ "$rc" = 0 ] || fail_start "port $port stayed taken by another process for 10 s: stop, then start picks a new port"
  wait_ready
  url_of >"$dir/url"
  cat "$dir/url"
}

cmd_url() {
  set_dir "${1:-}"
  [ $# -le 1 ] || usage
  [ -f "$dir/url" ] || die "no URL in $dir (no $dir/url): start the cluster first"
  cat "$dir/url"
}

[ $# -ge 1 ] || usage
command=$1
shift
case "$command" in
  start) cmd_start "$@" ;;
  stop) cmd_stop "$@" ;;
  restart) cmd_restart "$@" ;;
  url) cmd_url "$@" ;;
  destroy) set_dir "${1:-}"; [ $# -le 1 ] || usage; cmd_destroy "$@" ;;
  -h | --help | help) usage ;;
  *) echo "pg-cluster: unknown command '$command'" >&2; usage ;;
esac
