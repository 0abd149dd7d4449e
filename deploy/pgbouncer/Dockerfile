# The connection pooler between the API replicas and PostgreSQL (docker-compose.yml's pooler
# service): PgBouncer from Debian's packages in transaction mode, deploy/pgbouncer/pgbouncer.ini.
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends pgbouncer \
    && rm -rf /var/lib/apt/lists/*
COPY pgbouncer.ini run /etc/pgbouncer/bodycomp/
USER postgres
EXPOSE 6432
# SIGINT: PgBouncer's safe shutdown, which waits for transactions in progress
STOPSIGNAL SIGINT
CMD ["/etc/pgbouncer/bodycomp/run"]
