"""A write request on SQLite reads its caller and subject before it takes the write slot, and
those reads run in the event loop (decision 0012): app/deps.py ``SessionRoute``, ``_read``;
app/db/session.py ``defer_write``, ``write_phase``."""

from __future__ import annotations

import asyncio
import fcntl
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from sqlalchemy import event, select
from sqlalchemy.orm import Session

from app import deps
from app.db import session as db_session_module
from app.db.models import ApiToken, Principal
from app.db.session import (
    LOCK_FILE_SUFFIX,
    build_engine,
    build_sessionmaker,
    defer_write,
    when_writing,
    write_engine,
    write_phase,
)
from app.deps import SessionRoute
from app.main import create_app
from app.settings import Settings
from tests.support import assert_problem, bearer, subject_payload, today

DAY = {"weight_kg": 80.1, "energy_intake_kcal": 2500, "activity_delta": 5}


def _subject(client: TestClient, token: str) -> str:
    response = client.post("/v1/subjects", json=subject_payload(), headers=bearer(token))
    assert response.status_code == 201, response.text
    return str(response.json()["id"])


class _HeldSlot:
    """The database's write slot held from outside the app, as another worker would hold it."""

    def __init__(self, db: Path) -> None:
        self.fd = os.open(str(db.resolve()) + LOCK_FILE_SUFFIX, os.O_RDWR | os.O_CREAT, 0o600)
        fcntl.flock(self.fd, fcntl.LOCK_EX)

    def release(self) -> None:
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


def test_a_write_is_authenticated_and_authorised_without_the_write_slot(
    served: tuple[TestClient, str, Path],
) -> None:
    client, token, db = served
    sid = _subject(client, token)
    day = today().isoformat()
    held = _HeldSlot(db)
    try:
        started = time.monotonic()
        bad_token = client.put(f"/v1/subjects/{sid}/days/{day}", json=DAY, headers=bearer("x"))
        unknown = client.put(
            f"/v1/subjects/{'0' * 8}-0000-4000-8000-{'0' * 12}/days/{day}",
            json=DAY,
            headers=bearer(token),
        )
        answered = time.monotonic() - started
        assert_problem(bad_token, 401, "/problems/unauthorized")
        assert_problem(unknown, 404, "/problems/not-found")
        assert answered < 2.0  # the slot's timeout is 30 s: neither waited for it

        # a write that gets past its dependencies waits for the slot, then lands
        result: dict[str, Any] = {}

        def put() -> None:
            result["response"] = client.put(
                f"/v1/subjects/{sid}/days/{day}", json=DAY, headers=bearer(token)
            )

        writer = threading.Thread(target=put)
        writer.start()
        writer.join(timeout=0.5)
        assert writer.is_alive(), "the write did not wait for the held slot"
    finally:
        held.release()
    writer.join(timeout=10)
    assert result["response"].status_code == 200, result["response"].text
    assert result["response"].json()["day"]["weight_kg"] == pytest.approx(80.1)


def test_the_token_use_is_recorded_in_the_write_transaction(
    served: tuple[TestClient, str, Path],
) -> None:
    client, token, db = served
    sid = _subject(client, token)
    engine = build_engine(f"sqlite:///{db}")
    try:
        with build_sessionmaker(engine)() as session:
            session.query(ApiToken).update({ApiToken.last_used_at: None})
            session.commit()
        reply = client.get(f"/v1/subjects/{sid}", headers=bearer(token))
        assert reply.status_code == 200
        with build_sessionmaker(engine)() as session:  # a read does not record it
            assert session.scalars(select(ApiToken.last_used_at)).one() is None
        response = client.put(
            f"/v1/subjects/{sid}/days/{today().isoformat()}", json=DAY, headers=bearer(token)
        )
        assert response.status_code == 200, response.text
        with build_sessionmaker(engine)() as session:
            assert session.scalars(select(ApiToken.last_used_at)).one() is not None
    finally:
        engine.dispose()


def test_sqlite_dependencies_read_in_the_event_loop_and_the_endpoint_in_a_thread(
    served: tuple[TestClient, str, Path],
) -> None:
    client, token, _ = served
    sid = _subject(client, token)
    engine = client.app.state.engine  # type: ignore[attr-defined]
    threads: list[tuple[str, str]] = []

    def record(_c: Any, _cur: Any, statement: str, *_: Any) -> None:
        threads.append((statement.split()[0], threading.current_thread().name))

    event.listen(engine, "before_cursor_execute", record)
    try:
        response = client.put(
            f"/v1/subjects/{sid}/days/{today().isoformat()}", json=DAY, headers=bearer(token)
        )
    finally:
        event.remove(engine, "before_cursor_execute", record)
    assert response.status_code == 200, response.text
    workers = {name for name in {t for _, t in threads} if name.startswith("AnyIO worker")}
    selects = [t for s, t in threads if s == "SELECT"]
    writes = [t for s, t in threads if s in ("INSERT", "UPDATE")]
    # the token and the subject: read where the event loop runs, not in a worker thread
    assert len(selects) >= 2
    assert selects[0] not in workers
    assert selects[1] not in workers
    assert writes
    assert set(writes) <= workers  # the use case runs in a worker thread


