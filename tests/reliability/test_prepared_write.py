"""A day write on SQLite is computed from a read before it takes the write slot, and stored
holding it only if the subject is unchanged (decision 0013): app/services/logs.py ``put_day``,
app/db/session.py ``write_phase(now=False)``, ``start_writing``, app/db/repository.py
``lock_subject``, ``claim_revision``."""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from datetime import timedelta
from pathlib import Path
from typing import Any

import anyio.to_thread
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, select
from sqlalchemy.orm import Session

from app.db import repository
from app.db.migrations import upgrade_head
from app.db.models import DayLog, Principal, Subject
from app.db.session import (
    build_engine,
    build_sessionmaker,
    defer_write,
    reads_before_writing,
    start_writing,
    when_writing,
    write_engine,
    write_phase,
)
from app.services import estimation, logs
from tests.reliability.test_write_phase import _HeldSlot, _subject
from tests.support import assert_problem, bearer, subject_payload, today

DAY = {"weight_kg": 99.5, "energy_intake_kcal": 2500, "activity_delta": 5}


def _revision(db: Path, sid: str) -> int:
    engine = build_engine(f"sqlite:///{db}")
    try:
        with build_sessionmaker(engine)() as session:
            found = session.scalar(select(Subject.revision).where(Subject.id == uuid.UUID(sid)))
            return int(found)
    finally:
        engine.dispose()


