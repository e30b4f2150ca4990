# loopid-server image: Debian bookworm packages only, built with the same
# script CI and developers run (scripts/container-build.sh).
#
#   docker build -f docker/Dockerfile -t loopid .
#   docker run -p 8080:8080 -v loopid-data:/var/lib/loopid/data loopid

FROM debian:bookworm AS build
COPY docker/packages-build.txt /src/docker/packages-build.txt
COPY scripts/container-build.sh /src/scripts/container-build.sh
RUN /src/scripts/container-build.sh deps build
COPY . /src
RUN BUILD_DIR=/build /src/scripts/container-build.sh build \
 && BUILD_DIR=/build /src/scripts/container-build.sh install /out \
 && BUILD_DIR=/build /src/scripts/container-build.sh smoke /out

FROM debian:bookworm-slim AS runtime
COPY docker/packages-runtime.txt /src/docker/packages-runtime.txt
COPY scripts/container-build.sh /src/scripts/container-build.sh
RUN /src/scripts/container-build.sh deps runtime && rm -rf /src \
 && useradd --system --uid 10001 --user-group --home-dir /var/lib/loopid --create-home --shell /usr/sbin/nologin loopid \
 && install -d -o loopid -g loopid /var/lib/loopid/data
COPY --from=build /out/bin/ /usr/local/bin/
USER loopid:loopid
WORKDIR /var/lib/loopid
ENV LOOPID_LISTEN=0.0.0.0:8080 \
    LOOPID_STORE=sqlite:/var/lib/loopid/data/loopid.db
VOLUME ["/var/lib/loopid/data"]
EXPOSE 8080
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=15s --timeout=5s --start-period=10s --retries=3 \
  CMD ["loopid-server", "--check", "http://127.0.0.1:8080/livez"]
ENTRYPOINT ["loopid-server"]

# The reverse proxy of docker/compose.yaml (body-size and timeout limits in
# front of cpp-httplib), also from Debian packages.
FROM debian:bookworm-slim AS proxy
RUN apt-get update && apt-get install -y --no-install-recommends nginx-light \
 && rm -rf /var/lib/apt/lists/* && rm -f /etc/nginx/sites-enabled/default
COPY docker/nginx.conf /etc/nginx/nginx.conf
EXPOSE 8080
STOPSIGNAL SIGQUIT
CMD ["nginx", "-g", "daemon off;"]
