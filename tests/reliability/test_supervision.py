"""Process supervision (issue 21, item 7; decision 0021), against real ``bodycomp serve``
processes: the workers stop when their supervisor is killed (the port is free and a restart
serves), and SIGTERM lets an in-flight request finish within the grace period, cuts it at
the grace period otherwise, and the server has gone in bounded time either way.

Several workers need PostgreSQL (SQLite serves one process), so those cases run on the
server named by BODYCOMP_TEST_POSTGRES_URL; the one-process cases run on SQLite too.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import httpx
import pytest

from app.server import STOP_MARGIN_S
from tests.conftest import postgres_base_url
from tests.reliability import rawhttp
from tests.reliability.harness import Server, create_token, fresh_database
from tests.support import bearer, subject_payload

pytestmark = pytest.mark.slow

# (engine, workers): SQLite serves one process, PostgreSQL two workers under a supervisor
DEPLOYMENTS = [
    pytest.param("sqlite", 1, id="sqlite-1-worker"),
    pytest.param("postgres", 2, id="postgres-2-workers", marks=pytest.mark.postgres),
]
# the supervisor looks at its workers twice a second; a loaded machine adds more
SUPERVISOR_SLACK_S = 4.0


@pytest.fixture(scope="module")
def databases(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[str, str]]]:
    """Per engine, made on first use and shared by the module's tests: (URL, clinician token)."""
    workdir = tmp_path_factory.mktemp("supervision")
    with ExitStack() as stack:

        class Lazy(dict[str, tuple[str, str]]):
            def __missing__(self, engine: str) -> tuple[str, str]:
                url = stack.enter_context(fresh_database(engine, workdir))
                self[engine] = (url, create_token(url, workdir, "clinician", "dr-stop"))
                return self[engine]

        yield Lazy()


@contextmanager
def _deployment(
    databases: dict[str, tuple[str, str]], engine: str, workers: int, workdir: Path, grace_s: int
) -> Iterator[tuple[Server, str]]:
    """A started server on the engine's database, and a clinician token."""
    if engine == "postgres":
        postgres_base_url()  # skips, or fails when BODYCOMP_REQUIRE_POSTGRES=1
    url, token = databases[engine]
    server = Server(url, workdir, workers=workers, settings={"APP_SHUTDOWN_GRACE_S": str(grace_s)})
    server.start()
    try:
        yield server, token
    finally:
        server.stop()


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (the workers, and multiprocessing's helper)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                status = (entry / "status").read_text()
            except OSError:
                continue
            fields = dict(line.split(":\t", 1) for line in status.splitlines() if ":\t" in line)
            if fields.get("PPid", "").strip() == str(pid):
                found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((rawhttp.HOST, port))
        except OSError:
            return False
        return True


def _subject(server: Server, token: str) -> str:
    response = httpx.post(
        f"{server.base_url}/v1/subjects", json=subject_payload(), headers=bearer(token), timeout=30
    )
    assert response.status_code == 201, response.text
    subject_id: str = response.json()["id"]
    return subject_id


def _held_forecast(server: Server, token: str, subject_id: str) -> tuple[socket.socket, bytes]:
    """A connection whose forecast request is in the application (it asked for the body with
    100 Continue) and the body still to send: a request in flight for as long as the test
    holds it."""
    body = json.dumps({"days": 730}).encode()
    sock = rawhttp.connect(server.port, timeout_s=30)
    sock.sendall(
        rawhttp.head(
            "POST",
            f"/v1/subjects/{subject_id}/forecast",
            f"Authorization: Bearer {token}",
            "Content-Type: application/json",
            f"Content-Length: {len(body)}",
            "Expect: 100-continue",
        )
    )
    sock.settimeout(30)
    assert sock.recv(64).startswith(b"HTTP/1.1 100 "), "the request did not reach the app"
    return sock, body


@pytest.mark.postgres
def test_sigkill_of_the_supervisor_stops_its_workers_and_frees_the_port(
    databases: dict[str, tuple[str, str]], tmp_path: Path
) -> None:
    grace_s = 3
    with _deployment(databases, "postgres", 2, tmp_path, grace_s) as (server, _):
        assert server.process is not None
        workers = _children(server.process.pid)
        assert len(workers) >= 2, workers
        os.kill(server.process.pid, signal.SIGKILL)  # the supervisor alone, as an OOM kill
        server.process.wait(timeout=10)
        started = time.monotonic()
        limit = grace_s + STOP_MARGIN_S + SUPERVISOR_SLACK_S
        while time.monotonic() - started < limit and any(_alive(pid) for pid in workers):
            time.sleep(0.05)
        orphans = [pid for pid in workers if _alive(pid)]
        assert orphans == [], f"workers still running {limit:g} s after their supervisor died"
        assert _port_is_free(server.port)
        assert "the supervisor (pid" in server.log_text()
        server.start()  # the same port: no "Address already in use"
        assert httpx.get(f"{server.base_url}/readyz", timeout=10).status_code == 200


@pytest.mark.parametrize(("engine", "workers"), DEPLOYMENTS)
def test_sigterm_lets_an_in_flight_request_finish(
    databases: dict[str, tuple[str, str]], tmp_path: Path, engine: str, workers: int
) -> None:
    grace_s = 20
    with _deployment(databases, engine, workers, tmp_path, grace_s) as (server, token):
        assert server.process is not None
        sock, body = _held_forecast(server, token, _subject(server, token))
        with sock:
            signalled = time.monotonic()
            os.kill(server.process.pid, signal.SIGTERM)  # what docker stop sends to PID 1
            time.sleep(0.5)  # the server is shutting down, the request still open
            sock.sendall(body)
            reply = rawhttp.read_reply(sock, timeout_s=grace_s)
        assert reply.status == 200, reply
        assert len(reply.json()["weight_kg"]) == 731
        assert reply.headers.get("connection") == "close"  # no next request on it
        server.process.wait(timeout=grace_s + STOP_MARGIN_S + SUPERVISOR_SLACK_S)
        stopped_after = time.monotonic() - signalled
        assert stopped_after < grace_s, stopped_after  # it did not wait out the grace period
        assert _port_is_free(server.port)


@pytest.mark.parametrize(("engine", "workers"), DEPLOYMENTS)
def test_sigterm_cuts_requests_at_the_grace_period_and_stops_in_bounded_time(
    databases: dict[str, tuple[str, str]], tmp_path: Path, engine: str, workers: int
) -> None:
    grace_s = 1
    with _deployment(databases, engine, workers, tmp_path, grace_s) as (server, token):
        assert server.process is not None
        subject_id = _subject(server, token)
        # one request that never completes (its body is held back) and several forecasts
        # computing in the workers' threads when the signal arrives
        held, _ = _held_forecast(server, token, subject_id)
        computing = []
        for _ in range(4):
            sock, body = _held_forecast(server, token, subject_id)
            sock.sendall(body)
            computing.append(sock)
        replies: list[rawhttp.Reply] = []

        def read(sock: socket.socket) -> None:
            replies.append(rawhttp.read_reply(sock, timeout_s=30))

        readers = [threading.Thread(target=read, args=(sock,)) for sock in computing]
        with held:
            signalled = time.monotonic()
            os.kill(server.process.pid, signal.SIGTERM)
            for reader in readers:
                reader.start()
            cut = rawhttp.read_reply(held, timeout_s=grace_s + SUPERVISOR_SLACK_S + 5)
            server.process.wait(timeout=grace_s + STOP_MARGIN_S + SUPERVISOR_SLACK_S + 10)
            stopped_after = time.monotonic() - signalled
        for reader in readers:
            reader.join(timeout=30)
        for sock in computing:
            sock.close()
        # the request still open at the end of the grace period: 503, retry elsewhere
        assert cut.status == 503, cut
        assert cut.json()["type"] == "/problems/not-ready"
        assert cut.headers["retry-after"] == "1"
        assert grace_s - 0.1 <= cut.elapsed_s <= grace_s + SUPERVISOR_SLACK_S, cut.elapsed_s
        assert stopped_after <= grace_s + STOP_MARGIN_S + SUPERVISOR_SLACK_S, stopped_after
        # each forecast in the application was answered before the cut or at it
        assert sorted(r.status for r in replies if r.status != 200) == [503] * sum(
            r.status != 200 for r in replies
        ), replies
        assert len(replies) == 4
        time.sleep(0.2)
        assert _port_is_free(server.port)
        log = server.log_text().splitlines()
        mine = [line for line in log if cut.headers["x-request-id"] in line]
        assert len(mine) == 1, mine
        assert json.loads(mine[0])["status"] == 503
        forecasts = [
            line for line in log if '"path": "/v1/subjects/' in line and "forecast" in line
        ]
        assert len(forecasts) == 5, forecasts  # one line per request, cut or not