def test_a_day_write_is_validated_and_advised_before_it_waits_for_the_slot(
    served: tuple[TestClient, str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    client, token, db = served
    sid = _subject(client, token)
    yesterday, day = (today() - timedelta(days=1)).isoformat(), today().isoformat()
    url = f"/v1/subjects/{sid}/days"
    assert client.put(f"{url}/{yesterday}", json=DAY, headers=bearer(token)).status_code == 200
    advised = threading.Event()
    real_advise = estimation.advise

    def advise(*args: Any) -> Any:
        advised.set()
        return real_advise(*args)

    monkeypatch.setattr(estimation, "advise", advise)
    held = _HeldSlot(db)
    try:
        started = time.monotonic()
        jump = client.put(f"{url}/{day}", json={"weight_kg": 90.0}, headers=bearer(token))
        assert time.monotonic() - started < 2.0  # the slot's timeout is 30 s: it did not wait
        assert_problem(jump, 422, "/problems/validation-error")
        assert not advised.is_set()
        result: dict[str, Any] = {}

        def put() -> None:
            result["response"] = client.put(f"{url}/{day}", json=DAY, headers=bearer(token))

        writer = threading.Thread(target=put)
        writer.start()
        assert advised.wait(timeout=5), "the recommendation was not computed before the slot"
        writer.join(timeout=0.3)
        assert writer.is_alive(), "the write did not wait for the held slot"
    finally:
        held.release()
    writer.join(timeout=10)
    response = result["response"]
    assert response.status_code == 200, response.text
    assert response.json()["recommendation"]["date"] == (today() + timedelta(days=1)).isoformat()


def test_a_write_that_lands_between_the_read_and_the_slot_is_not_lost(
    served: tuple[TestClient, str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Another request writes the same day while this one has computed its write and waits for
    the slot: the revision has moved on, so this one merges, replays and advises again holding
    the slot, and both writes' fields are stored (a stale merge would drop the other's)."""
    client, token, db = served
    sid = _subject(client, token)
    day = today().isoformat()
    url = f"/v1/subjects/{sid}/days/{day}"
    computed: list[str] = []
    real_day_write = logs._day_write
    real_start = logs.start_writing

    def day_write(*args: Any) -> Any:
        computed.append("computed")
        return real_day_write(*args)

    def start_meanwhile(session: Any) -> bool:
        if len(computed) == 1:  # the first request, between its read and its slot
            other = client.put(url, json={"note": "written meanwhile"}, headers=bearer(token))
            assert other.status_code == 200, other.text
        return real_start(session)

    monkeypatch.setattr(logs, "_day_write", day_write)
    monkeypatch.setattr(logs, "start_writing", start_meanwhile)
    before = _revision(db, sid)
    response = client.put(url, json={"weight_kg": 99.0}, headers=bearer(token))
    assert response.status_code == 200, response.text
    # the other request computed once, this one twice (the second time holding the slot)
    assert computed == ["computed", "computed", "computed"]
    assert response.json()["day"]["weight_kg"] == pytest.approx(99.0)
    assert response.json()["day"]["note"] == "written meanwhile"
    stored = client.get(f"/v1/subjects/{sid}/days", headers=bearer(token)).json()
    assert [(d["weight_kg"], d["note"]) for d in stored] == [(99.0, "written meanwhile")]
    assert _revision(db, sid) == before + 2
    # what it answered is what a replay of the stored history gives
    estimates = client.get(f"/v1/subjects/{sid}/estimates", headers=bearer(token)).json()
    assert response.json()["estimate"] == next(e for e in estimates if e["date"] == day)


def test_the_plan_is_read_with_the_subject_in_one_statement(
    served: tuple[TestClient, str, Path],
) -> None:
    """On the deferred path the subject dependency reads the current plan with the subject
    (decision 0014): no statement of the request reads the plans table on its own."""
    client, token, _ = served
    sid = _subject(client, token)
    url = f"/v1/subjects/{sid}/days/{today().isoformat()}"
    engine = client.app.state.engine  # type: ignore[attr-defined]
    statements: list[str] = []

    def record(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        statements.append(" ".join(statement.split()))

    event.listen(engine, "before_cursor_execute", record)
    try:
        response = client.put(url, json=DAY, headers=bearer(token))
    finally:
        event.remove(engine, "before_cursor_execute", record)
    assert response.status_code == 200, response.text
    assert response.json()["recommendation"] is not None
    reading_plans = [s for s in statements if " plans" in s]
    assert len(reading_plans) == 1, reading_plans
    assert "FROM subjects" in reading_plans[0]
    assert "LEFT OUTER JOIN plans" in reading_plans[0]


def test_a_plan_set_between_the_read_and_the_slot_is_the_one_advised_with(
    served: tuple[TestClient, str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A new plan version lands while a day write that read the old one waits for the slot:
    the write is computed again with the new plan (its revision moved on)."""
    client, token, _ = served
    sid = _subject(client, token)
    url = f"/v1/subjects/{sid}/days/{today().isoformat()}"
    new_plan = {**subject_payload()["plan"], "controller": "tdc"}
    real_start = logs.start_writing
    calls = []

    def start_meanwhile(session: Any) -> bool:
        if not calls:
            calls.append(1)
            changed = client.patch(
                f"/v1/subjects/{sid}", json={"plan": new_plan}, headers=bearer(token)
            )
            assert changed.status_code == 200, changed.text
        return real_start(session)

    monkeypatch.setattr(logs, "start_writing", start_meanwhile)
    response = client.put(url, json=DAY, headers=bearer(token))
    assert response.status_code == 200, response.text
    assert calls == [1]
    assert response.json()["recommendation"]["controller"] == "tdc"
    subject = client.get(f"/v1/subjects/{sid}", headers=bearer(token)).json()
    assert subject["plan"]["controller"] == "tdc"


def test_every_write_of_a_subject_moves_its_revision_and_a_refused_one_does_not(
    served: tuple[TestClient, str, Path],
) -> None:
    client, token, db = served
    sid = _subject(client, token)
    day = today().isoformat()
    revisions = [_revision(db, sid)]
    writes: list[tuple[str, str, dict[str, Any]]] = [
        ("PUT", f"/v1/subjects/{sid}/days/{day}", DAY),
        ("POST", f"/v1/subjects/{sid}/days", {"days": [{"date": day, "weight_kg": 99.4}]}),
        ("POST", f"/v1/subjects/{sid}/measurements",
         {"date": day, "method": "dxa", "fat_mass_kg": 29.5}),
    ]  # fmt: skip
    for method, url, body in writes:
        response = client.request(method, url, json=body, headers=bearer(token))
        assert response.status_code in (200, 201), response.text
        revisions.append(_revision(db, sid))
    tomorrow = (today() + timedelta(days=1)).isoformat()  # 19 kg from today's weight
    refused = client.put(
        f"/v1/subjects/{sid}/days/{tomorrow}", json={"weight_kg": 80.0}, headers=bearer(token)
    )
    assert refused.status_code == 422
    revisions.append(_revision(db, sid))
    assert revisions == [revisions[0] + i for i in (0, 1, 2, 3, 3)]


def test_a_claim_holds_only_for_the_revision_read_and_a_live_subject(
    db_session: Session, subject: dict[str, Any]
) -> None:
    """On both engines: a claim of a stale revision or of a deleted subject fails; a claim and
    a lock each move the revision on, and the subject object follows without being dirty."""
    row = db_session.get(Subject, uuid.UUID(subject["id"]))
    assert row is not None
    seen = row.revision
    assert not repository.claim_revision(db_session, row, seen + 1)  # a stale read
    assert repository.claim_revision(db_session, row, seen)
    assert row.revision == seen + 1
    assert not db_session.dirty
    plan = repository.lock_subject_with_plan(db_session, row)  # PostgreSQL: one statement
    assert row.revision == seen + 2
    assert plan is not None
    assert plan.version == 1
    assert db_session.scalar(select(Subject.revision).where(Subject.id == row.id)) == seen + 2
    row.deleted_at = row.created_at
    db_session.flush()
    assert not repository.claim_revision(db_session, row, seen + 2)  # deleted


def test_a_session_that_reads_first_may_not_flush_before_it_takes_the_slot(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path}/f.db"
    upgrade_head(url)
    engine = build_engine(url)
    session = build_sessionmaker(engine)(bind=engine)
    defer_write(session, write_engine(engine))
    outcome: list[str] = []

    def use_case() -> None:
        assert reads_before_writing(session)
        when_writing(session, lambda: outcome.append(f"writing: {session.bind is not engine}"))
        assert outcome == []  # waits for the write transaction
        session.add(Principal(name="early", role="clinician"))
        with pytest.raises(RuntimeError, match="flushed before its write slot"):
            session.flush()
        session.expunge_all()
        assert start_writing(session)  # waits for the slot from this thread, then writes
        assert outcome == ["writing: True"]
        assert not reads_before_writing(session)
        assert not start_writing(session)  # already writing
        session.add(Principal(name="in time", role="clinician"))
        session.commit()
        outcome.append("committed")

    async def main() -> None:
        async with write_phase(session, now=False):
            await anyio.to_thread.run_sync(use_case)

    try:
        asyncio.run(main())
        assert outcome == ["writing: True", "committed"]
        names = session.scalars(select(Principal.name)).all()
        assert names == ["in time"]
    finally:
        session.close()
        engine.dispose()


def test_a_write_day_log_is_not_attached_before_the_write(
    served: tuple[TestClient, str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The prepared write reads the day window as column rows: nothing of it sits in the
    session's identity map to go stale if the write is done again holding the slot."""
    client, token, _ = served
    sid = _subject(client, token)
    day = today().isoformat()
    assert client.put(f"/v1/subjects/{sid}/days/{day}", json=DAY, headers=bearer(token)).is_success
    attached: list[int] = []
    real_start = logs.start_writing

    def start(session: Any) -> bool:
        attached.append(sum(isinstance(o, DayLog) for o in session.identity_map.values()))
        return real_start(session)

    monkeypatch.setattr(logs, "start_writing", start)
    response = client.put(
        f"/v1/subjects/{sid}/days/{day}", json={"weight_kg": 99.2}, headers=bearer(token)
    )
    assert response.status_code == 200, response.text
    assert attached == [0]
