"""Engine, sessions and the one write transaction (decision 0018).

SQLite is the embedded default for one process: its writers queue on one lock in that process
(``write_transaction``), then open ``BEGIN IMMEDIATE``, which also keeps another process (a
command run beside the server) from interleaving. PostgreSQL serves several workers and hosts:
there a write takes the subject's row lock. pysqlite's own transaction handling is switched off
on connect and SQLAlchemy emits BEGIN itself (the recipe from SQLAlchemy's SQLite dialect docs).
"""

from __future__ import annotations

import logging
import os
import stat
import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from app.db import repository
from app.db.models import Plan, Subject

logger = logging.getLogger("bodycomp.db")
SQLITE_BUSY_TIMEOUT_MS = 30_000
SQLITE_FILE_MODE = 0o600  # health data: the owner alone reads the database file
# Sessions open at once per process (requests beyond queue in the event loop, first come first
# served: app.turns). A request gives its session back before it computes for long (a forecast,
# an export's page), so the slots are taken for reads and writes; a write's replay holds one.
POOL_SIZE = 6
POOL_OVERFLOW = 2
SLOT_TIMEOUT_S = 30.0
IMMEDIATE = "sqlite_immediate"
POOLERS = ("none", "transaction")  # APP_DATABASE_POOLER: what stands between us and PostgreSQL
_WRITER = "bodycomp.writer"  # Session.info key of an SQLite database's writer lock


@dataclass(frozen=True, slots=True)
class Timeouts:
    """How long a database may take before a request gives up with 503 (PostgreSQL).

    ``connect_s``: opening a connection; ``statement_ms``: one statement on the server;
    ``lock_ms``: waiting for a row lock; ``tcp_user_ms``: unacknowledged data on an open
    connection (a database gone silent, as behind a network blackhole); ``margin_ms``: what
    the client waits beyond ``statement_ms`` for any answer of the database (a statement, a
    commit, a ping) before it closes the connection: a peer that acknowledges every packet
    but forwards nothing (a stalled proxy) is caught by this deadline alone."""

    connect_s: int = 3
    statement_ms: int = 15_000
    lock_ms: int = 10_000
    tcp_user_ms: int = 4_000
    margin_ms: int = 2_000

    @property
    def deadline_s(self) -> float:
        """The client's deadline on one wait for the database."""
        return (self.statement_ms + self.margin_ms) / 1000.0


class DatabaseBusy(Exception):
    """No connection slot, or no turn to write, came within the timeout."""


class SubjectGone(LookupError):
    """The subject a write was for was deleted before it took the subject's lock."""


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


def _is_sqlite(url: str) -> bool:
    return url.startswith("sqlite")


def sqlite_file(url: str) -> Path | None:
    """The database file a SQLite URL names; None for another engine or a memory database."""
    if not _is_sqlite(url):
        return None
    parsed = make_url(url)
    database = parsed.database
    if not database or database == ":memory:" or database.startswith("file:"):
        return None
    if parsed.query.get("mode") == "memory":
        return None
    return Path(database)


def create_private_sqlite_file(url: str) -> None:
    """Create a new SQLite database file as 0600 before SQLite opens it (sqlite3 would create
    it 0644 under the usual umask); SQLite gives its -wal and -shm files the database file's
    mode. An existing file is left as it is, with a warning when others may read it."""
    path = sqlite_file(url)
    if path is None:
        return
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, SQLITE_FILE_MODE)
    except FileExistsError:
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o077:
            logger.warning(
                "the SQLite database %s may be read by others (mode %04o); its mode is left "
                "as it is: chmod 600 it and its -wal and -shm files to make it private",
                path,
                mode,
            )
        return
    except OSError:
        return  # a missing folder, say: SQLite's own error names it when it connects
    try:
        os.fchmod(descriptor, SQLITE_FILE_MODE)  # exactly 0600, whatever the umask
    finally:
        os.close(descriptor)


