"""The connection pooler of the documented deployment (deploy/pgbouncer, as compose runs it) as a
process on this machine: PgBouncer in transaction mode on a free loopback port, in front of the
PostgreSQL of ``BODYCOMP_TEST_POSTGRES_URL``.

The tests that use it skip when the ``pgbouncer`` binary is missing, unless
BODYCOMP_REQUIRE_POOLER=1 (``.ci/run`` sets it and installs the package): then they fail.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

from sqlalchemy.engine import make_url

from tests.reliability.harness import HOST, ROOT, free_port, postgres_base_url

RUN = ROOT / "deploy" / "pgbouncer" / "run"
REQUIRE_POOLER_ENV = "BODYCOMP_REQUIRE_POOLER"
START_TIMEOUT_S = 20.0
MISSING = (
    "the pooler tests need pgbouncer (apt-get install pgbouncer), the pooler the documented "
    "deployment puts in front of PostgreSQL"
)


def pgbouncer_available() -> bool:
    return shutil.which("pgbouncer") is not None or Path("/usr/sbin/pgbouncer").exists()


def require_pgbouncer() -> None:
    """A skip without ``pgbouncer`` (a failure when BODYCOMP_REQUIRE_POOLER=1)."""
    import pytest

    if pgbouncer_available():
        return
    if os.environ.get(REQUIRE_POOLER_ENV) == "1":
        pytest.fail(f"{MISSING}; {REQUIRE_POOLER_ENV}=1 makes its absence a failure")
    pytest.skip(MISSING)


class Pooler:
    """PgBouncer started by ``deploy/pgbouncer/run`` (the image's command) with trust
    authentication on loopback, forwarding every database of the test server."""

    def __init__(self, workdir: Path, pool_size: int | None = None) -> None:
        base = make_url(postgres_base_url())
        self.server = f"{base.host or HOST}:{base.port or 5432}"
        self.user = base.username or "postgres"
        self.port = free_port()
        self.pool_size = pool_size
        self.workdir = workdir
        self.log_path = workdir / f"pooler-{self.port}.log"
        self.process: subprocess.Popen[bytes] | None = None

    def url(self, database_url: str) -> str:
        """``database_url`` (on the test server) reached through this pooler instead."""
        return (
            make_url(database_url)
            .set(host=HOST, port=self.port)
            .render_as_string(hide_password=False)
        )

    def start(self) -> None:
        env = {
            **os.environ,
            "BODYCOMP_POOLER_LISTEN": f"{HOST}:{self.port}",
            "BODYCOMP_POOLER_SERVER": self.server,
            "BODYCOMP_POOLER_AUTH": "trust",
            "POSTGRES_USER": self.user,
            "TMPDIR": str(self.workdir),
        }
        if self.pool_size is not None:
            env["BODYCOMP_POOLER_POOL_SIZE"] = str(self.pool_size)
        os.chmod(self.workdir, 0o755)  # run as root, PgBouncer reads its files as postgres
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                [str(RUN)], env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"the pooler exited early:\n{self.log_text()}")
            try:
                with socket.create_connection((HOST, self.port), timeout=1.0):
                    return
            except OSError:
                time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"the pooler was not listening in {START_TIMEOUT_S:g} s")

    def stop(self) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        os.killpg(self.process.pid, signal.SIGTERM)
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait(timeout=10)

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def __enter__(self) -> Pooler:
        self.start()
        return self

    def __exit__(self, *_: Any) -> None:
        self.stop()
