# The bodycomp API image: the venv built in one stage, copied into a slim non-root runtime.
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
# The service's venv is made here and copied whole into the runtime stage (same base image, so
# the same interpreter path). Dependencies first, from the lock alone, so that this slow layer is
# reused until requirements.lock changes; pip checks every file against the lock's hashes.
WORKDIR /src
COPY requirements.lock ./
RUN python3 -m venv /opt/venv \
    && /opt/venv/bin/pip install --quiet -r requirements.lock \
    && rm requirements.lock
# Then the project itself, as a wheel (which carries the migrations and the dashboard), with no
# dependencies: they are all installed already.
COPY pyproject.toml README.md ./
COPY alembic ./alembic
COPY app ./app
# Then what the service never runs leaves: the packages' own test suites (70 MB, numba's,
# numpy's, scipy's) and pip and setuptools. (Stripping the shared libraries would save 80 MB
# more but breaks the ones auditwheel patched: numpy's OpenBLAS no longer loads.)
# Also the C sources and headers wheels carry for building against them (numpy's, scipy's) and
# the FHIR STU3 and R5 models (the service speaks R4 through fhir.resources' R4B models, which
# import nothing from the R5 modules at the package's top; decision 0024), and cvxpy's
# differentiation engine for its nonlinear solvers (sparsediffpy, 40 MB with its own OpenBLAS),
# which only those solvers import: the allocator solves a QP with Clarabel (decision 0017).
RUN /opt/venv/bin/pip install --quiet --no-deps . \
    && rm -rf /opt/venv/lib/python3.11/site-packages/sparsediffpy \
       /opt/venv/lib/python3.11/site-packages/sparsediffpy.libs \
    && find /opt/venv/lib -depth -type d -name tests -exec rm -rf {} + \
    && find /opt/venv/lib \( -name '*.h' -o -name '*.c' -o -name '*.cpp' -o -name '*.pyx' \
       -o -name '*.pxd' \) -type f -delete \
    && rm -rf /opt/venv/lib/python3.11/site-packages/fhir/resources/STU3 \
       /opt/venv/lib/python3.11/site-packages/fhir/resources/__pycache__ \
    && find /opt/venv/lib/python3.11/site-packages/fhir/resources -maxdepth 1 -name '*.py' \
       ! -name '__init__.py' -delete \
    && /opt/venv/bin/pip uninstall --quiet --yes pip setuptools
# The runtime's whole root file system: the interpreter, the venv, a shell, and the shared
# libraries they load, nothing more (no package manager, no pip, no compiler).
COPY scripts/image-rootfs.py /tmp/
RUN /opt/venv/bin/python /tmp/image-rootfs.py /rootfs \
    && mkdir -p /home-of/bodycomp && chown 10001:10001 /home-of/bodycomp

FROM scratch AS runtime
# One BLAS/OpenMP thread per process: scale with uvicorn workers (WEB_CONCURRENCY) or replicas.
# The observer's compiled kernel is cached under /tmp (writable even with a read-only root, as
# compose runs it): the first worker of a container compiles it (~1.3 s), later ones load it.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    PORT=8000 \
    WEB_CONCURRENCY=1
# COPY --from, not a RUN with the builder's files bind-mounted: a cached RUN layer may be reused
# after the stage it mounted was rebuilt or pruned, which left an image without the package.
COPY --from=builder /rootfs /
COPY --from=builder --chown=10001:10001 /home-of/bodycomp /var/lib/bodycomp
# The working directory is the service user's own, so the default SQLite file can be written.
WORKDIR /var/lib/bodycomp
USER 10001:10001
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ.get('PORT', '8000'), timeout=4)"]
# exec: `bodycomp serve` becomes PID 1 and receives SIGTERM on `docker stop`: in-flight requests
# get APP_SHUTDOWN_GRACE_S (20 s), one still open then is answered 503, and the process has gone
# 5 s later at the latest, so give `docker stop --time 30` (compose sets stop_grace_period).
# serve also sets uvicorn's limits (APP_MAX_HEADER_BYTES, APP_KEEP_ALIVE_S, APP_BODY_TIMEOUT_S,
# APP_MAX_CONNECTIONS per worker) and writes one JSON access line per request (decisions 0021
# and 0035): run it, not uvicorn directly, and behind deploy/haproxy off a trusted network.
# Migrations are a one-off step before start (`bodycomp migrate`, compose's migrate service):
# replicas starting together never race to migrate.
STOPSIGNAL SIGTERM
CMD ["/bin/sh", "-c", "exec bodycomp serve --no-migrate --host 0.0.0.0 --port \"${PORT}\" --workers \"${WEB_CONCURRENCY}\""]
