"""The service's engine behind PgBouncer in transaction mode (deploy/pgbouncer, as compose runs
it): with ``APP_DATABASE_POOLER=transaction`` the statements of app.db.prepared run any number
of times from several connections over one server connection, and each transaction has the
statement and lock timeouts; without it, psycopg's server-side prepared statements collide.

PostgreSQL only (the pooler is PostgreSQL's); skipped without pgbouncer, failed then in CI.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from pydantic import ValidationError
from sqlalchemy import Engine, Integer, literal, select
from sqlalchemy.exc import DBAPIError

from app.db import migrations
from app.db.prepared import Prepared
from app.db.session import Timeouts, build_engine, pooled_connect_args
from app.settings import Settings, get_settings
from tests.conftest import postgres_base_url
from tests.reliability import harness
from tests.reliability.pooler import Pooler, require_pgbouncer

pytestmark = pytest.mark.postgres

# more than psycopg's prepare_threshold (5): a statement run this often is prepared on the
# server unless preparing is off
RUNS = 12
TIMEOUTS = Timeouts(statement_ms=4_321, lock_ms=1_234)
ONE = Prepared(select(literal(1, Integer).label("one")))


@pytest.fixture(scope="module")
def pooled_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A fresh database reached through PgBouncer with one server connection."""
    postgres_base_url()  # skip, or fail in CI, without PostgreSQL
    require_pgbouncer()
    workdir: Path = tmp_path_factory.mktemp("pooler")
    with harness.fresh_database("postgres", workdir) as url, Pooler(workdir, pool_size=1) as p:
        yield p.url(url)


def _alternate(engine: Engine) -> list[int]:
    """``ONE`` run RUNS times on each of two client connections, one transaction a run, the
    connections taking turns (the pooler lends both the same server connection)."""
    found = []
    with engine.connect() as first, engine.connect() as second:
        for _ in range(RUNS):
            for connection in (first, second):
                with connection.begin():
                    found.append(ONE.scalar(connection, {}))
    return found


def test_prepared_statements_run_through_a_transaction_pooler(pooled_url: str) -> None:
    engine = build_engine(pooled_url, timeouts=TIMEOUTS, pooler="transaction")
    try:
        assert _alternate(engine) == [1] * (2 * RUNS)
        with engine.connect() as connection:
            # the raw connection has preparing off, and every transaction its timeouts
            raw = connection.connection.dbapi_connection
            assert getattr(raw, "prepare_threshold", 0) is None
            for _ in range(3):
                with connection.begin():
                    statement = connection.exec_driver_sql("SHOW statement_timeout").scalar()
                    lock = connection.exec_driver_sql("SHOW lock_timeout").scalar()
                assert (statement, lock) == ("4321ms", "1234ms")
    finally:
        engine.dispose()


def test_a_direct_engine_collides_behind_a_transaction_pooler(pooled_url: str) -> None:
    """Why the setting exists: psycopg's default prepares statements on the server, which a
    transaction pooler shares between clients (or loses between transactions)."""
    engine = build_engine(pooled_url, timeouts=TIMEOUTS, pooler="none")
    try:
        with pytest.raises(DBAPIError, match="prepared statement"):
            _alternate(engine)
    finally:
        engine.dispose()


def test_the_pooler_setting() -> None:
    assert Settings(database_pooler="transaction").database_pooler == "transaction"
    assert Settings().database_pooler == "none"
    with pytest.raises(ValidationError):
        Settings(database_pooler="session")
    with pytest.raises(ValueError, match="psycopg"):
        build_engine("postgresql+psycopg2://u@127.0.0.1/x", pooler="transaction")


def test_migrations_run_through_a_transaction_pooler(
    pooled_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``bodycomp serve`` and ``create-token`` upgrade a database that is behind: through the
    pooler their migration engine prepares nothing on the server either."""
    assert pooled_connect_args(pooled_url, "transaction") == {"prepare_threshold": None}
    assert pooled_connect_args(pooled_url, "none") == {}
    assert pooled_connect_args("sqlite:///x.db", "transaction") == {}
    monkeypatch.setenv("APP_DATABASE_POOLER", "transaction")
    get_settings.cache_clear()
    try:
        migrations.upgrade_head(pooled_url)
        engine = build_engine(pooled_url)  # the setting's pooler
        try:
            with engine.connect() as connection:
                assert migrations.current_revisions(connection) == migrations.head_revisions()
                raw = connection.connection.dbapi_connection
                assert getattr(raw, "prepare_threshold", 0) is None
            assert _alternate(engine) == [1] * (2 * RUNS)
        finally:
            engine.dispose()
    finally:
        get_settings.cache_clear()
