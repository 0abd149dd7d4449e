"""The proxy of the documented deployment (deploy/haproxy/haproxy.cfg, as compose runs it) as a
process on this machine, in front of a ``bodycomp serve`` on a loopback port.

The tests that use it skip when the ``haproxy`` binary is missing, unless
BODYCOMP_REQUIRE_PROXY=1 (``.ci/run`` sets it and installs the package): then they fail.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.reliability.harness import HOST, ROOT, free_port

CONFIG = ROOT / "deploy" / "haproxy" / "haproxy.cfg"
REQUIRE_PROXY_ENV = "BODYCOMP_REQUIRE_PROXY"
START_TIMEOUT_S = 30.0
# the servers haproxy.cfg defines, one variable each
UPSTREAM_ENV = ("BODYCOMP_UPSTREAM", "BODYCOMP_UPSTREAM2", "BODYCOMP_UPSTREAM3")


def haproxy_command() -> str:
    """The ``haproxy`` binary, or a skip (a failure when BODYCOMP_REQUIRE_PROXY=1)."""
    found = shutil.which("haproxy") or next(
        (p for p in ("/usr/sbin/haproxy", "/usr/local/sbin/haproxy") if Path(p).exists()), None
    )
    if found is None:
        reason = (
            "the proxy tests need haproxy (apt-get install haproxy), the proxy the documented "
            "deployment puts in front of bodycomp serve"
        )
        if os.environ.get(REQUIRE_PROXY_ENV) == "1":
            pytest.fail(f"{reason}; {REQUIRE_PROXY_ENV}=1 makes its absence a failure")
        pytest.skip(reason)
    return found


class Proxy:
    """HAProxy with the repository's configuration, forwarding to ``upstream_port`` (a port, or
    up to three: one ``server`` line each, as replicas).

    ``head_timeout`` overrides ``timeout http-request`` (10 s in the file) through the
    variable the file reads, so a test need not wait 10 s; everything else is the file's."""

    def __init__(
        self,
        upstream_port: int | Sequence[int],
        workdir: Path,
        head_timeout: str | None = None,
    ):
        ports = [upstream_port] if isinstance(upstream_port, int) else list(upstream_port)
        if not 1 <= len(ports) <= len(UPSTREAM_ENV):
            raise ValueError(f"1 to {len(UPSTREAM_ENV)} upstream ports, got {len(ports)}")
        self.upstream_ports = ports
        self.port = free_port()
        self.log_path = workdir / f"proxy-{self.port}.log"
        self.head_timeout = head_timeout
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def base_url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def start(self) -> None:
        env = {k: v for k, v in os.environ.items() if k not in UPSTREAM_ENV}
        env["BODYCOMP_PROXY_BIND"] = f"{HOST}:{self.port}"
        for name, port in zip(UPSTREAM_ENV, self.upstream_ports, strict=False):
            env[name] = f"{HOST}:{port}"
        if self.head_timeout is not None:
            env["BODYCOMP_PROXY_HEAD_TIMEOUT"] = self.head_timeout
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                [haproxy_command(), "-db", "-f", str(CONFIG)],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.wait_ready()

    def wait_ready(self) -> None:
        """Until the proxy answers /readyz with 200: its health check found the server up."""
        deadline = time.monotonic() + START_TIMEOUT_S
        with httpx.Client(base_url=self.base_url, timeout=2.0) as client:
            while time.monotonic() < deadline:
                if self.process is not None and self.process.poll() is not None:
                    raise RuntimeError(f"the proxy exited early:\n{self.log_text()}")
                try:
                    if client.get("/readyz").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.2)
        raise RuntimeError(f"the proxy was not ready in {START_TIMEOUT_S:g} s:\n{self.log_text()}")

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

    def __enter__(self) -> Proxy:
        self.start()
        return self

    def __exit__(self, *_: Any) -> None:
        self.stop()
