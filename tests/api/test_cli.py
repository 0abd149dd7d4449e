"""The ``bodycomp`` service verbs: migrate, create-token (token alone on the last stdout
line, usable at once), serve (migrates, then runs uvicorn on the app factory)."""

from __future__ import annotations

import argparse
import csv
import io
import json
import subprocess
import sys
from collections.abc import Iterator
from datetime import timedelta
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, inspect, select
from sqlalchemy.orm import Session

from app import cli
from app.db.models import ApiToken
from app.main import create_app
from app.services import auth
from app.settings import Settings, get_settings
from tests.conftest import ENGINES, empty_database, postgres_base_url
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


def _expiry_of(url: str, secret: str) -> timedelta | None:
    """The stored lifetime of the token ``secret`` (expiry minus creation)."""
    engine = create_engine(url)
    try:
        with Session(engine) as session:
            token = session.scalars(
                select(ApiToken).where(ApiToken.token_hash == auth.hash_secret(secret))
            ).one()
            if token.expires_at is None:
                return None
            return token.expires_at - token.created_at
    finally:
        engine.dispose()


@pytest.fixture(params=ENGINES)
def any_database(
    request: pytest.FixtureRequest, tmp_path: Path, env: pytest.MonkeyPatch
) -> Iterator[str]:
    """A fresh database of each engine, named by DATABASE_URL."""
    with empty_database(request.param, tmp_path) as url:
        env.setenv("DATABASE_URL", url)
        yield url


@pytest.mark.parametrize(("setting", "days"), [(None, 365), ("7", 7)])
def test_create_token_without_an_expiry_gets_the_default_lifetime(
    any_database: str,
    env: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    setting: str | None,
    days: int,
) -> None:
    if setting is not None:
        env.setenv("APP_TOKEN_LIFETIME_DAYS", setting)
    assert cli.main(["create-token", "--role", "admin"]) == 0
    secret = capsys.readouterr().out.strip().splitlines()[-1]
    assert _expiry_of(any_database, secret) == timedelta(days=days)


def test_create_token_takes_an_explicit_lifetime(
    any_database: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["create-token", "--role", "admin", "--expires-in-days", "3"]) == 0
    secret = capsys.readouterr().out.strip().splitlines()[-1]
    assert _expiry_of(any_database, secret) == timedelta(days=3)


def test_the_demo_token_gets_the_default_lifetime(
    any_database: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["demo", "--days", "1"]) == 0
    secret = capsys.readouterr().out.strip().splitlines()[-1]
    assert _expiry_of(any_database, secret) == timedelta(days=365)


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
    assert args == ("app.server:create_served_app",)
    assert kwargs["factory"] is True
    assert (kwargs["host"], kwargs["port"]) == ("127.0.0.1", 8123)