def test_a_write_that_does_not_commit_ends_its_transaction_inside_the_write_slot(
    served: tuple[TestClient, str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """An idempotent replay answers without committing: its write transaction is rolled back
    before the slot is given back, so the next writer never waits on SQLite's lock."""
    client, token, _ = served
    sid = _subject(client, token)
    body = {"days": [{"date": today().isoformat(), **DAY}]}
    headers = {**bearer(token), "Idempotency-Key": "phase-replay"}
    first = client.post(f"/v1/subjects/{sid}/days", json=body, headers=headers)
    assert first.status_code == 200, first.text
    order: list[str] = []
    real = db_session_module._Release.__call__

    def release(self: Any) -> None:
        if not self._done:
            order.append("release")
        real(self)

    def rolled_back(_: Session) -> None:
        order.append("rollback")

    monkeypatch.setattr(db_session_module._Release, "__call__", release)
    event.listen(Session, "after_rollback", rolled_back)
    try:
        replay = client.post(f"/v1/subjects/{sid}/days", json=body, headers=headers)
    finally:
        event.remove(Session, "after_rollback", rolled_back)
    assert replay.headers.get("idempotent-replayed") == "true"
    assert order == ["rollback", "release"]


def _api_routes(routes: Any) -> Iterator[APIRoute]:
    for route in routes:
        if isinstance(route, APIRoute):
            yield route
        included = getattr(route, "original_router", None)  # an included router
        if included is not None:
            yield from _api_routes(included.routes)


def test_every_route_of_the_app_is_a_session_route(tmp_path: Path) -> None:
    """A route outside SessionRoute would still be safe (its writes take the slot up front),
    but would miss the deferred slot; none of the service's is (the docs pages have no
    session)."""
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'r.db'}"))
    routes = [r for r in _api_routes(app.routes) if r.endpoint.__module__.startswith("app.")]
    assert routes
    assert [r.path for r in routes if not isinstance(r, SessionRoute)] == []


@pytest.fixture
def deferred(tmp_path: Path) -> Iterator[tuple[Any, Session]]:
    """An engine on a SQLite file and a session of it marked by ``defer_write``."""
    engine = build_engine(f"sqlite:///{tmp_path}/d.db")
    session = build_sessionmaker(engine)(bind=engine)
    defer_write(session, write_engine(engine))
    yield engine, session
    session.close()
    engine.dispose()


def test_a_deferred_session_that_changed_data_before_its_slot_is_refused(
    deferred: tuple[Any, Session],
) -> None:
    _, session = deferred
    ran: list[str] = []
    when_writing(session, lambda: ran.append("deferred"))
    assert ran == []  # waits for the write transaction
    session.add(Principal(name="early", role="clinician"))

    async def main() -> None:
        async with write_phase(session) as begin:
            with pytest.raises(RuntimeError, match="before its write slot"):
                begin()

    asyncio.run(main())
    assert ran == []


def test_an_action_waiting_for_the_write_transaction_runs_in_it(
    deferred: tuple[Any, Session],
) -> None:
    engine, session = deferred
    seen: list[bool] = []
    when_writing(session, lambda: seen.append(session.bind is not engine))

    async def main() -> None:
        async with write_phase(session) as begin:
            await asyncio.to_thread(begin)

    asyncio.run(main())
    when_writing(session, lambda: seen.append(True))  # no longer deferred: at once
    assert seen == [True, True]


def test_the_caller_and_the_paths_subject_are_read_in_one_hand_off(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Under the tests' session (bound to a connection: the thread path, as on PostgreSQL) a
    subject route hands off to a worker thread twice: the caller with the path's subject, then
    the endpoint (it was three: the subject had its own)."""
    calls: list[str] = []
    real = deps.run_in_threadpool

    async def counted(func: Any, *args: Any, **kwargs: Any) -> Any:
        calls.append(getattr(func, "__name__", type(func).__name__))
        return await real(func, *args, **kwargs)

    monkeypatch.setattr(deps, "run_in_threadpool", counted)
    response = client.get(f"/v1/subjects/{subject['id']}/days", headers=bearer(clinician_token))
    assert response.status_code == 200, response.text
    assert calls[0] == "_principal"
    assert len(calls) == 2, calls