def build_engine(
    url: str,
    *,
    echo: bool = False,
    timeouts: Timeouts | None = None,
    pool_size: int = POOL_SIZE,
    max_overflow: int = POOL_OVERFLOW,
    pooler: str | None = None,
) -> Engine:
    """The engine for ``url``: on SQLite a new database file created private (0600), the
    pragmas and the BEGIN recipe; on PostgreSQL the connect, statement, lock and TCP
    timeouts.

    ``pooler`` (default: the ``APP_DATABASE_POOLER`` setting) is ``"transaction"`` when the
    server is reached through PgBouncer in transaction mode, where each transaction may run on
    another server connection: psycopg then prepares no statement on the server (it does after
    a statement's fifth execution on a connection, ``prepare_threshold``; the next transaction
    would not find it), and the statement and lock timeouts are set in each transaction
    (``SET LOCAL``) rather than once per connection. ``"none"``, a direct connection, keeps
    both per connection. The statements of :mod:`app.db.prepared` are compiled in this process
    only and need nothing of the server's session."""
    # hide_parameters: a database error's message (logged with its traceback) never carries
    # the statement's values, which are health data
    options: dict[str, Any] = {"echo": echo, "hide_parameters": True}
    options.update(pool_size=pool_size, max_overflow=max_overflow)
    if _is_sqlite(url):
        if ":memory:" in url or "mode=memory" in url or url.rstrip("/") == "sqlite:":
            del options["pool_size"], options["max_overflow"]  # SQLAlchemy picks the pool
        create_private_sqlite_file(url)
        engine = create_engine(url, connect_args={"check_same_thread": False}, **options)
        event.listen(engine, "connect", _on_sqlite_connect)
        event.listen(engine, "begin", _on_sqlite_begin)
        return engine
    t = timeouts or Timeouts()
    pooled = _pooled(pooler)
    connect_args: dict[str, Any] = {}
    if url.startswith("postgresql"):
        connect_args = {
            "connect_timeout": t.connect_s,
            "tcp_user_timeout": t.tcp_user_ms,
            "keepalives": 1,
            "keepalives_idle": 5,
            "keepalives_interval": 2,
            "keepalives_count": 2,
        }
        connect_args.update(pooled_connect_args(url, pooler))
    # the pool's own wait for a connection is bounded too (the slots of app.turns come first)
    options["pool_timeout"] = SLOT_TIMEOUT_S
    engine = create_engine(url, pool_pre_ping=True, connect_args=connect_args, **options)
    if engine.dialect.name == "postgresql":
        if engine.dialect.driver == "psycopg":
            event.listen(engine, "do_connect", _deadline_connect(t.deadline_s))
        if pooled:
            event.listen(engine, "begin", _transaction_timeouts(t))
        else:
            event.listen(engine, "connect", _postgres_timeouts(t))
    return engine


def pooled_connect_args(url: str, pooler: str | None = None) -> dict[str, Any]:
    """The connect arguments a PostgreSQL URL needs behind a transaction pooler (``pooler``,
    default the ``APP_DATABASE_POOLER`` setting): psycopg never prepares on the server. Empty
    for a direct connection; also used by the migrations' own engine."""
    if not url.startswith("postgresql") or not _pooled(pooler):
        return {}
    if make_url(url).get_driver_name() != "psycopg":
        raise ValueError("a transaction pooler needs postgresql+psycopg")
    return {"prepare_threshold": None}


def _pooled(pooler: str | None) -> bool:
    if pooler is None:
        from app.settings import get_settings

        pooler = get_settings().database_pooler
    if pooler not in POOLERS:
        raise ValueError(f"pooler must be one of {', '.join(POOLERS)}, got {pooler!r}")
    return pooler == "transaction"