def test_serve_runs_stock_uvicorn_with_the_settings_limits(
    database_file: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # decisions 0021 and 0035: uvicorn's own limits come from the settings; uvicorn's own
    # access line (which records query strings) is off, the application's JSON line is the
    # only one
    monkeypatch.setenv("APP_MAX_CONNECTIONS", "77")
    monkeypatch.setenv("APP_SHUTDOWN_GRACE_S", "9")
    monkeypatch.setenv("APP_MAX_HEADER_BYTES", "8192")
    monkeypatch.setenv("APP_KEEP_ALIVE_S", "7")
    get_settings.cache_clear()
    calls: list[dict[str, Any]] = []
    monkeypatch.setattr("uvicorn.run", lambda *a, **k: calls.append(k))
    assert cli.main(["serve", "--no-migrate"]) == 0
    kwargs = calls[0]
    assert kwargs["http"] == "h11"
    assert kwargs["h11_max_incomplete_event_size"] == 8192
    assert kwargs["timeout_keep_alive"] == 7
    assert kwargs["access_log"] is False
    assert kwargs["limit_concurrency"] == 77
    assert kwargs["timeout_graceful_shutdown"] == 9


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
    # several workers need PostgreSQL: serve checks that it answers (uvicorn.run is replaced)
    monkeypatch.setenv("DATABASE_URL", postgres_base_url())
    get_settings.cache_clear()
    calls: list[dict[str, Any]] = []
    monkeypatch.setattr("uvicorn.run", lambda *a, **k: calls.append(k))
    assert cli.main(["serve", "--no-migrate", *argv]) == 0
    assert calls[0]["limit_connection_max_age"] == expected


# ordinary mistakes: one `error:` line on stderr, exit code 2, no traceback


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    return lines[0]


@pytest.fixture
def env(monkeypatch: pytest.MonkeyPatch) -> Iterator[pytest.MonkeyPatch]:
    """Settings from the variables a test sets (read afresh)."""
    get_settings.cache_clear()
    yield monkeypatch
    get_settings.cache_clear()


def test_version_is_the_installed_packages(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out == f"bodycomp {metadata.version('bodycomp')}\n"


@pytest.mark.parametrize("days", ["-5", "0", "3651", "ten"])
def test_demo_days_outside_1_to_3650_is_one_error_line(
    database_file: str, capsys: pytest.CaptureFixture[str], days: str
) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["demo", "--days", days])
    assert exit_.value.code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "argument --days: expected an integer from 1 to 3650" in line
    assert "subjects" not in _tables(database_file)  # refused before touching the database


def test_demo_says_what_it_is_doing_while_it_runs(
    database_file: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["demo", "--days", "3"]) == 0
    captured = capsys.readouterr()
    assert "demo: simulating and storing 3 days" in captured.err
    assert captured.out.strip().startswith("bct_")


@pytest.mark.parametrize(("argv", "option"), [
    (["serve", "--port", "0"], "--port"),
    (["serve", "--workers", "0"], "--workers"),
    (["serve", "--connection-max-age", "-1"], "--connection-max-age"),
    (["create-token", "--role", "admin", "--expires-in-days", "0"], "--expires-in-days"),
    (["create-token", "--role", "admin", "--name", "dr\x1bone"], "--name"),
    (["create-token", "--role", "admin", "--name", "dr\none"], "--name"),
    (["create-token", "--role", "admin", "--name", "n" * 201], "--name"),
    ([], "command"),
])  # fmt: skip
def test_a_bad_argument_is_one_error_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], option: str
) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 2
    assert option in _one_error_line(capsys.readouterr().err)


def test_a_mistake_in_a_real_process_exits_2_without_a_traceback() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "app.cli", "demo", "--days", "-5"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    _one_error_line(done.stderr)


@pytest.mark.parametrize("kind", ["missing", "folder"])
def test_forecast_of_a_file_it_cannot_read_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    path = tmp_path / "nowhere.json" if kind == "missing" else tmp_path
    assert cli.main(["forecast", str(path)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    reason = "No such file or directory" if kind == "missing" else "Is a directory"
    assert line == f"error: cannot read {path}: {reason}"


UNREACHABLE = {
    # nothing listens on port 1: the connection is refused at once
    "postgresql": "postgresql+psycopg://postgres:s3cret@127.0.0.1:1/bodycomp",
    "sqlite": "sqlite:////nonexistent-folder/bodycomp.db",
}
SERVICE_COMMANDS = [
    ["serve"],
    ["serve", "--no-migrate"],
    ["migrate"],
    ["create-token", "--role", "admin"],
    ["demo", "--days", "1"],
]


@pytest.mark.parametrize("engine", sorted(UNREACHABLE))
@pytest.mark.parametrize("argv", SERVICE_COMMANDS, ids=" ".join)
def test_an_unreachable_database_is_one_error_line(
    env: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], argv: list[str], engine: str
) -> None:
    env.setenv("DATABASE_URL", UNREACHABLE[engine])
    env.setattr("uvicorn.run", lambda *a, **k: pytest.fail("served without a database"))
    assert cli.main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("error: cannot use the database at ")
    assert "s3cret" not in line  # the password is not printed
    if engine == "sqlite":
        assert "unable to open database file" in line


@pytest.mark.parametrize("scheme", ["postgres", "postgresql"])
@pytest.mark.parametrize("argv", SERVICE_COMMANDS, ids=" ".join)
def test_a_postgres_url_without_the_driver_says_which_to_use(
    env: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], argv: list[str], scheme: str
) -> None:
    env.setenv("DATABASE_URL", f"{scheme}://postgres@127.0.0.1:5432/bodycomp")
    assert cli.main(argv) == 2
    assert "use postgresql+psycopg://" in _one_error_line(capsys.readouterr().err)


