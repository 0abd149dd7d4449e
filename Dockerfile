# The bodycomp API image: wheels built in one stage, a slim non-root runtime in the next.
#   docker build -t bodycomp .            (python:3.11-slim, what clinics get)
#   docker run -e DATABASE_URL=postgresql+psycopg://... -p 8000:8000 bodycomp
# BASE_IMAGE may be any Debian-like image with Python 3.11 and its venv module; CI builds on a
# local Debian bookworm base (see scripts/container-smoke), so nothing here assumes
# /usr/local/bin/python. Deployment guide: docs/deployment.md.
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS builder
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/build && /opt/build/bin/pip install --quiet --upgrade pip wheel
WORKDIR /src
# Dependencies first, from pyproject.toml alone with a stub package, so that this slow layer is
# reused until pyproject.toml changes.
COPY pyproject.toml README.md ./
RUN mkdir app && touch app/__init__.py \
    && /opt/build/bin/pip wheel --quiet . -w /wheels \
    && rm -rf app build /wheels/bodycomp-*.whl
# Then the project itself (no dependencies: they are all in /wheels already).
COPY app ./app
RUN /opt/build/bin/pip wheel --quiet --no-deps . -w /wheels

FROM ${BASE_IMAGE} AS runtime
# One BLAS/OpenMP thread per process: scale with uvicorn workers (WEB_CONCURRENCY) or replicas.
# The observer's compiled kernel is cached under /tmp (writable even with a read-only root, as
# compose runs it): the first worker of a container compiles it (~1.3 s), later ones load it.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONPATH=/srv/bodycomp \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    PORT=8000 \
    WEB_CONCURRENCY=1
RUN --mount=type=bind,from=builder,source=/wheels,target=/wheels \
    python3 -m venv /opt/venv \
    && /opt/venv/bin/pip install --quiet --no-index --find-links /wheels /wheels/*.whl \
    && /opt/venv/bin/pip uninstall --quiet --yes pip \
    && groupadd --system --gid 10001 bodycomp \
    && useradd --no-log-init --uid 10001 --gid bodycomp --home-dir /var/lib/bodycomp \
       --create-home --shell /usr/sbin/nologin bodycomp
# The installed wheel is not yet complete: app.db.migrations looks for alembic.ini and alembic/
# beside app/, and the wheel carries neither (nor app/dashboard's html and js). So the image
# runs app/ from /srv/bodycomp (PYTHONPATH puts it before site-packages) with the migrations
# beside it; the wheels supply the dependencies and the `bodycomp` command. Once the package
# ships its migrations and data files, drop PYTHONPATH and these four steps.
WORKDIR /srv/bodycomp
COPY alembic.ini ./
COPY alembic ./alembic
COPY app ./app
RUN python -m compileall -q /srv/bodycomp
# The working directory is the service user's own, so the default SQLite file can be written.
WORKDIR /var/lib/bodycomp
USER 10001:10001
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ.get('PORT', '8000'), timeout=4)"]
# exec: uvicorn becomes PID 1 and receives SIGTERM on `docker stop`.
# Migrations are a one-off step before start (`bodycomp migrate`, compose's migrate service):
# replicas starting together never race to migrate.
CMD ["/bin/sh", "-c", "exec bodycomp serve --no-migrate --host 0.0.0.0 --port \"${PORT}\" --workers \"${WEB_CONCURRENCY}\""]
