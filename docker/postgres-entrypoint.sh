#!/bin/sh
# Entry point of docker/Dockerfile.postgres: PostgreSQL 15 holding the job
# store of the loopid replicas of docker/compose.replicas.yaml.
#
# Started as root, it reads the password from the secret (a pgpass line,
# 'postgres:5432:loopid:loopid:PASSWORD'; ':' and '\' in it escaped with '\'),
# prepares the folders and runs everything else as postgres:
#   - the first start (no PGDATA/PG_VERSION) creates the cluster, listening on
#     every address of the container, the role postgres reachable through the
#     unix socket only (peer), the role loopid by password (scram-sha-256)
#     from the networks the container is on;
#   - every start, on the unix socket only, creates the role and the database
#     loopid when missing and sets the role's password from the secret (so a
#     changed secret takes effect at the next start);
#   - then the server itself replaces this script (PID 1; SIGINT = fast shutdown).
# Arguments are passed on to postgres (e.g. -c max_connections=200).
#
# Environment: PGDATA (default /var/lib/postgresql/data), LOOPID_PGPASS_FILE
# (default /run/secrets/loopid_pgpass).
set -eu

PG_BIN=/usr/lib/postgresql/15/bin
PGDATA=${PGDATA:-/var/lib/postgresql/data}
SECRET=${LOOPID_PGPASS_FILE:-/run/secrets/loopid_pgpass}
ROLE=loopid
DATABASE=loopid
export PGDATA

die() { echo "postgres-entrypoint: $*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || die "start as root (the image's default user): the secret $SECRET is read as root, then PostgreSQL runs as postgres"
id -u postgres >/dev/null 2>&1 || die "no user postgres (the postgresql-common package creates it)"
[ -x "$PG_BIN/postgres" ] || die "$PG_BIN/postgres not found: the image needs postgresql-15"

as_postgres() { setpriv --reuid=postgres --regid=postgres --init-groups -- "$@"; }

# ---- the password -----------------------------------------------------------
[ -f "$SECRET" ] || die "no secret $SECRET: give the service the secret loopid_pgpass (a pgpass line, see docker/compose.replicas.yaml)"
[ -r "$SECRET" ] || die "cannot read the secret $SECRET"
# The password field of the first entry, as libpq reads it: after four
# unescaped ':', up to the next one, with '\x' read as x.
password=$(awk -v role="$ROLE" -v db="$DATABASE" '
  /^[ \t]*#/ || /^[ \t]*$/ { next }
  {
    sub(/\r$/, "")
    n = 0; field = ""; pw = ""
    for (i = 1; i <= length($0); i++) {
      c = substr($0, i, 1)
      if (c == "\\" && i < length($0)) { i++; c = substr($0, i, 1) }
      else if (c == ":") { if (n == 4) break; f[n] = field; field = ""; n++; continue }
      if (n < 4) field = field c; else pw = pw c
    }
    if (n < 4) next
    if ((f[0] != "postgres" && f[0] != "*") || (f[1] != "5432" && f[1] != "*") ||
        (f[2] != db && f[2] != "*") || (f[3] != role && f[3] != "*"))
      print "postgres-entrypoint: warning: the secret names " f[0] ":" f[1] ":" f[2] ":" f[3] \
            ", not postgres:5432:" db ":" role ": the replicas'"'"' libpq may not use it" > "/dev/stderr"
    print pw
    found = 1
    exit
  }
  END { if (!found) exit 1 }' "$SECRET") ||
  die "$SECRET holds no pgpass line (hostname:port:database:username:password)"
[ -n "$password" ] || die "$SECRET: the password is empty"

# ---- folders ----------------------------------------------------------------
install -d -o postgres -g postgres -m 2775 /run/postgresql
[ -d "$PGDATA" ] || install -d -m 700 "$PGDATA"
# A new volume or bind mount may belong to root.
chown postgres:postgres "$PGDATA"
chmod 700 "$PGDATA"

# ---- the cluster, the first time --------------------------------------------
if [ ! -s "$PGDATA/PG_VERSION" ]; then
  echo "postgres-entrypoint: creating the cluster in $PGDATA"
  as_postgres "$PG_BIN/initdb" -D "$PGDATA" -U postgres --auth-local=peer --auth-host=reject \
    -E UTF8 --locale=C.UTF-8 --no-instructions
  cat >>"$PGDATA/postgresql.conf" <<'EOF'

# ---- docker/postgres-entrypoint.sh ------------------------------------------
# Reachable on the compose network (no port is published); pg_hba.conf lets
# only the role loopid in, by password.
listen_addresses = '*'
password_encryption = scram-sha-256
EOF
  cat >"$PGDATA/pg_hba.conf" <<EOF
# docker/postgres-entrypoint.sh
# TYPE  DATABASE     USER         ADDRESS  METHOD
local   all          postgres              peer
host    $DATABASE    $ROLE    samenet  scram-sha-256
EOF
  chown postgres:postgres "$PGDATA/pg_hba.conf"
  chmod 600 "$PGDATA/pg_hba.conf"
fi

# ---- role, database and password, on the unix socket only --------------------
as_postgres "$PG_BIN/pg_ctl" -D "$PGDATA" -w -t 120 -o "-c listen_addresses=''" start
escaped=$(printf '%s' "$password" | sed "s/'/''/g")
# The password goes through psql's standard input, never a command line.
if ! as_postgres "$PG_BIN/psql" -X -q -v ON_ERROR_STOP=1 -d postgres <<EOF
DO \$\$ BEGIN
  IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = '$ROLE') THEN CREATE ROLE $ROLE LOGIN; END IF;
END \$\$;
ALTER ROLE $ROLE WITH LOGIN PASSWORD '$escaped';
SELECT 'CREATE DATABASE $DATABASE OWNER $ROLE' WHERE NOT EXISTS (SELECT FROM pg_database WHERE datname = '$DATABASE')
\gexec
EOF
then
  as_postgres "$PG_BIN/pg_ctl" -D "$PGDATA" -m fast -w stop || true
  die "could not set up the role and the database $DATABASE"
fi
unset password escaped
as_postgres "$PG_BIN/pg_ctl" -D "$PGDATA" -m fast -w -t 120 stop

exec setpriv --reuid=postgres --regid=postgres --init-groups -- "$PG_BIN/postgres" -D "$PGDATA" "$@"
