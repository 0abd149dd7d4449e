"""The SQLite write gate and the connection slots (app/db/session.py): writers queue in the
event loop, first come first served, exclude each other across loops and processes through
the lock file, and give up with ``DatabaseBusy`` (a 503 problem) after the timeout."""

from __future__ import annotations

import asyncio
import multiprocessing
import threading
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.db import session as db_session_module
from app.db.session import (
    DatabaseBusy,
    WriteGate,
    build_engine,
    build_sessionmaker,
    write_engine,
    write_gate,
)
from app.main import create_app
from app.settings import Settings
from tests.support import assert_problem


def test_writers_of_one_loop_go_one_at_a_time_in_arrival_order(tmp_path: Path) -> None:
    gate = WriteGate(tmp_path / "x.db-lock", timeout_s=5)
    order: list[int] = []
    inside = 0
    most = 0

    async def writer(n: int) -> None:
        nonlocal inside, most
        async with gate.hold():
            inside += 1
            most = max(most, inside)
            order.append(n)
            await asyncio.sleep(0.002)
            inside -= 1

    async def main() -> None:
        tasks = []
        for n in range(20):
            tasks.append(asyncio.create_task(writer(n)))
            await asyncio.sleep(0)  # arrive in order
        await asyncio.gather(*tasks)

    asyncio.run(main())
    assert most == 1
    assert order == list(range(20))


def test_two_loops_exclude_each_other_through_the_lock_file(tmp_path: Path) -> None:
    """Two event loops (as two uvicorn workers would be) with their own gates."""
    lock = tmp_path / "x.db-lock"
    inside = 0
    most = 0
    guard = threading.Lock()

    def worker() -> None:
        gate = WriteGate(lock, timeout_s=10)

        async def main() -> None:
            nonlocal inside, most
            for _ in range(15):
                async with gate.hold():
                    with guard:
                        inside += 1
                        most = max(most, inside)
                    await asyncio.sleep(0.002)
                    with guard:
                        inside -= 1

        asyncio.run(main())

    threads = [threading.Thread(target=worker) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert most == 1


def _hold_lock(path: str, ready: multiprocessing.synchronize.Event, seconds: float) -> None:
    async def main() -> None:
        async with WriteGate(Path(path), timeout_s=5).hold():
            ready.set()
            await asyncio.sleep(seconds)

    asyncio.run(main())


def test_a_writer_gives_up_after_the_timeout_while_another_process_writes(tmp_path: Path) -> None:
    lock = tmp_path / "x.db-lock"
    context = multiprocessing.get_context("spawn")
    ready = context.Event()
    holder = context.Process(target=_hold_lock, args=(str(lock), ready, 2.0))
    holder.start()
    try:
        assert ready.wait(timeout=30)
        started = time.monotonic()

        async def main() -> None:
            async with WriteGate(lock, timeout_s=0.3).hold():
                pytest.fail("the gate let a second writer in")

        with pytest.raises(DatabaseBusy):
            asyncio.run(main())
        assert 0.25 <= time.monotonic() - started < 1.5
    finally:
        holder.join(timeout=30)


def test_a_busy_database_is_a_503_problem_with_retry_after(tmp_path: Path) -> None:
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'x.db'}"))

    @app.get("/busy")
    def busy() -> None:
        raise DatabaseBusy("no write slot")

    with TestClient(app) as client:
        response = client.get("/busy")
    assert_problem(response, 503, "/problems/not-ready")
    assert response.headers["retry-after"] == "1"


