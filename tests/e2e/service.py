"""The service under test: ``bodycomp demo`` data in a temporary folder, ``bodycomp serve`` on a
free loopback port, stopped by its own process id."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

READY_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Service:
    base_url: str
    token: str
    subject_id: str
    log_path: Path

    def get(self, path: str) -> Any:
        """GET a JSON resource of the API with the demo clinician's token."""
        request = urllib.request.Request(
            self.base_url + path, headers={"Authorization": f"Bearer {self.token}"}
        )
        with urllib.request.urlopen(request, timeout=30) as response:
            return json.load(response)

    def patch(self, path: str, body: dict[str, Any]) -> Any:
        """PATCH a JSON resource of the API with the demo clinician's token."""
        return self._send("PATCH", path, body)

    def post(self, path: str, body: dict[str, Any]) -> Any:
        """POST JSON to the API with the demo clinician's token."""
        return self._send("POST", path, body)

    def _send(self, method: str, path: str, body: dict[str, Any]) -> Any:
        request = urllib.request.Request(
            self.base_url + path,
            data=json.dumps(body).encode(),
            method=method,
            headers={"Authorization": f"Bearer {self.token}", "Content-Type": "application/json"},
        )
        with urllib.request.urlopen(request, timeout=30) as response:
            return json.load(response)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _environment(folder: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("APP_")}
    env["DATABASE_URL"] = f"sqlite:///{folder / 'bodycomp.db'}"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _wait_ready(base_url: str, process: subprocess.Popen[bytes], log_path: Path) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the service exited early:\n{log_path.read_text()[-4000:]}")
        try:
            with urllib.request.urlopen(base_url + "/readyz", timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.3)
    raise RuntimeError(f"the service was not ready in {READY_TIMEOUT_S:.0f} s")


@contextmanager
def running_service(folder: Path) -> Iterator[Service]:
    """Create the demo data in ``folder``, serve it, and stop the server on exit."""
    env = _environment(folder)
    command = [sys.executable, "-m", "app.cli"]
    demo = subprocess.run(
        [*command, "demo"], cwd=folder, env=env, capture_output=True, text=True, check=True
    )
    token = demo.stdout.strip().splitlines()[-1]
    subject_id = demo.stderr.split("demo subject ", 1)[1].split()[0]
    port = free_port()
    base_url = f"http://127.0.0.1:{port}"
    log_path = folder / "serve.log"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [*command, "serve", "--host", "127.0.0.1", "--port", str(port)],
            cwd=folder,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            _wait_ready(base_url, process, log_path)
            yield Service(base_url, token, subject_id, log_path)
        finally:
            process.terminate()
            try:
                process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=15)
