"""Problem documents everywhere: unknown routes, bad JSON, non-finite numbers, big bodies,
core errors, unexpected exceptions; request ids, security headers and CORS."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from app.core import errors as core_errors
from app.db.models import DayLog
from app.main import create_app
from app.settings import Settings
from tests.conftest import DASHBOARD_ORIGIN
from tests.support import PROBLEM_JSON, assert_problem, bearer, error_locs


def _day_url(subject: dict[str, Any]) -> str:
    return f"/v1/subjects/{subject['id']}/days/{subject['baseline']['date']}"


def test_unknown_route_is_a_not_found_problem(client: TestClient) -> None:
    body = assert_problem(client.get("/v1/nothing-here"), 404, "/problems/not-found")
    assert body["instance"] == "/v1/nothing-here"


def test_wrong_method_is_a_method_not_allowed_problem(client: TestClient) -> None:
    assert_problem(client.put("/healthz"), 405, "/problems/method-not-allowed")


@pytest.mark.parametrize("raw", ["NaN", "Infinity", "-Infinity", "1e309"])
def test_non_finite_number_in_body_is_422_and_stores_nothing(
    client: TestClient,
    subject: dict[str, Any],
    clinician_token: str,
    db_session: Session,
    raw: str,
) -> None:
    response = client.put(
        _day_url(subject),
        content=f'{{"weight_kg": {raw}}}',
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["body", "weight_kg"] in error_locs(body)
    assert db_session.scalar(select(func.count()).select_from(DayLog)) == 0


def test_invalid_json_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    response = client.put(
        _day_url(subject),
        content=b'{"weight_kg": 80',
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    assert_problem(response, 422, "/problems/validation-error")


def test_validation_problem_never_echoes_the_input(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    response = client.put(
        _day_url(subject), json={"weight_kg": 412.345}, headers=bearer(clinician_token)
    )
    assert_problem(response, 422, "/problems/validation-error")
    assert "412.345" not in response.text


def test_body_over_the_limit_is_413(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    padding = "x" * (1024 * 1024)
    response = client.put(
        _day_url(subject),
        content=f'{{"note": "{padding}"}}',
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    assert_problem(response, 413, "/problems/payload-too-large")
    assert db_session.scalar(select(func.count()).select_from(DayLog)) == 0


def test_chunked_body_over_the_limit_is_413(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    def chunks() -> Iterator[bytes]:
        for _ in range(20):
            yield b" " * 65536

    response = client.put(
        _day_url(subject),
        content=chunks(),
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    assert_problem(response, 413, "/problems/payload-too-large")


def test_request_id_is_echoed_in_header_and_problem(client: TestClient) -> None:
    response = client.get("/v1/nothing", headers={"X-Request-ID": "abc-123"})
    body = assert_problem(response, 404, "/problems/not-found")
    assert body["request_id"] == "abc-123"


def test_malformed_request_id_is_replaced(client: TestClient) -> None:
    response = client.get("/healthz", headers={"X-Request-ID": "bad id with spaces"})
    assert response.headers["x-request-id"] != "bad id with spaces"
    assert len(response.headers["x-request-id"]) == 32


def test_security_headers_on_every_response(client: TestClient) -> None:
    headers = client.get("/healthz").headers
    assert headers["x-content-type-options"] == "nosniff"
    assert headers["x-frame-options"] == "DENY"
    assert headers["referrer-policy"] == "no-referrer"
    assert "default-src 'none'" in headers["content-security-policy"]
    assert headers["cache-control"] == "no-store"


def test_cors_allows_the_configured_origin_only(client: TestClient) -> None:
    preflight = {"Access-Control-Request-Method": "GET", "Origin": DASHBOARD_ORIGIN}
    allowed = client.options("/v1/subjects", headers=preflight)
    assert allowed.headers["access-control-allow-origin"] == DASHBOARD_ORIGIN
    other = client.options("/v1/subjects", headers={**preflight, "Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in other.headers


def test_access_log_has_ids_and_no_health_values(
    client: TestClient,
    subject: dict[str, Any],
    clinician_token: str,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level("INFO", logger="bodycomp.access")
    client.put(_day_url(subject), json={"weight_kg": 97.25}, headers=bearer(clinician_token))
    lines = [r.getMessage() for r in caplog.records if r.name == "bodycomp.access"]
    assert lines
    assert '"method": "PUT"' in lines[-1]
    assert '"status": 200' in lines[-1]
    assert '"principal_id": "' in lines[-1]
    assert "97.25" not in "".join(lines)


# handlers exercised through a throwaway app with failing routes


@pytest.fixture(scope="module")
def failing_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    url = f"sqlite:///{tmp_path_factory.mktemp('failing') / 'x.db'}"
    app: FastAPI = create_app(Settings(database_url=url))
    raising: dict[str, Exception] = {
        "param": core_errors.ParameterError("fat_mass_kg", "must be below the weight"),
        "plan": core_errors.PlanError("target_kg", "too fast"),
        "infeasible": core_errors.InfeasibleAllocation("no u within bounds"),
        "solver": core_errors.SolverFailure("clarabel stalled"),
        "bug": RuntimeError("secret internals"),
        "integrity": IntegrityError("INSERT ...", {}, Exception("duplicate key")),
        "busy": OperationalError("BEGIN IMMEDIATE", {}, Exception("database is locked")),
    }

    @app.get("/boom/{name}")
    def boom(name: str) -> None:
        raise raising[name]

    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


@pytest.mark.parametrize(
    ("name", "status", "type_"),
    [
        ("param", 422, "/problems/invalid-parameter"),
        ("plan", 422, "/problems/invalid-plan"),
        ("infeasible", 422, "/problems/infeasible-allocation"),
        ("solver", 500, "/problems/solver-failure"),
        ("bug", 500, "/problems/internal-error"),
        ("integrity", 409, "/problems/conflict"),
        ("busy", 503, "/problems/not-ready"),
    ],
)
def test_errors_map_to_problem_types(
    failing_client: TestClient, name: str, status: int, type_: str
) -> None:
    response = failing_client.get(f"/boom/{name}")
    assert_problem(response, status, type_)
    if status == 500:
        assert "secret internals" not in response.text
        assert "clarabel" not in response.text


def test_parameter_error_names_the_field(failing_client: TestClient) -> None:
    body = assert_problem(failing_client.get("/boom/param"), 422, "/problems/invalid-parameter")
    assert body["field"] == "fat_mass_kg"


def test_problem_media_type_is_documented(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    responses = spec["paths"]["/v1/subjects/{subject_id}/days/{day}"]["put"]["responses"]
    for status in ("401", "404", "413", "422", "500"):
        assert PROBLEM_JSON in responses[status]["content"], status
    assert "Problem" in spec["components"]["schemas"]


def test_readyz_is_503_before_migrations(tmp_path: Path) -> None:
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'empty.db'}"))
    with TestClient(app) as client:
        assert_problem(client.get("/readyz"), 503, "/problems/not-ready")