def _deadline_connect(deadline_s: float) -> Any:
    """A ``do_connect`` hook: psycopg connections whose every wait for the server (a statement,
    a fetch, a commit, a rollback, a ping) ends after ``deadline_s``, with the connection
    closed (its protocol state is unknown) and an ``OperationalError`` that the pool treats
    as a disconnect (503, ``Retry-After``).

    psycopg bounds a wait when given a timeout (``Connection.wait``, psycopg >= 3.2) but its
    cursors and commits pass none; libpq's keepalives and ``tcp_user_timeout`` cannot tell a
    stalled peer that acknowledges every packet from a slow statement, and the server's
    ``statement_timeout`` never starts on a statement that never reached it. Connecting is
    bounded by libpq's ``connect_timeout`` already. ``tests/reliability/test_stalled_database``
    holds this to a stalled forwarder (a psycopg upgrade that changes ``wait`` fails it)."""
    import psycopg
    from psycopg import errors as pg_errors

    wait_timeout = pg_errors._WaitTimeout  # what Connection.wait raises past its timeout

    class DeadlineConnection(psycopg.Connection):
        def wait(self, gen: Any, interval: Any = None, timeout: float | None = None) -> Any:
            kwargs: dict[str, Any] = {"timeout": deadline_s if timeout is None else timeout}
            if interval is not None:
                kwargs["interval"] = interval
            try:
                return super().wait(gen, **kwargs)
            except wait_timeout:
                self.close()
                raise psycopg.OperationalError(
                    f"the database did not answer within {deadline_s:g} s; connection closed"
                ) from None

    def do_connect(_dialect: Any, _record: Any, cargs: Any, cparams: Any) -> Any:
        return DeadlineConnection.connect(*cargs, **cparams)

    return do_connect


def _postgres_timeouts(t: Timeouts) -> Any:
    def on_connect(dbapi_connection: Any, _record: Any) -> None:
        # a statement or a row lock waited for past its timeout fails (503, retry)
        with dbapi_connection.cursor() as cursor:
            cursor.execute(f"SET statement_timeout = {int(t.statement_ms)}")
            cursor.execute(f"SET lock_timeout = {int(t.lock_ms)}")
        dbapi_connection.commit()

    return on_connect


def _transaction_timeouts(t: Timeouts) -> Any:
    """A ``begin`` hook: the timeouts of :func:`_postgres_timeouts` for this transaction only,
    in one statement, for a server connection that a pooler lends for one transaction."""
    sql = (
        f"SELECT set_config('statement_timeout', '{int(t.statement_ms)}', true), "
        f"set_config('lock_timeout', '{int(t.lock_ms)}', true)"
    )

    def on_begin(connection: Connection) -> None:
        connection.exec_driver_sql(sql)

    return on_begin


def build_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded values after commit (responses are built after the commit);
    on SQLite they share the database's writer lock (one per engine)."""
    info: dict[str, Any] = {}
    if engine.dialect.name == "sqlite":
        info[_WRITER] = _writer_lock(engine)
    return sessionmaker(bind=engine, expire_on_commit=False, info=info)


_writers: weakref.WeakKeyDictionary[Any, threading.Lock] = weakref.WeakKeyDictionary()
_writers_guard = threading.Lock()


def _writer_lock(engine: Engine) -> threading.Lock:
    # by pool: engines that share a pool share one database
    with _writers_guard:
        return _writers.setdefault(engine.pool, threading.Lock())


@contextmanager
def write_transaction(
    session: Session, subject: Subject | None = None, *, wait_s: float = SLOT_TIMEOUT_S
) -> Iterator[Plan | None]:
    """The one write transaction of a use case: commits when the block ends, rolls back if it
    raises. With ``subject``, the subject's lock is taken first and the subject re-read (with
    its current plan, which is yielded; :class:`SubjectGone` if it was deleted meanwhile).

    The reads the request made before (its caller, its subject) end here. On SQLite the
    writers of the process queue for the database's lock, then begin ``BEGIN IMMEDIATE``;
    on PostgreSQL the subject's row lock serialises the writes of one subject."""
    if session.in_transaction():
        session.commit()  # the request's reads so far: nothing to flush
    writer: threading.Lock | None = session.info.get(_WRITER)
    if writer is not None and not writer.acquire(timeout=wait_s):
        raise DatabaseBusy("no turn to write within the timeout")
    try:
        session.connection(execution_options={IMMEDIATE: True})
        plan = None
        if subject is not None:
            try:
                plan = repository.lock_subject_with_plan(session, subject)
            except LookupError as exc:
                raise SubjectGone("no such subject") from exc
            if subject.deleted_at is not None:
                raise SubjectGone("no such subject")
        yield plan
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        if writer is not None:
            writer.release()
