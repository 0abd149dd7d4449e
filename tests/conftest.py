"""Shared fixtures: one migrated database per engine and run, the app with its lifespan, and
tokens for every role.

API tests run the production path: every request opens its own session through the app's
``get_session`` and writes through ``write_transaction``, as under ``bodycomp serve``. The test's
own ``db_session`` (for set-up and for looking at what was stored) commits for real; every row
is deleted after the test. Repository unit tests may use ``savepoint_session`` instead.

Engines: SQLite always; PostgreSQL when BODYCOMP_TEST_POSTGRES_URL is set (skipped when it is
not, failed when BODYCOMP_REQUIRE_POSTGRES=1 and the server is missing or unreachable). Each
run works in a fresh PostgreSQL schema that it drops at the end, so runs never collide.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import Engine, create_engine, delete, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from app.db.base import Base
from app.db.migrations import upgrade_head
from app.db.models import ApiToken
from app.db.session import build_engine
from app.main import create_app
from app.services import auth
from app.settings import Settings
from tests.support import bearer, mint_device_token, subject_payload

POSTGRES_URL_ENV = "BODYCOMP_TEST_POSTGRES_URL"
REQUIRE_POSTGRES_ENV = "BODYCOMP_REQUIRE_POSTGRES"
ENGINES = ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]
DASHBOARD_ORIGIN = "https://dashboard.example"


def postgres_base_url() -> str:
    """The PostgreSQL URL to test against, or skip/fail per the environment."""
    url = os.environ.get(POSTGRES_URL_ENV, "").strip()
    required = os.environ.get(REQUIRE_POSTGRES_ENV) == "1"
    if not url:
        reason = f"PostgreSQL tests need {POSTGRES_URL_ENV} (e.g. postgresql+psycopg://postgres@127.0.0.1:5432/test)"
        if required:
            pytest.fail(f"{REQUIRE_POSTGRES_ENV}=1 but {reason}")
        pytest.skip(reason)
    probe = create_engine(url, connect_args={"connect_timeout": 5})
    try:
        with probe.connect() as connection:
            connection.execute(text("SELECT 1"))
    except OperationalError as exc:
        where = make_url(url).render_as_string(hide_password=True)
        message = f"PostgreSQL at {where} is unreachable: {exc.orig}"
        if required:
            pytest.fail(f"{REQUIRE_POSTGRES_ENV}=1 and {message}")
        pytest.skip(message)
    finally:
        probe.dispose()
    return url


@contextmanager
def fresh_postgres_schema(base_url: str) -> Iterator[str]:
    """A URL whose search_path is a new, empty schema (dropped on exit)."""
    schema = f"bc_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = make_url(base_url).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
        admin.dispose()


@contextmanager
def empty_database(kind: str, directory: Path) -> Iterator[str]:
    """The URL of a new, empty database of ``kind`` ("sqlite" or "postgres")."""
    if kind == "sqlite":
        yield f"sqlite:///{directory / f'{uuid.uuid4().hex}.db'}"
        return
    with fresh_postgres_schema(postgres_base_url()) as url:
        yield url


@pytest.fixture(scope="session", params=ENGINES)
def database_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """One migrated database per engine for the whole run (migrations via Alembic's API)."""
    with empty_database(request.param, tmp_path_factory.mktemp("db")) as url:
        upgrade_head(url)
        yield url


@pytest.fixture(scope="session")
def engine(database_url: str) -> Iterator[Engine]:
    engine = build_engine(database_url)
    yield engine
    engine.dispose()


@pytest.fixture
def savepoint_session(engine: Engine) -> Iterator[Session]:
    """A session inside an outer transaction that is rolled back after the test (repository
    unit tests only).

    Commits in the code under test only release a SAVEPOINT (on SQLite this needs the
    pysqlite recipe in app/db/session.py), so nothing outlives the test.
    """
    connection = engine.connect()
    outer = connection.begin()
    session = Session(
        bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False
    )
    try:
        yield session
    finally:
        session.close()
        outer.rollback()
        connection.close()


@pytest.fixture(scope="session")
def app(database_url: str) -> FastAPI:
    settings = Settings(database_url=database_url, cors_origins=[DASHBOARD_ORIGIN])
    return create_app(settings)


@pytest.fixture(scope="session")
def running_client(app: FastAPI) -> Iterator[TestClient]:
    """The TestClient entered once per engine, so the lifespan (allocator build) runs once."""
    with TestClient(app) as client:
        yield client


def delete_all_rows(engine: Engine) -> None:
    """Empty every table of the schema (children first)."""
    with engine.begin() as connection:
        if connection.dialect.name == "postgresql":
            names = ", ".join(f'"{t.name}"' for t in Base.metadata.sorted_tables)
            connection.execute(text(f"TRUNCATE {names}"))
            return
        connection.exec_driver_sql("PRAGMA defer_foreign_keys=ON")  # principals <-> subjects
        for table in reversed(Base.metadata.sorted_tables):
            connection.execute(delete(table))


@pytest.fixture
def db_session(running_client: TestClient, app: FastAPI) -> Iterator[Session]:
    """A session of the app's own sessionmaker for set-up and inspection; it commits for real,
    and every row is deleted after the test."""
    session: Session = app.state.sessionmaker()
    try:
        yield session
    finally:
        session.close()
        delete_all_rows(app.state.engine)


@pytest.fixture
def client(running_client: TestClient, db_session: Session) -> Iterator[TestClient]:
    """The client of the app as served. Before each request the test's ``db_session`` commits
    (so its set-up is visible to the request) and after it forgets what it loaded (so it reads
    what the request stored)."""

    def before(_: Any) -> None:
        db_session.commit()

    def after(_: Any) -> None:
        db_session.expire_all()

    running_client.headers.clear()
    hooks = running_client.event_hooks
    running_client.event_hooks = {"request": [before], "response": [after]}
    try:
        yield running_client
    finally:
        running_client.event_hooks = hooks


# payloads and tokens


@pytest.fixture
def admin_token(db_session: Session) -> str:
    return auth.create_token(db_session, "admin", "admin")[1]


@pytest.fixture
def clinician_token(db_session: Session) -> str:
    return auth.create_token(db_session, "clinician", "dr-one")[1]


@pytest.fixture
def other_clinician_token(db_session: Session) -> str:
    return auth.create_token(db_session, "clinician", "dr-two")[1]


@pytest.fixture
def make_subject(client: TestClient) -> Callable[..., dict[str, Any]]:
    """Create a subject through the API as the clinician holding ``token``."""

    def make(token: str, **changes: Any) -> dict[str, Any]:
        response = client.post(
            "/v1/subjects", json=subject_payload(**changes), headers=bearer(token)
        )
        assert response.status_code == 201, response.text
        body: dict[str, Any] = response.json()
        return body

    return make


@pytest.fixture
def subject(make_subject: Callable[..., dict[str, Any]], clinician_token: str) -> dict[str, Any]:
    """A subject of the first clinician."""
    return make_subject(clinician_token)


@pytest.fixture
def other_subject(
    make_subject: Callable[..., dict[str, Any]], other_clinician_token: str
) -> dict[str, Any]:
    """A subject of the second clinician."""
    return make_subject(other_clinician_token)


@pytest.fixture
def device_token(client: TestClient, clinician_token: str, subject: dict[str, Any]) -> str:
    """A device token bound to ``subject``."""
    return mint_device_token(client, clinician_token, subject["id"])


@pytest.fixture
def other_device_token(
    client: TestClient, other_clinician_token: str, other_subject: dict[str, Any]
) -> str:
    """A device token bound to ``other_subject``."""
    return mint_device_token(client, other_clinician_token, other_subject["id"])


@pytest.fixture
def callers(
    db_session: Session,
    admin_token: str,
    clinician_token: str,
    other_clinician_token: str,
    device_token: str,
    other_device_token: str,
) -> dict[str, dict[str, str]]:
    """Request headers for every kind of caller the authorization matrices use: each role, the
    other owner's clinician and device, no token, a revoked token and an expired one."""
    _, revoked = auth.create_token(db_session, "clinician", "dr-revoked")
    row = db_session.scalars(
        select(ApiToken).where(ApiToken.token_hash == auth.hash_secret(revoked))
    ).one()
    row.revoked_at = row.created_at
    db_session.commit()
    # the first clinician's own principal, with a token that has just expired
    _, expired = auth.create_token(db_session, "clinician", "dr-one", timedelta(seconds=-1))
    tokens = {
        "admin": admin_token,
        "clinician": clinician_token,
        "other_clinician": other_clinician_token,
        "device": device_token,
        "other_device": other_device_token,
        "revoked": revoked,
        "expired": expired,
    }
    headers = {name: bearer(secret) for name, secret in tokens.items()}
    headers["none"] = {}
    return headers
