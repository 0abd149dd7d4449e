# PostgreSQL, a one-shot migration, PgBouncer in transaction mode in front of the database, two
# API replicas that reach it through PgBouncer, and HAProxy in front of them (the only
# published port: the proxy bounds what uvicorn does not and balances the replicas, decisions
# 0035 and 0037). Configuration comes from .env beside this file:
#   cp .env.example .env    # then set POSTGRES_PASSWORD (and anything else) in .env
#   docker compose up -d --build
# The guide, including the first token and upgrades: docs/deployment.md.
name: bodycomp

x-app: &app
  build:
    context: .
  image: ${BODYCOMP_IMAGE:-bodycomp:latest}
  env_file: .env
  # The service writes nothing but temporary files.
  read_only: true
  tmpfs:
    - /tmp
  environment:
    # The db service below, reached with the POSTGRES_* values of .env (this wins over a
    # DATABASE_URL in .env, which is for running the image without compose).
    DATABASE_URL: postgresql+psycopg://${POSTGRES_USER:-bodycomp}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@db:5432/${POSTGRES_DB:-bodycomp}
    # PostgreSQL serves several workers (and replicas behind a load balancer): the API runs 2
    WEB_CONCURRENCY: ${WEB_CONCURRENCY:-2}

# One API replica: through the pooler, behind the proxy. Add one as api3 (and a server line in
# deploy/haproxy/haproxy.cfg through BODYCOMP_UPSTREAM3) to run three.
x-api: &api
  <<: *app
  restart: unless-stopped
  environment:
    # PgBouncer (transaction mode): psycopg prepares no statement on the server, and the
    # timeouts go with each transaction (APP_DATABASE_POOLER)
    DATABASE_URL: postgresql+psycopg://${POSTGRES_USER:-bodycomp}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@pooler:6432/${POSTGRES_DB:-bodycomp}
    APP_DATABASE_POOLER: transaction
    WEB_CONCURRENCY: ${WEB_CONCURRENCY:-2}
  # SIGTERM, then SIGKILL after this: longer than the grace period in-flight requests get
  # (APP_SHUTDOWN_GRACE_S, 20 s) plus the 5 s within which bodycomp serve has then exited
  stop_signal: SIGTERM
  stop_grace_period: 30s
  depends_on:
    db:
      condition: service_healthy
    migrate:
      condition: service_completed_successfully
    pooler:
      condition: service_started
  # reached through the proxy only: no published port
  expose:
    - "8000"

services:
  db:
    image: ${POSTGRES_IMAGE:-postgres:16}
    restart: unless-stopped
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-bodycomp}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
      POSTGRES_DB: ${POSTGRES_DB:-bodycomp}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U \"$${POSTGRES_USER}\" -d \"$${POSTGRES_DB}\""]
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 10s

  migrate:
    <<: *app
    command: ["bodycomp", "migrate"]
    restart: "no"
    depends_on:
      db:
        condition: service_healthy

  # between the replicas and db (migrate connects to db directly: a migration is one session)
  pooler:
    build:
      context: deploy/pgbouncer
    image: ${BODYCOMP_POOLER_IMAGE:-bodycomp-pooler:latest}
    restart: unless-stopped
    read_only: true
    tmpfs:
      - /tmp
    environment:
      BODYCOMP_POOLER_LISTEN: "*:6432"
      BODYCOMP_POOLER_SERVER: "db:5432"
      POSTGRES_USER: ${POSTGRES_USER:-bodycomp}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
    # SIGINT: PgBouncer's safe shutdown, after the transactions in progress
    stop_signal: SIGINT
    stop_grace_period: 35s
    depends_on:
      db:
        condition: service_healthy
    expose:
      - "6432"

  api1: *api
  api2: *api

  proxy:
    build:
      context: deploy/haproxy
    image: ${BODYCOMP_PROXY_IMAGE:-bodycomp-proxy:latest}
    restart: unless-stopped
    read_only: true
    environment:
      BODYCOMP_PROXY_BIND: ":8080"
      # one server line per replica, each checked on /readyz
      BODYCOMP_UPSTREAM: "api1:8000"
      BODYCOMP_UPSTREAM2: "api2:8000"
    # SIGUSR1: HAProxy's soft stop, which lets requests in progress finish
    stop_signal: SIGUSR1
    stop_grace_period: 35s
    depends_on:
      api1:
        condition: service_started
      api2:
        condition: service_started
    # its own health check of the API's /readyz (haproxy.cfg) decides whether it forwards
    ports:
      - "${BODYCOMP_BIND:-127.0.0.1}:${BODYCOMP_HTTP_PORT:-8000}:8080"

volumes:
  pgdata:
