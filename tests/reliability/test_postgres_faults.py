"""PostgreSQL faults: a database gone silent answers 503 in bounded time, and a backend
terminated in the middle of a request never costs that request its response.

The silent database is real: the app reaches PostgreSQL through a small TCP forwarder on a
loopback port, and the forwarder's packets are then dropped by the kernel (an ``iptables`` rule
on ``lo`` for that port alone, removed afterwards), so nothing is acknowledged, as behind a
network blackhole. That needs root; elsewhere the test skips, and in CI
(BODYCOMP_REQUIRE_POSTGRES=1) it fails.
"""

from __future__ import annotations

import os
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, suppress

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from app.db.migrations import upgrade_head
from app.main import create_app
from app.services import auth
from app.settings import Settings
from tests.conftest import REQUIRE_POSTGRES_ENV, fresh_postgres_schema, postgres_base_url
from tests.support import assert_problem, bearer, subject_payload, today

pytestmark = pytest.mark.postgres
RULE_COMMENT = "bodycomp-test-blackhole"


class Forwarder:
    """Forwards connections from a free loopback port to ``target`` (one thread per way)."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port: int = self.listener.getsockname()[1]
        self.sockets: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(self.target)
            self.sockets += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(source: socket.socket, sink: socket.socket) -> None:
        with suppress(OSError):
            while data := source.recv(65536):
                sink.sendall(data)
        with suppress(OSError):
            sink.shutdown(socket.SHUT_WR)

    def close(self) -> None:
        self.listener.close()
        for s in self.sockets:
            with suppress(OSError):
                s.close()


def _iptables(action: str, port: int) -> None:
    for direction in ("--dport", "--sport"):
        subprocess.run(
            ["iptables", "-w", action, "INPUT", "-i", "lo", "-p", "tcp", direction, str(port),
             "-m", "comment", "--comment", RULE_COMMENT, "-j", "DROP"],
            check=True, capture_output=True, timeout=30,
        )  # fmt: skip


@contextmanager
def blackholed(port: int) -> Iterator[None]:
    """Every packet to or from ``port`` on loopback is dropped while the block runs."""
    _iptables("-I", port)
    try:
        yield
    finally:
        _iptables("-D", port)


def _require_blackhole() -> None:
    try:
        allowed = os.geteuid() == 0 and subprocess.run(
            ["iptables", "-w", "-S", "INPUT"], capture_output=True, timeout=30, check=False
        ).returncode == 0  # fmt: skip
    except FileNotFoundError:
        allowed = False
    if not allowed:
        reason = "dropping packets on loopback needs root and iptables"
        if os.environ.get(REQUIRE_POSTGRES_ENV) == "1":
            pytest.fail(f"{REQUIRE_POSTGRES_ENV}=1 but {reason}")
        pytest.skip(reason)


@pytest.fixture
def through_forwarder() -> Iterator[tuple[TestClient, str, int, str]]:
    """The app on a fresh schema reached through a :class:`Forwarder`: the client, a
    clinician's token, the forwarder's port and the backends' application name."""
    base = postgres_base_url()
    with fresh_postgres_schema(base) as direct:
        upgrade_head(direct)
        url = make_url(direct)
        forwarder = Forwarder((url.host or "127.0.0.1", url.port or 5432))
        name = f"bc-fault-{uuid.uuid4().hex[:8]}"
        query = {**url.query, "application_name": name}
        proxied = url.set(host="127.0.0.1", port=forwarder.port, query=query)
        settings = Settings(database_url=proxied.render_as_string(hide_password=False))
        try:
            app = create_app(settings)
            with TestClient(app, raise_server_exceptions=False) as client:
                with app.state.sessionmaker() as session:
                    _, token = auth.create_token(session, "clinician", "dr-fault")
                yield client, token, forwarder.port, name
        finally:
            forwarder.close()


def test_a_silent_database_is_503_within_10_s_and_readyz_within_3_s(
    through_forwarder: tuple[TestClient, str, int, str],
) -> None:
    _require_blackhole()
    client, token, port, _ = through_forwarder
    created = client.post("/v1/subjects", json=subject_payload(), headers=bearer(token))
    assert created.status_code == 201, created.text
    day = f"/v1/subjects/{created.json()['id']}/days/{today().isoformat()}"
    assert client.put(day, json={"weight_kg": 99.0}, headers=bearer(token)).status_code == 200
    with blackholed(port):
        started = time.monotonic()
        ready = client.get("/readyz")
        ready_s = time.monotonic() - started
        started = time.monotonic()
        write = client.put(day, json={"weight_kg": 98.8}, headers=bearer(token))
        write_s = time.monotonic() - started
    body = assert_problem(ready, 503, "/problems/not-ready")
    assert ready_s < 3.0, body
    assert_problem(write, 503, "/problems/not-ready")
    assert write_s < 10.0
    # the database answers again: so does the service, on fresh connections
    assert client.put(day, json={"weight_kg": 98.8}, headers=bearer(token)).status_code == 200


def test_a_backend_terminated_mid_request_still_answers(
    through_forwarder: tuple[TestClient, str, int, str],
) -> None:
    """The forecast reads, then computes for a while with its read transaction open; its
    backend is terminated meanwhile, so closing the session afterwards fails. The answer is
    whole all the same, and the next request gets a fresh connection."""
    client, token, _, name = through_forwarder
    created = client.post("/v1/subjects", json=subject_payload(), headers=bearer(token))
    assert created.status_code == 201, created.text
    url = f"/v1/subjects/{created.json()['id']}/forecast"
    admin = create_engine(postgres_base_url(), isolation_level="AUTOCOMMIT")
    terminate = text(
        "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
        "WHERE application_name = :name"
    )
    try:
        with ThreadPoolExecutor(1) as pool:
            running = pool.submit(client.post, url, json={"days": 730}, headers=bearer(token))
            time.sleep(0.3)
            with admin.connect() as connection:
                killed = connection.execute(terminate, {"name": name}).scalar()
            response = running.result(timeout=60)
    finally:
        admin.dispose()
    assert killed, "no backend of the app was found to terminate"
    assert response.status_code == 200, response.text
    assert len(response.json()["weight_kg"]) == 731
    again = client.get(f"/v1/subjects/{created.json()['id']}", headers=bearer(token))
    assert again.status_code == 200, again.text
