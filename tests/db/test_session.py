"""Engine and session behaviour: SQLite pragmas and transaction recipe, per-test rollback,
write locks, UTC timestamps, CHECK constraints and immutable recommendations."""

from __future__ import annotations

import logging
import os
import sqlite3
import stat
import uuid
from collections.abc import Iterator
from datetime import UTC, date, datetime
from pathlib import Path

import pytest
from sqlalchemy import Engine, select, text
from sqlalchemy.exc import IntegrityError, OperationalError, StatementError
from sqlalchemy.orm import Session

from app.db import repository
from app.db.migrations import upgrade_head
from app.db.models import DayLog, Principal, Recommendation, Subject
from app.db.session import (
    DatabaseBusy,
    build_engine,
    build_sessionmaker,
    write_transaction,
)


def _subject(session: Session) -> Subject:
    owner = Principal(name=f"dr-{uuid.uuid4().hex[:6]}", role="clinician")
    session.add(owner)
    session.flush()
    subject = Subject(
        owner_id=owner.id, sex="female", baseline_date=date(2026, 1, 1), baseline_weight_kg=80.0,
        baseline_fat_mass_kg=28.0, baseline_lean_mass_kg=33.0, baseline_ecf_kg=19.0,
        lean_derived=False, ecf_derived=False, baseline_energy_intake_kcal=2600.0,
        baseline_activity_delta=0.0,
    )  # fmt: skip
    session.add(subject)
    session.flush()
    return subject


@pytest.fixture
def sqlite_engine(tmp_path: Path) -> Engine:
    url = f"sqlite:///{tmp_path / 'session.db'}"
    upgrade_head(url)
    return build_engine(url)


def test_sqlite_connections_get_the_pragmas(sqlite_engine: Engine) -> None:
    with sqlite_engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert connection.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000


def test_commit_inside_a_test_transaction_does_not_outlive_it(engine: Engine) -> None:
    """The per-test pattern: a commit releases a SAVEPOINT, the outer rollback undoes it."""
    name = f"ghost-{uuid.uuid4().hex}"
    connection = engine.connect()
    outer = connection.begin()
    session = Session(bind=connection, join_transaction_mode="create_savepoint")
    session.add(Principal(name=name, role="admin"))
    session.commit()
    assert session.scalar(select(Principal).where(Principal.name == name)) is not None
    session.close()
    outer.rollback()
    connection.close()
    with Session(engine) as fresh:
        assert fresh.scalar(select(Principal).where(Principal.name == name)) is None


def test_savepoint_rollback_keeps_the_outer_work(savepoint_session: Session) -> None:
    savepoint_session.add(Principal(name="kept", role="admin"))
    savepoint_session.flush()
    with savepoint_session.begin_nested() as nested:
        savepoint_session.add(Principal(name="dropped", role="admin"))
        savepoint_session.flush()
        nested.rollback()
    names = set(savepoint_session.scalars(select(Principal.name)))
    assert "kept" in names
    assert "dropped" not in names


def test_sqlite_write_transaction_takes_the_write_lock_at_begin(
    sqlite_engine: Engine, tmp_path: Path
) -> None:
    with build_sessionmaker(sqlite_engine)() as session, write_transaction(session):
        session.execute(select(Principal)).all()
        other = sqlite3.connect(tmp_path / "session.db", timeout=0, isolation_level=None)
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            other.execute("BEGIN IMMEDIATE")
        other.close()


def test_sqlite_writers_of_one_process_queue_on_one_lock(sqlite_engine: Engine) -> None:
    """A second writer of the process waits for the first's commit, and gives up (503) after
    its wait; sessions of two sessionmakers of one engine share the lock."""
    first = build_sessionmaker(sqlite_engine)()
    second = build_sessionmaker(sqlite_engine)()
    try:
        with write_transaction(first):
            first.add(Principal(name="first", role="admin"))
            with pytest.raises(DatabaseBusy), write_transaction(second, wait_s=0.05):
                pass
        with write_transaction(second):  # the first committed: its turn
            second.add(Principal(name="second", role="admin"))
        names = set(second.scalars(select(Principal.name)))
        assert {"first", "second"} <= names
    finally:
        first.close()
        second.close()


def test_a_write_transaction_that_raises_stores_nothing(sqlite_engine: Engine) -> None:
    maker = build_sessionmaker(sqlite_engine)
    with maker() as session:

        def fail() -> None:
            with write_transaction(session):
                session.add(Principal(name="never", role="admin"))
                session.flush()
                raise RuntimeError("boom")

        with pytest.raises(RuntimeError):
            fail()
        assert session.scalar(select(Principal).where(Principal.name == "never")) is None
        with write_transaction(session):  # the lock was given back
            pass


def test_sqlite_read_session_does_not_block_writers(sqlite_engine: Engine, tmp_path: Path) -> None:
    with build_sessionmaker(sqlite_engine)() as session:
        session.execute(select(Principal)).all()
        assert session.in_transaction()
        other = sqlite3.connect(tmp_path / "session.db", timeout=0, isolation_level=None)
        other.execute("BEGIN IMMEDIATE")
        other.execute("ROLLBACK")
        other.close()


