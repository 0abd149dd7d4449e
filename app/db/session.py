"""Engine and session factories. SQLite gets its connect pragmas and explicit transactions.

pysqlite's own transaction handling neither emits BEGIN before every statement nor supports
SAVEPOINT properly, so (the recipe from SQLAlchemy's SQLite dialect docs) the driver's
handling is switched off on connect and SQLAlchemy emits BEGIN itself. A connection carrying
the execution option ``sqlite_immediate=True`` begins with ``BEGIN IMMEDIATE``: that takes the
write lock up front, so concurrent writers queue on ``busy_timeout`` instead of failing when
a read transaction later tries to write.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 30_000
IMMEDIATE = "sqlite_immediate"


def _on_sqlite_connect(dbapi_connection: Any, _record: Any) -> None:
    dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN, not pysqlite
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
    finally:
        cursor.close()


def _on_sqlite_begin(connection: Connection) -> None:
    immediate = connection.get_execution_options().get(IMMEDIATE, False)
    connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


def build_engine(url: str, *, echo: bool = False) -> Engine:
    """Create the engine for ``url``; on SQLite install the pragmas and the BEGIN recipe."""
    if url.startswith("sqlite"):
        engine = create_engine(url, echo=echo, connect_args={"check_same_thread": False})
        event.listen(engine, "connect", _on_sqlite_connect)
        event.listen(engine, "begin", _on_sqlite_begin)
        return engine
    return create_engine(url, echo=echo, pool_pre_ping=True)


def build_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded values after commit (responses are built after the commit)."""
    return sessionmaker(bind=engine, expire_on_commit=False)


def begin_write(session: Session) -> None:
    """Open the session's transaction as a write transaction (``BEGIN IMMEDIATE`` on SQLite).

    Call before the first statement; a session already in a transaction is left as it is.
    """
    if not session.in_transaction():
        session.connection(execution_options={IMMEDIATE: True})
