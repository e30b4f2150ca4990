# Three loopid replicas sharing one PostgreSQL job store, behind the nginx
# proxy of compose.yaml balancing requests between them
# (nginx.replicas.conf): any replica answers for any job, and a job a
# stopped replica held is taken over by another once its lease expires.
#
# Two secret files in docker/ first (both ignored by git):
#   api-keys  one 'name:key' per line, as for compose.yaml;
#   pgpass    one pgpass line for the role loopid of the database loopid:
#               printf 'postgres:5432:loopid:loopid:%s\n' "$(openssl rand -hex 24)" > docker/pgpass
#               chmod 600 docker/pgpass
# Compose mounts secret files with the owner and mode they have on the host,
# the replicas run as uid 10001, and libpq ignores a pgpass file that group
# or others may read: on a Linux engine hand both files to that uid
# (sudo chown 10001 docker/api-keys docker/pgpass). The postgres service reads
# pgpass as root, sets the role's password from it at every start, then runs
# as postgres; its port is not published.
#
#   docker compose -f docker/compose.replicas.yaml up --build
#   curl -H 'Content-Type: text/csv' --data-binary @run.csv 'http://127.0.0.1:8080/v1/jobs?method=ocid'

x-loopid: &loopid
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: runtime
  image: loopid:latest
  environment:
    # The password comes from PGPASSFILE (libpq's own variable), never the URL.
    LOOPID_STORE: postgresql://loopid@postgres:5432/loopid
    PGPASSFILE: /run/secrets/loopid_pgpass
    LOOPID_WORKERS: "2"
    LOOPID_MAX_UPLOAD_MB: "256"
    LOOPID_QUEUE_SIZE: "64"
    LOOPID_API_KEYS: /run/secrets/loopid_api_keys
    # Every connection comes from the proxy, which caps clients itself
    # (limit_conn in nginx.replicas.conf): no per-address cap here.
    LOOPID_MAX_CLIENT_CONNECTIONS: "0"
    # LOOPID_ALLOW_ANONYMOUS: "1"
  secrets:
    - loopid_api_keys
    - loopid_pgpass
  expose:
    - "8080"
  depends_on:
    postgres:
      condition: service_healthy
  restart: unless-stopped
  # SIGTERM lets running jobs finish (--drain-timeout, 20 s) before they are re-queued.
  stop_grace_period: 45s
  read_only: true
  tmpfs:
    - /tmp
    # The image's data volume, unused with the PostgreSQL store: a tmpfs
    # rather than an anonymous volume per replica.
    - /var/lib/loopid/data

services:
  postgres:
    build:
      context: ..
      dockerfile: docker/Dockerfile.postgres
    image: loopid-postgres:latest
    secrets:
      - loopid_pgpass
    volumes:
      - loopid-pg-data:/var/lib/postgresql/data
    expose:
      - "5432"
    healthcheck:
      test: ["CMD", "/usr/lib/postgresql/15/bin/pg_isready", "-q", "-h", "127.0.0.1", "-p", "5432", "-U", "loopid", "-d", "loopid"]
      interval: 10s
      timeout: 5s
      start_period: 30s
      retries: 3
    restart: unless-stopped
    stop_grace_period: 30s

  loopid-1:
    <<: *loopid
  loopid-2:
    <<: *loopid
  loopid-3:
    <<: *loopid

  proxy:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: proxy
    image: loopid-proxy:latest
    volumes:
      - ./nginx.replicas.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      loopid-1:
        condition: service_healthy
      loopid-2:
        condition: service_healthy
      loopid-3:
        condition: service_healthy
    restart: unless-stopped

volumes:
  loopid-pg-data:

secrets:
  loopid_api_keys:
    file: ./api-keys
  loopid_pgpass:
    file: ./pgpass
