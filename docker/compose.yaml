# One loopid node on its embedded SQLite store (a named volume), behind an
# nginx reverse proxy that enforces body-size and timeout limits.
#
# The image listens on 0.0.0.0 and so refuses to start without API keys:
# put one 'name:key' per line into docker/api-keys (chmod 600) first, or set
# LOOPID_ALLOW_ANONYMOUS: "1" below to run it open (a closed lab network).
#
#   docker compose -f docker/compose.yaml up --build
#   curl -H 'Content-Type: text/csv' --data-binary @run.csv 'http://127.0.0.1:8080/v1/jobs?method=ocid'

services:
  loopid:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: runtime
    image: loopid:latest
    environment:
      LOOPID_WORKERS: "2"
      LOOPID_MAX_UPLOAD_MB: "256"
      LOOPID_QUEUE_SIZE: "64"
      LOOPID_API_KEYS: /run/secrets/loopid_api_keys
      # Every connection comes from the proxy, which caps clients itself
      # (limit_conn in nginx.conf): no per-address cap here.
      LOOPID_MAX_CLIENT_CONNECTIONS: "0"
      # LOOPID_ALLOW_ANONYMOUS: "1"
    secrets:
      - loopid_api_keys
    volumes:
      - loopid-data:/var/lib/loopid/data
    expose:
      - "8080"
    restart: unless-stopped
    # SIGTERM lets running jobs finish (--drain-timeout, 20 s) before they are re-queued.
    stop_grace_period: 45s
    read_only: true
    tmpfs:
      - /tmp

  proxy:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: proxy
    image: loopid-proxy:latest
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      loopid:
        condition: service_healthy
    restart: unless-stopped

volumes:
  loopid-data:

secrets:
  loopid_api_keys:
    file: ./api-keys