def test_a_database_url_that_is_no_url_is_one_error_line(
    env: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    env.setenv("DATABASE_URL", "bodycomp.db")
    assert cli.main(["migrate"]) == 2
    assert "DATABASE_URL is not a database URL" in _one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize("argv", SERVICE_COMMANDS, ids=" ".join)
def test_a_bad_log_level_names_the_variable_and_the_choices(
    database_file: str, env: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    argv: list[str],
) -> None:  # fmt: skip
    env.setenv("APP_LOG_LEVEL", "loud")
    env.setattr("uvicorn.run", lambda *a, **k: pytest.fail("served with a bad log level"))
    assert cli.main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line == (
        "error: APP_LOG_LEVEL must be one of DEBUG, INFO, WARNING, ERROR, CRITICAL, got 'loud'"
    )


def test_a_log_level_in_lower_case_is_accepted(database_file: str, env: pytest.MonkeyPatch) -> None:
    env.setenv("APP_LOG_LEVEL", "debug")
    calls: list[dict[str, Any]] = []
    env.setattr("uvicorn.run", lambda *a, **k: calls.append(k))
    assert cli.main(["serve", "--no-migrate"]) == 0
    assert calls[0]["log_level"] == "debug"


def test_an_invalid_setting_is_one_error_line(
    database_file: str, env: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    env.setenv("APP_PAGE_SIZE_MAX", "many")
    assert cli.main(["migrate"]) == 2
    assert "page_size_max" in _one_error_line(capsys.readouterr().err)


# help text


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {"bodycomp": parser, **sub.choices}


@pytest.mark.parametrize("name", sorted(_subparsers()))
def test_help_shows_every_options_default_without_markup(name: str) -> None:
    parser = _subparsers()[name]
    text = parser.format_help()
    assert [m for m in ("`", ":func:", ":class:", ".. ") if m in text] == [], text
    formatter = parser._get_formatter()
    for action in parser._actions:
        if not action.option_strings or action.nargs == 0 or action.required:
            continue  # positionals, flags (--help, --version), required options
        if action.default is None and name == "simulate":
            continue  # "the scenario's value": that text belongs to the simulator's options
        shown = formatter._expand_help(action)
        assert "default" in shown, (name, action.option_strings, shown)
        if action.default is not None:
            assert str(action.default) in shown, (name, action.option_strings, shown)


def test_the_demo_default_is_the_services() -> None:
    from app.services.demo import DEMO_DAYS

    assert cli.DEMO_DAYS == DEMO_DAYS


# forecast output formats

FORECAST_REQUEST = {
    "baseline": {"weight_kg": 100, "fat_mass_kg": 30, "lean_mass_kg": 45, "ecf_kg": 25,
                 "energy_intake_kcal": 3500, "activity_delta": 0},
    "days": 3,
    "schedule": [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 5}],
}  # fmt: skip


def _forecast(tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str) -> str:
    request = tmp_path / "request.json"
    request.write_text(json.dumps(FORECAST_REQUEST))
    assert cli.main(["forecast", "--format", fmt, str(request)]) == 0
    return capsys.readouterr().out


def test_forecast_csv_is_a_header_and_a_row_a_day(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    as_json = json.loads(_forecast(tmp_path, capsys, "json"))
    rows = list(csv.reader(io.StringIO(_forecast(tmp_path, capsys, "csv"))))
    assert rows[0] == ["day", "weight_kg", "fat_mass_kg", "lean_mass_kg", "ecf_kg"]
    assert [int(r[0]) for r in rows[1:]] == as_json["day"]
    assert [float(r[1]) for r in rows[1:]] == pytest.approx(as_json["weight_kg"], abs=0.005)
    assert float(rows[-1][2]) < float(rows[1][2])  # a 500 kcal deficit loses fat


def test_forecast_table_aligns_its_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = _forecast(tmp_path, capsys, "table").splitlines()
    assert lines[0].split() == ["day", "weight_kg", "fat_mass_kg", "lean_mass_kg", "ecf_kg"]
    assert len(lines) == 1 + len(json.loads(_forecast(tmp_path, capsys, "json"))["day"])
    assert len({len(line) for line in lines}) == 1
    assert lines[1].split()[1] == "100.00"


def test_forecast_refuses_an_unknown_format(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["forecast", "--format", "xml", str(tmp_path)])
    assert exit_.value.code == 2
    assert "--format" in _one_error_line(capsys.readouterr().err)


def test_alerts_sweep_is_idempotent_and_prints_its_counts(
    database_file: str, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    assert cli.main(["demo", "--days", "3"]) == 0
    capsys.readouterr()
    assert cli.main(["alerts-sweep"]) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["subjects"] == 1
    assert cli.main(["alerts-sweep"]) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again == {**first, "raised": 0, "resolved": 0, "updated": 0}
