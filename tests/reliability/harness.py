"""Real servers for the reliability checks: a fresh database per run, ``bodycomp serve`` in
its own process group on a free loopback port, tokens from ``bodycomp create-token``.

Used by the scripts (``scripts/concurrency``, ``scripts/crash-test``, ``scripts/fuzz``) and
by the tests in this folder. Traffic goes to 127.0.0.1 only; every wait is bounded.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import Engine, create_engine, text
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parents[2]
HOST = "127.0.0.1"
POSTGRES_URL_ENV = "BODYCOMP_TEST_POSTGRES_URL"
DEFAULT_POSTGRES_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
START_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 20.0
KEEP_LOGS_ENV = "BODYCOMP_KEEP_SERVER_LOGS"  # a folder: server logs are copied there on stop


def bodycomp_command() -> str:
    """The ``bodycomp`` entry point of the running interpreter's environment."""
    beside = Path(sys.executable).with_name("bodycomp")
    if beside.exists():
        return str(beside)
    found = shutil.which("bodycomp")
    if found is None:
        raise RuntimeError("the bodycomp command is not installed (pip install -e .)")
    return found


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((HOST, 0))
        port: int = probe.getsockname()[1]
        return port


def postgres_base_url() -> str:
    return os.environ.get(POSTGRES_URL_ENV, "").strip() or DEFAULT_POSTGRES_URL


@contextmanager
def fresh_database(engine: str, workdir: Path) -> Iterator[str]:
    """The URL of a new, empty database: a SQLite file in ``workdir``, or a PostgreSQL
    database created on the server of ``BODYCOMP_TEST_POSTGRES_URL`` and dropped on exit."""
    if engine == "sqlite":
        yield f"sqlite:///{workdir / 'bodycomp.db'}"
        return
    if engine != "postgres":
        raise ValueError(f"engine must be sqlite or postgres, got {engine!r}")
    base = make_url(postgres_base_url())
    name = f"bc_rel_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
        try:
            yield base.set(database=name).render_as_string(hide_password=False)
        finally:
            with admin.connect() as connection:
                connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


@contextmanager
def direct_engine(database_url: str) -> Iterator[Engine]:
    """An engine on the service's database, for checks that read behind the API."""
    from app.db.session import build_engine

    engine = build_engine(database_url)
    try:
        yield engine
    finally:
        engine.dispose()


