"""Engine and session factories. SQLite gets its connect pragmas and explicit transactions.

pysqlite's own transaction handling neither emits BEGIN before every statement nor supports
SAVEPOINT properly, so (the recipe from SQLAlchemy's SQLite dialect docs) the driver's
handling is switched off on connect and SQLAlchemy emits BEGIN itself. A connection carrying
the execution option ``sqlite_immediate=True`` begins with ``BEGIN IMMEDIATE``: that takes the
write lock up front, so concurrent writers queue on ``busy_timeout`` instead of failing when
a read transaction later tries to write.

Writers queue in the service, not in SQLite's busy handler: that handler sleeps in steps of up
to 100 ms, so under many concurrent writers the lock sits idle between them and a request
can starve past the timeout. ``write_gate`` (one writer per database at a time: a queue in
the event loop and an ``flock`` across uvicorn workers) hands the lock over at once, when the
writer's transaction commits (SQLite's own lock is what keeps writes atomic; the gate only
queues writers fairly, so building the response after the commit need not hold it). A writer
that gives the lock file back writes a byte to a FIFO beside it, which the other workers'
waiting writers watch in their event loops (decision 0009). A write request's session first
reads its caller and subject with the read engine and takes the slot only when its use case
starts (``defer_write``, ``write_phase``; decision 0012), or, for a use case that reads before
it writes, when it starts writing (``start_writing``; decision 0013).
"""

from __future__ import annotations

import asyncio
import fcntl
import os
import stat
import threading
import time
import weakref
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager, nullcontext, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import anyio.from_thread
from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 30_000
POSTGRES_LOCK_TIMEOUT_MS = 30_000
# Sessions open at once per process (requests beyond queue in the event loop, first come first
# served): 4, about two per core. More run side by side in threads and contend for the GIL;
# on 2 cores with 15 the recommendation path served ~147 req/s on PostgreSQL, with 4 ~190
# (bench/http_load.py, bench/RESULTS.md section 4).
POOL_SIZE = 3
POOL_OVERFLOW = 1
SLOT_TIMEOUT_S = 30.0
IMMEDIATE = "sqlite_immediate"
# How long a worker's head writer that has just queued behind another writer of its own worker
# waits before trying the lock file, so that a waiting writer of another worker, woken by the
# release, gets the slot first (fairness across workers).
GATE_POLL_S = 0.0002
# A head writer waiting for the lock file another worker holds is woken by that worker's
# release (a byte in the wake FIFO) and, failing that, retries this often: a holder that died
# writes no byte, but the kernel frees its lock. Polling every 0.2 ms instead cost the waiting
# worker's event loop about 4 ms of CPU per request at 16 connections (decision 0009).
GATE_RETRY_S = 0.005
LOCK_FILE_SUFFIX = "-lock"  # beside the database file: bodycomp.db-lock
WAKE_FILE_SUFFIX = "-wake"  # a FIFO beside it: bodycomp.db-wake


class DatabaseBusy(Exception):
    """No connection slot (or SQLite write slot) came free within the timeout."""


def _on_sqlite_connect(dbapi_connection: Any, _record: Any) -> None:
    dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN, not pysqlite
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA journal_mode=WAL")
        # FULL: WAL with NORMAL survives a killed process but may lose the last commits on
        # power loss; an acknowledged log must not vanish, and a phone never resends it
        cursor.execute("PRAGMA synchronous=FULL")
    finally:
        cursor.close()


def _on_sqlite_begin(connection: Connection) -> None:
    immediate = connection.get_execution_options().get(IMMEDIATE, False)
    connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


def _on_postgres_connect(dbapi_connection: Any, _record: Any) -> None:
    # a row lock waited for past the timeout fails (503, retry) instead of hanging forever
    with dbapi_connection.cursor() as cursor:
        cursor.execute(f"SET lock_timeout = {POSTGRES_LOCK_TIMEOUT_MS}")
    dbapi_connection.commit()