def test_a_write_transaction_locks_the_subject_on_postgres(engine: Engine) -> None:
    if engine.dialect.name != "postgresql":
        pytest.skip("row locks are PostgreSQL's; SQLite serialises writers with BEGIN IMMEDIATE")
    with Session(engine) as setup:
        subject_id = _subject(setup).id
        setup.commit()
    try:
        with build_sessionmaker(engine)() as first, engine.connect() as second:
            subject = repository.get_subject(first, subject_id)
            assert subject is not None
            with write_transaction(first, subject), pytest.raises(OperationalError, match="lock"):
                second.execute(
                    text("SELECT id FROM subjects WHERE id = :id FOR UPDATE NOWAIT"),
                    {"id": subject_id},
                )
    finally:
        with Session(engine) as cleanup:
            row = cleanup.get(Subject, subject_id)
            assert row is not None
            owner = cleanup.get(Principal, row.owner_id)
            cleanup.delete(row)
            cleanup.flush()
            cleanup.delete(owner)
            cleanup.commit()


def test_timestamps_come_back_in_utc(savepoint_session: Session) -> None:
    subject = _subject(savepoint_session)
    savepoint_session.expire_all()
    loaded = savepoint_session.get(Subject, subject.id)
    assert loaded is not None
    assert loaded.created_at.tzinfo is not None
    assert loaded.created_at.utcoffset() == UTC.utcoffset(None)


def test_naive_timestamps_are_refused(savepoint_session: Session) -> None:
    subject = _subject(savepoint_session)
    subject.updated_at = datetime(2026, 1, 1, 8, 0)
    with pytest.raises(StatementError, match="naive"):
        savepoint_session.flush()


@pytest.mark.parametrize(
    "fields",
    [
        {"weight_kg": 500.0},
        {"energy_intake_kcal": -10.0},
        {"activity_delta": 1.0, "physical_activity_kcal": 100.0},
    ],
)
def test_check_constraints_are_the_last_line(
    savepoint_session: Session, fields: dict[str, float]
) -> None:
    subject = _subject(savepoint_session)
    savepoint_session.add(DayLog(subject_id=subject.id, date=date(2026, 1, 2), **fields))
    with pytest.raises(IntegrityError):
        savepoint_session.flush()


def test_issued_recommendations_cannot_be_updated(savepoint_session: Session) -> None:
    subject = _subject(savepoint_session)
    rec = Recommendation(
        subject_id=subject.id, date=date(2026, 1, 2), version=1, energy_intake_kcal=2500.0,
        activity_delta=2.0, physical_activity_kcal=160.0, reference_kg=79.9, output_kg=80.0,
        controller="tdc", status="ok", active_bounds=[], inputs_fingerprint="0" * 64, inputs={},
        model_version="test",
    )  # fmt: skip
    savepoint_session.add(rec)
    savepoint_session.flush()
    rec.energy_intake_kcal = 1000.0
    with pytest.raises(ValueError, match="immutable"):
        savepoint_session.flush()


# the SQLite file holds health data: only its owner may read it (issue 21, item 9)


@pytest.fixture
def open_umask() -> Iterator[None]:
    """The usual umask (022), under which sqlite3 creates files world-readable (0644)."""
    previous = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(previous)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.usefixtures("open_umask")
@pytest.mark.parametrize("create", ["engine", "migrations"])
def test_a_new_sqlite_database_and_its_wal_files_are_private(tmp_path: Path, create: str) -> None:
    path = tmp_path / "private.db"
    url = f"sqlite:///{path}"
    if create == "migrations":
        upgrade_head(url)  # alembic's own engine makes the file
    engine = build_engine(url)
    try:
        with engine.begin() as connection:  # a write: WAL and shared-memory files exist
            connection.exec_driver_sql("CREATE TABLE IF NOT EXISTS probe (x INTEGER)")
            connection.exec_driver_sql("INSERT INTO probe VALUES (1)")
            files = [path, path.with_name("private.db-wal"), path.with_name("private.db-shm")]
            for file in files:
                assert file.exists(), file
                assert _mode(file) == 0o600, (file, oct(_mode(file)))
    finally:
        engine.dispose()


@pytest.mark.usefixtures("open_umask")
def test_an_existing_database_keeps_its_mode_and_is_reported(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "shared.db"
    sqlite3.connect(path).close()
    path.chmod(0o644)
    engine = build_engine(f"sqlite:///{path}")
    try:
        with engine.connect() as connection:
            connection.exec_driver_sql("SELECT 1")
    finally:
        engine.dispose()
    assert _mode(path) == 0o644  # never changed behind the operator's back
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(str(path) in m and "0644" in m for m in warned), warned


@pytest.mark.parametrize("url", ["sqlite://", "sqlite:///:memory:"])
def test_an_in_memory_database_creates_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, url: str
) -> None:
    monkeypatch.chdir(tmp_path)
    engine = build_engine(url)
    try:
        with engine.connect() as connection:
            assert connection.exec_driver_sql("SELECT 1").scalar() == 1
    finally:
        engine.dispose()
    assert list(tmp_path.iterdir()) == []