def _env(database_url: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("APP_")}
    env.update(DATABASE_URL=database_url, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    env.update(MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    return env


def create_token(database_url: str, workdir: Path, role: str, name: str) -> str:
    """A new token from ``bodycomp create-token`` (it migrates the database first)."""
    result = subprocess.run(
        [bodycomp_command(), "create-token", "--role", role, "--name", name],
        cwd=workdir,
        env=_env(database_url),
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return result.stdout.strip().splitlines()[-1]


class Server:
    """``bodycomp serve --workers N`` in its own process group; ``kill()`` is SIGKILL to the
    whole group (the uvicorn supervisor and its workers), ``stop()`` a clean SIGTERM."""

    def __init__(
        self,
        database_url: str,
        workdir: Path,
        *,
        workers: int = 1,
        settings: dict[str, str] | None = None,
    ) -> None:
        self.database_url = database_url
        self.workdir = workdir
        self.workers = workers
        self.settings = settings or {}  # APP_* variables for the server (none are inherited)
        self.port = free_port()
        self.log_path = workdir / f"server-{self.port}.log"
        self.process: subprocess.Popen[bytes] | None = None
        self.starts = 0

    @property
    def base_url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def start(self) -> None:
        command = [bodycomp_command(), "serve", "--host", HOST, "--port", str(self.port)]
        command += ["--workers", str(self.workers)]
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                command,
                cwd=self.workdir,
                env={**_env(self.database_url), **self.settings},
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.starts += 1
        self._wait_ready()

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        with httpx.Client(base_url=self.base_url, timeout=2.0) as client:
            while time.monotonic() < deadline:
                if self.process is not None and self.process.poll() is not None:
                    raise RuntimeError(f"the server exited early:\n{self.log_tail()}")
                try:
                    if client.get("/readyz").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.1)
        self.kill()
        raise RuntimeError(f"the server was not ready in {START_TIMEOUT_S:g} s:\n{self.log_tail()}")

    def _signal(self, sig: signal.Signals) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        with suppress(ProcessLookupError):
            os.killpg(self.process.pid, sig)  # the group we created with start_new_session

    def kill(self) -> None:
        """SIGKILL the supervisor and every worker at once, as a crash would."""
        if self.process is None:
            return
        self._signal(signal.SIGKILL)
        self.process.wait(timeout=STOP_TIMEOUT_S)
        self._reap_group()

    def stop(self) -> None:
        if self.process is None:
            return
        self._signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._signal(signal.SIGKILL)
            self.process.wait(timeout=STOP_TIMEOUT_S)
        self._reap_group()
        keep = os.environ.get(KEEP_LOGS_ENV)
        if keep and self.log_path.exists():
            Path(keep).mkdir(parents=True, exist_ok=True)
            shutil.copy(self.log_path, Path(keep) / f"{self.workdir.name}-{self.log_path.name}")

    def _reap_group(self) -> None:
        """Wait (bounded) until no process of the group is left, so the port is free."""
        assert self.process is not None
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                os.killpg(self.process.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.05)
        with suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def access_lines(self) -> int:
        """How many structured (JSON) access-log lines the server wrote."""
        return sum('"event": "request"' in line for line in self.log_text().splitlines())

    def secrets_in_log(self) -> int:
        """How many log lines hold a bearer-token secret (they must hold none)."""
        from app.services.auth import TOKEN_PREFIX

        return sum(TOKEN_PREFIX in line for line in self.log_text().splitlines())

    def log_tail(self, lines: int = 40) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])

    def server_errors(self) -> list[str]:
        """What the server logged as failing: 5xx access lines, uvicorn's ERROR lines, and
        the exception line that ends each traceback."""
        found: list[str] = []
        in_traceback = False
        for line in self.log_text().splitlines():
            if line.startswith("Traceback"):
                in_traceback = True
            elif in_traceback and line and not line.startswith((" ", "\t")):
                if not line.startswith(("The above exception", "During handling")):
                    found.append(line)
                    in_traceback = False
            elif '"status": 5' in line or line.startswith("ERROR"):
                found.append(line)
        return found

    def __enter__(self) -> Server:
        self.start()
        return self

    def __exit__(self, *_: Any) -> None:
        self.stop()


class Deployment:
    """The servers of one engine as it is deployed: SQLite, the embedded default, is one
    process with one worker; PostgreSQL is two separate ``bodycomp serve`` processes on two
    ports, as two hosts behind a load balancer would be. Clients spread over ``base_urls``."""

    def __init__(
        self, database_url: str, workdir: Path, settings: dict[str, str] | None = None
    ) -> None:
        self.database_url = database_url
        hosts = 1 if database_url.startswith("sqlite") else 2
        self.servers = [Server(database_url, workdir, settings=settings) for _ in range(hosts)]

    @property
    def base_urls(self) -> list[str]:
        return [server.base_url for server in self.servers]

    @property
    def base_url(self) -> str:
        return self.servers[0].base_url

    def start(self) -> None:
        for server in self.servers:
            server.start()

    def kill(self) -> None:
        """SIGKILL every server at once, as a crash (or a power cut) would."""
        for server in self.servers:
            server._signal(signal.SIGKILL)
        for server in self.servers:
            server.kill()

    def stop(self) -> None:
        for server in self.servers:
            server.stop()

    def access_lines(self) -> int:
        return sum(server.access_lines() for server in self.servers)

    def secrets_in_log(self) -> int:
        return sum(server.secrets_in_log() for server in self.servers)

    def server_errors(self) -> list[str]:
        return [line for server in self.servers for line in server.server_errors()]

    def describe(self) -> str:
        ports = ", ".join(str(server.port) for server in self.servers)
        return f"{len(self.servers)} x bodycomp serve (ports {ports})"

    def __enter__(self) -> Deployment:
        self.start()
        return self

    def __exit__(self, *_: Any) -> None:
        self.stop()


def say(text: str) -> None:
    """A line of a script's report, flushed at once (CI logs interleave)."""
    sys.stdout.write(text.rstrip("\n") + "\n")
    sys.stdout.flush()


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}