def build_engine(url: str, *, echo: bool = False) -> Engine:
    """Create the engine for ``url``; on SQLite install the pragmas and the BEGIN recipe,
    on PostgreSQL the lock timeout."""
    # hide_parameters: a database error's message (logged with its traceback) never
    # carries the statement's values, which are health data
    options: dict[str, Any] = {"echo": echo, "hide_parameters": True}
    options.update(pool_size=POOL_SIZE, max_overflow=POOL_OVERFLOW)
    if url.startswith("sqlite"):
        if ":memory:" in url or "mode=memory" in url or url.rstrip("/") == "sqlite:":
            del options["pool_size"], options["max_overflow"]  # SQLAlchemy picks the pool
        engine = create_engine(url, connect_args={"check_same_thread": False}, **options)
        event.listen(engine, "connect", _on_sqlite_connect)
        event.listen(engine, "begin", _on_sqlite_begin)
        return engine
    engine = create_engine(url, pool_pre_ping=True, **options)
    if engine.dialect.name == "postgresql":
        event.listen(engine, "connect", _on_postgres_connect)
    return engine


def build_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded values after commit (responses are built after the commit)."""
    maker = sessionmaker(bind=engine, expire_on_commit=False)
    event.listen(maker, "before_flush", _refuse_early_flush)
    return maker


def write_engine(engine: Engine) -> Engine:
    """``engine`` (the same pool) with connections that begin write transactions: a session
    bound to it opens ``BEGIN IMMEDIATE`` on SQLite at its first statement."""
    return engine.execution_options(**{IMMEDIATE: True})


class WriteGate:
    """One writer at a time on one SQLite database, across requests, event loops and workers.

    Requests of an event loop queue, first come first served, on an ``asyncio.Lock``: a
    waiting request holds neither a thread nor a pooled connection. The request at the head
    then takes an exclusive ``flock`` on the lock file beside the database. While another
    worker holds it, the head waits in its event loop for a byte in the wake FIFO beside the
    lock file (``wake_path``), which every release writes, and retries at least every
    ``GATE_RETRY_S``. Both waits end after ``timeout_s``. Without a wake FIFO (none given, or
    the path is not one) the head retries every ``GATE_POLL_S``.
    """

    def __init__(
        self, lock_path: Path | None, timeout_s: float, wake_path: Path | None = None
    ) -> None:
        self.lock_path = lock_path
        self.wake_path = wake_path
        self.timeout_s = timeout_s
        self._queue = asyncio.Lock()
        self._fd: int | None = None
        self._wake: int | None = None

    def _file(self) -> int | None:
        if self.lock_path is not None and self._fd is None:
            self._fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o600)
            weakref.finalize(self, os.close, self._fd)
            self._wake = _open_fifo(self.wake_path)
            if self._wake is not None:
                weakref.finalize(self, os.close, self._wake)
        return self._fd

    async def acquire(self) -> _Release:
        """Wait for the write slot; returns the function that gives it back (once, from any
        thread: say, when the transaction commits)."""
        deadline = time.monotonic() + self.timeout_s
        queued = self._queue.locked()
        try:
            await asyncio.wait_for(self._queue.acquire(), self.timeout_s)
        except TimeoutError:
            raise DatabaseBusy("no write slot within the busy timeout") from None
        try:
            fd = self._file()
            if queued and fd is not None:
                # fairness across workers: a waiting head of another worker is woken by the
                # release that let this one in, so a head that queued here gives it a moment
                # first, or this worker would keep the file lock as long as it has writers
                await asyncio.sleep(GATE_POLL_S)
            while fd is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise DatabaseBusy("no write slot within the busy timeout") from None
                    if self._wake is None:
                        await asyncio.sleep(GATE_POLL_S)
                    else:
                        await _woken(self._wake, min(GATE_RETRY_S, left))
        except BaseException:
            self._queue.release()
            raise
        return _Release(self._queue, fd, self._wake, asyncio.get_running_loop())

    @asynccontextmanager
    async def hold(self) -> AsyncIterator[Callable[[], None]]:
        """Hold the write slot; yields a release function that may be called earlier, from any
        thread (say, when the transaction commits), and is called on exit otherwise."""
        release = await self.acquire()
        try:
            yield release
        finally:
            release()


def _open_fifo(path: Path | None) -> int | None:
    """The wake FIFO at ``path`` (made if missing), open for reading and writing without
    blocking; None without a path or when the path is something else."""
    if path is None:
        return None
    with suppress(FileExistsError):
        os.mkfifo(path, 0o600)
    try:
        fd = os.open(path, os.O_RDWR | os.O_NONBLOCK)
    except OSError:
        return None
    if not stat.S_ISFIFO(os.fstat(fd).st_mode):
        os.close(fd)
        return None
    return fd


async def _woken(wake: int, timeout_s: float) -> None:
    """Wait in the event loop until the wake FIFO has bytes (then read them all) or
    ``timeout_s`` passes."""
    loop = asyncio.get_running_loop()
    done = loop.create_future()

    def wake_up() -> None:
        if not done.done():
            done.set_result(None)

    loop.add_reader(wake, wake_up)
    timer = loop.call_later(timeout_s, wake_up)
    try:
        await done
    finally:
        timer.cancel()
        loop.remove_reader(wake)
    with suppress(BlockingIOError):
        while os.read(wake, 4096):
            pass


class _Release:
    """Give the write slot back once: the lock file at once (and a byte to the wake FIFO for
    the other workers' waiting writers), the event loop's queue on its loop
    (``call_soon_threadsafe`` from another thread)."""

    def __init__(
        self,
        queue: asyncio.Lock,
        fd: int | None,
        wake: int | None,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self._queue, self._fd, self._wake, self._loop = queue, fd, wake, loop
        self._thread = threading.get_ident()
        self._guard = threading.Lock()
        self._done = False

    def __call__(self) -> None:
        with self._guard:
            if self._done:
                return
            self._done = True
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            if self._wake is not None:
                with suppress(BlockingIOError):  # full: the waiters have bytes to read
                    os.write(self._wake, b"\0")
        if threading.get_ident() == self._thread:
            self._queue.release()
        else:
            self._loop.call_soon_threadsafe(self._queue.release)


# per event loop (an asyncio.Lock belongs to one), per database file
_gates: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, dict[str, WriteGate]] = (
    weakref.WeakKeyDictionary()
)
_slots: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, dict[int, asyncio.Semaphore]] = (
    weakref.WeakKeyDictionary()
)


def _gate_for(engine: Engine) -> WriteGate:
    database = engine.url.database or ""
    in_memory = database in ("", ":memory:") or "mode=memory" in database
    # by pool: an engine and its write variant (``write_engine``) share one database
    key = f"memory:{id(engine.pool)}" if in_memory else str(Path(database).resolve())
    gates = _gates.setdefault(asyncio.get_running_loop(), {})
    gate = gates.get(key)
    if gate is None:
        lock_path = None if in_memory else Path(key + LOCK_FILE_SUFFIX)
        wake_path = None if in_memory else Path(key + WAKE_FILE_SUFFIX)
        gate = gates[key] = WriteGate(lock_path, SQLITE_BUSY_TIMEOUT_MS / 1000, wake_path)
    return gate


def write_gate(session: Session) -> AbstractAsyncContextManager[Callable[[], None] | None]:
    """Wait for the database's write slot (SQLite; a no-op elsewhere, yielding None). Call
    from the event loop, before the session's first statement. The slot is given back when
    the session's transaction commits (the response is then built and sent without holding
    it) or, at the latest, when the context exits."""
    engine = _engine_of(session)
    if engine.dialect.name != "sqlite":
        return nullcontext()
    return _released_on_commit(_gate_for(engine), session)


@dataclass(slots=True)
class _Deferred:
    """A write request's session on SQLite while it still reads (``defer_write``): the engine
    it will write with, the actions waiting for its write transaction (``when_writing``) and,
    while its use case reads before writing, the ``begin`` that use case calls
    (``start_writing``; decision 0013)."""

    engine: Engine
    pending: list[Callable[[], None]] = field(default_factory=list)
    begin: Callable[[], None] | None = None


_DEFERRED_WRITE = "bodycomp.deferred_write"  # its Session.info key


def defer_write(session: Session, write_engine: Engine) -> None:
    """Let a write request's ``session`` (bound to the read engine) read first, and take the
    write slot only when its use case starts (``write_phase``; decision 0012). Until then it
    must not write: what it would write waits for the write transaction (``when_writing``),
    and a flush is refused."""
    session.info[_DEFERRED_WRITE] = _Deferred(write_engine)


def _deferred(session: Session) -> _Deferred | None:
    found: _Deferred | None = session.info.get(_DEFERRED_WRITE)
    return found


def write_deferred(session: Session) -> bool:
    """Whether ``session`` still has to enter ``write_phase`` (``defer_write``)."""
    deferred = _deferred(session)
    return deferred is not None and deferred.begin is None


def when_writing(session: Session, action: Callable[[], None]) -> None:
    """Run ``action`` (say, an ORM change) in ``session``'s write transaction: at once, or, while
    the session still reads before taking the write slot, first thing when it takes it."""
    deferred = _deferred(session)
    if deferred is None:
        action()
    else:
        deferred.pending.append(action)


def reads_before_writing(session: Session) -> bool:
    """Whether ``session``'s use case reads before it has the write slot, and takes the slot
    with :func:`start_writing` (decision 0013). Until then it must not write."""
    deferred = _deferred(session)
    return deferred is not None and deferred.begin is not None


def start_writing(session: Session) -> bool:
    """Take the write slot now, from the use case's thread, for a session that
    :func:`reads_before_writing`; True when it did: the session is then in a new (write)
    transaction, where what it read earlier may have changed. False when the session already
    writes (PostgreSQL, or a slot taken before the use case started)."""
    deferred = _deferred(session)
    if deferred is None or deferred.begin is None:
        return False
    deferred.begin()
    return True


def _refuse_early_flush(session: Session, *_: Any) -> None:
    if _DEFERRED_WRITE in session.info:
        raise RuntimeError("a deferred write session flushed before its write slot")


@asynccontextmanager
async def write_phase(session: Session, *, now: bool = True) -> AsyncIterator[Callable[[], None]]:
    """The write slot of a session that ``defer_write`` marked; yields ``begin``, which the
    thread that runs the use case calls before its first write: it ends the read transaction
    (nothing to flush: reads only; the loaded objects stay, ``expire_on_commit=False``), binds
    the session to the write engine, so its next statement opens the write transaction
    (``BEGIN IMMEDIATE``), and runs what waited for it (``when_writing``).

    ``now``: wait for the slot here, in the event loop, before yielding (decision 0012).
    Otherwise the use case reads first and calls ``begin`` through :func:`start_writing`
    when it is ready to write, and ``begin`` waits for the slot from its thread (decision
    0013); a use case that never calls it never takes the slot. The slot is given back when
    the write transaction commits or, at the latest, on exit."""
    deferred = session.info[_DEFERRED_WRITE]
    gate = _gate_for(deferred.engine)
    held: list[Callable[[], None]] = []

    async def take() -> None:
        held.append(await gate.acquire())

    def on_commit(_: Session) -> None:
        held[0]()

    def begin() -> None:
        if not held:
            anyio.from_thread.run(take)
        if session.new or session.dirty or session.deleted:
            raise RuntimeError("a deferred write session changed data before its write slot")
        del session.info[_DEFERRED_WRITE]  # it writes from here on
        if session.in_transaction():
            session.commit()  # the read transaction's: before on_commit listens
        session.bind = deferred.engine
        event.listen(session, "after_commit", on_commit)
        for action in deferred.pending:
            action()

    try:
        if now:
            await take()
        else:
            deferred.begin = begin
        yield begin
    finally:
        session.info.pop(_DEFERRED_WRITE, None)
        if event.contains(session, "after_commit", on_commit):
            event.remove(session, "after_commit", on_commit)
        if held:
            held[0]()


@asynccontextmanager
async def _released_on_commit(
    gate: WriteGate, session: Session
) -> AsyncIterator[Callable[[], None] | None]:
    async with gate.hold() as release:

        def on_commit(_: Session) -> None:
            release()

        event.listen(session, "after_commit", on_commit)
        try:
            yield release
        finally:
            event.remove(session, "after_commit", on_commit)


def _engine_of(session: Session) -> Engine:
    bind = session.get_bind()
    return bind if isinstance(bind, Engine) else bind.engine


@asynccontextmanager
async def connection_slot(session: Session) -> AsyncIterator[None]:
    """Wait in the event loop until the process has fewer sessions open than its pool has
    connections.

    Sync routes run in a thread pool of 40; a request that waited for a pooled connection
    inside a thread would hold one, and under load every thread could end up waiting for a
    connection whose holder needs a thread to finish: nothing moves until the pool times out.
    """
    engine = _engine_of(session)
    slots = _slots.setdefault(asyncio.get_running_loop(), {})
    semaphore = slots.get(id(engine.pool))  # the write variant shares the engine's pool
    if semaphore is None:
        semaphore = slots[id(engine.pool)] = asyncio.Semaphore(POOL_SIZE + POOL_OVERFLOW)
    try:
        await asyncio.wait_for(semaphore.acquire(), SLOT_TIMEOUT_S)
    except TimeoutError:
        raise DatabaseBusy("no database connection within the timeout") from None
    try:
        yield
    finally:
        semaphore.release()
