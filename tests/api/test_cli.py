"""The ``bodycomp`` service verbs: migrate, create-token (token alone on the last stdout
line, usable at once), serve (migrates, then runs uvicorn on the app factory)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, inspect

from app import cli
from app.main import create_app
from app.settings import Settings, get_settings
from tests.support import bearer


@pytest.fixture
def database_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    monkeypatch.setenv("DATABASE_URL", url)
    get_settings.cache_clear()
    yield url
    get_settings.cache_clear()


def _tables(url: str) -> set[str]:
    engine = create_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_migrate_creates_the_schema(database_file: str) -> None:
    assert cli.main(["migrate"]) == 0
    assert "subjects" in _tables(database_file)


def test_create_token_prints_a_working_token_last(
    database_file: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["create-token", "--role", "admin", "--name", "root"]) == 0
    token = capsys.readouterr().out.strip().splitlines()[-1]
    assert token.startswith("bct_")
    with TestClient(create_app(Settings(database_url=database_file))) as client:
        response = client.post("/v1/principals", json={"name": "Dr CLI"}, headers=bearer(token))
    assert response.status_code == 201, response.text


def test_create_token_reuses_the_named_principal(
    database_file: str, capsys: pytest.CaptureFixture[str]
) -> None:
    cli.main(["create-token", "--role", "clinician", "--name", "dr-a"])
    first = capsys.readouterr().err
    cli.main(["create-token", "--role", "clinician", "--name", "dr-a"])
    second = capsys.readouterr().err
    assert first.split("(")[1] == second.split("(")[1]  # same principal id


def test_create_token_refuses_other_roles(database_file: str) -> None:
    with pytest.raises(SystemExit):
        cli.main(["create-token", "--role", "device"])


def test_serve_migrates_then_runs_the_factory(
    database_file: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[tuple[Any, dict[str, Any]]] = []
    monkeypatch.setattr("uvicorn.run", lambda *a, **k: calls.append((a, k)))
    assert cli.main(["serve", "--port", "8123"]) == 0
    assert "subjects" in _tables(database_file)
    (args, kwargs) = calls[0]
    assert args == ("app.main:create_app",)
    assert kwargs["factory"] is True
    assert (kwargs["host"], kwargs["port"]) == ("127.0.0.1", 8123)


def test_serve_refuses_several_workers_on_sqlite(
    database_file: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    calls: list[Any] = []
    monkeypatch.setattr("uvicorn.run", lambda *a, **k: calls.append(k))
    assert cli.main(["serve", "--no-migrate", "--workers", "2"]) == 2
    assert calls == []
    error = capsys.readouterr().err
    assert error.startswith("error: SQLite serves one process")
    assert "PostgreSQL" in error


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        ([], None),  # one worker: connections live as long as their clients keep them
        (["--workers", "2"], cli.CONNECTION_MAX_AGE_S),  # several: clients spread again
        (["--workers", "2", "--connection-max-age", "0"], None),
        (["--connection-max-age", "30"], 30),
    ],
)
def test_serve_limits_a_connections_age_with_several_workers(
    database_file: str, monkeypatch: pytest.MonkeyPatch, argv: list[str], expected: int | None
) -> None:
    # several workers need PostgreSQL (nothing connects: uvicorn.run is replaced)
    monkeypatch.setenv("DATABASE_URL", "postgresql+psycopg://nobody@127.0.0.1:1/none")
    get_settings.cache_clear()
    calls: list[dict[str, Any]] = []
    monkeypatch.setattr("uvicorn.run", lambda *a, **k: calls.append(k))
    assert cli.main(["serve", "--no-migrate", *argv]) == 0
    assert calls[0]["limit_connection_max_age"] == expected