def test_sessions_wait_for_a_connection_slot_in_the_event_loop(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """No more sessions at once than the pool holds connections; the rest wait, holding
    neither a thread nor a connection."""
    from sqlalchemy.orm import Session

    from app.db.session import build_engine, connection_slot

    monkeypatch.setattr(db_session_module, "POOL_SIZE", 2)
    monkeypatch.setattr(db_session_module, "POOL_OVERFLOW", 1)
    engine = build_engine(f"sqlite:///{tmp_path / 'x.db'}")
    inside = 0
    most = 0

    async def request() -> None:
        nonlocal inside, most
        with Session(engine) as session:
            async with connection_slot(session):
                inside += 1
                most = max(most, inside)
                await asyncio.sleep(0.01)
                inside -= 1

    async def main() -> None:
        await asyncio.gather(*(request() for _ in range(12)))

    asyncio.run(main())
    engine.dispose()
    assert most == 3


def test_sqlite_commits_are_durable_past_power_loss(tmp_path: Path) -> None:
    """WAL with synchronous=FULL: an acknowledged write is on disk, not only in the OS cache."""
    from app.db.session import build_engine

    engine = build_engine(f"sqlite:///{tmp_path / 'x.db'}")
    with engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert connection.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
    engine.dispose()


def test_a_release_from_another_thread_frees_the_slot_before_the_context_exits(
    tmp_path: Path,
) -> None:
    """The slot goes back when the transaction commits (the commit runs in a worker thread),
    not when the response has been built: a writer of another worker (its own gate on the
    same lock file) and one of the same loop get in while the first is still in its context."""
    lock = tmp_path / "x.db-lock"
    gate, other_worker = WriteGate(lock, timeout_s=5), WriteGate(lock, timeout_s=5)
    events: list[str] = []

    async def first() -> None:
        async with gate.hold() as release:
            events.append("first in")
            await asyncio.get_running_loop().run_in_executor(None, release)
            await asyncio.sleep(0.2)  # still inside: building the response
            events.append("first out")

    async def second(g: WriteGate, name: str) -> None:
        await asyncio.sleep(0.02)
        async with g.hold():
            events.append(name)

    async def main() -> None:
        await asyncio.gather(first(), second(other_worker, "other worker"), second(gate, "same"))

    asyncio.run(main())
    assert events[0] == "first in"
    assert events[-1] == "first out"
    assert set(events[1:3]) == {"other worker", "same"}


def test_write_gate_is_given_back_when_the_session_commits(tmp_path: Path) -> None:
    engine = build_engine(f"sqlite:///{tmp_path}/g.db")
    make = build_sessionmaker(engine)
    seen: list[str] = []

    async def main() -> None:
        session = make(bind=write_engine(engine))
        async with write_gate(session):
            session.execute(text("CREATE TABLE t (x INTEGER)"))
            session.commit()
            # another writer of this loop gets the slot while this context is still open
            other = make()
            async with asyncio.timeout(2), write_gate(other):
                seen.append("other writer in")
            other.close()
        session.close()

    asyncio.run(main())
    engine.dispose()
    assert seen == ["other writer in"]


def _two_workers_hand_over(lock: Path, wake: Path | None, hold_s: float) -> float:
    """One gate (a worker) holds the slot for ``hold_s``; another gate on the same files (a
    second worker, its own event loop) waits for it. Returns how long after the release the
    waiter got in."""
    held, released = threading.Event(), threading.Event()
    released_at: list[float] = []
    got_in_at: list[float] = []

    def holder() -> None:
        async def main() -> None:
            async with WriteGate(lock, timeout_s=10, wake_path=wake).hold():
                held.set()
                await asyncio.sleep(hold_s)
                released_at.append(time.monotonic())
            released.set()

        asyncio.run(main())

    def waiter() -> None:
        async def main() -> None:
            async with WriteGate(lock, timeout_s=10, wake_path=wake).hold():
                got_in_at.append(time.monotonic())

        assert held.wait(timeout=10)
        asyncio.run(main())

    threads = [threading.Thread(target=holder), threading.Thread(target=waiter)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert released.is_set()
    assert got_in_at, "the waiting writer never got in"
    return got_in_at[0] - released_at[0]


def test_a_release_wakes_the_other_workers_waiting_writer_through_the_fifo(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """With the retry pushed out to 20 s, only the wake FIFO can let the waiter in soon."""
    monkeypatch.setattr(db_session_module, "GATE_RETRY_S", 20.0)
    lock, wake = tmp_path / "x.db-lock", tmp_path / "x.db-wake"
    assert _two_workers_hand_over(lock, wake, hold_s=0.2) < 2.0
    assert wake.is_fifo()


def test_a_holder_that_wrote_no_byte_is_waited_out_by_the_retry(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A lock holder that dies writes nothing to the FIFO, but the kernel frees its lock: the
    waiting writer retries every GATE_RETRY_S and gets in."""
    import fcntl
    import os

    monkeypatch.setattr(db_session_module, "GATE_RETRY_S", 0.02)
    lock, wake = tmp_path / "x.db-lock", tmp_path / "x.db-wake"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a "worker" outside the gate: it never writes a byte
    got_in = threading.Event()

    def waiter() -> None:
        async def main() -> None:
            async with WriteGate(lock, timeout_s=10, wake_path=wake).hold():
                got_in.set()

        asyncio.run(main())

    thread = threading.Thread(target=waiter)
    thread.start()
    time.sleep(0.2)
    assert not got_in.is_set()
    os.close(fd)  # as a process exit would: the lock goes, no byte comes
    thread.join(timeout=10)
    assert got_in.is_set()


def test_a_wake_path_that_is_not_a_fifo_falls_back_to_polling(tmp_path: Path) -> None:
    lock, wake = tmp_path / "x.db-lock", tmp_path / "x.db-wake"
    wake.write_text("not a fifo")
    assert _two_workers_hand_over(lock, wake, hold_s=0.05) < 2.0
    assert wake.read_text() == "not a fifo"
