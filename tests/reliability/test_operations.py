"""Operations (issue 4, item 7): one structured access-log line per request with its request
id, the request id in every problem document, no health data and no token in any log, an
audit record of every write, the CORS allow-list, and security headers on every response,
500s included."""

from __future__ import annotations

import gc
import json
import logging
from collections.abc import Callable, Iterator
from datetime import UTC, date, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import ApiToken, AuditEntry, Principal
from app.main import create_app
from app.services import auth
from app.settings import Settings
from tests.conftest import DASHBOARD_ORIGIN
from tests.support import assert_problem, bearer, subject_payload

SECURITY_HEADERS = {
    "x-content-type-options": "nosniff",
    "x-frame-options": "DENY",
    "referrer-policy": "no-referrer",
    "cross-origin-resource-policy": "same-origin",
}
# distinctive health values: none of them may reach a log line or an audit record
HEALTH_VALUES = ("87.654", "3123.4", "21.987", "4.321", "86.543")


def _day(subject: dict[str, Any], offset: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


def _access_lines(caplog: pytest.LogCaptureFixture) -> list[dict[str, Any]]:
    return [json.loads(r.getMessage()) for r in caplog.records if r.name == "bodycomp.access"]


# request logs and request ids


def test_each_request_logs_one_json_line_with_its_request_id(
    client: TestClient, clinician_token: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="bodycomp.access")
    response = client.get("/v1/subjects", headers=bearer(clinician_token))
    lines = _access_lines(caplog)
    assert len(lines) == 1
    line = lines[0]
    assert set(line) == {
        "event",
        "method",
        "path",
        "status",
        "duration_ms",
        "request_id",
        "principal_id",
    }
    assert line["request_id"] == response.headers["x-request-id"]
    assert (line["method"], line["path"], line["status"]) == ("GET", "/v1/subjects", 200)
    assert line["principal_id"] is not None
    assert line["duration_ms"] >= 0


@pytest.mark.parametrize(
    ("method", "path", "status", "signed"),
    [
        ("GET", "/v1/subjects", 401, False),
        ("GET", "/v1/nothing", 404, False),
        ("DELETE", "/healthz", 405, False),
        ("POST", "/v1/principals", 403, True),
        ("GET", "/v1/subjects?limit=0", 422, True),
        ("GET", "/v1/subjects/00000000-0000-4000-8000-000000000000", 404, True),
    ],
)
def test_every_problem_carries_the_request_id(
    client: TestClient, clinician_token: str, method: str, path: str, status: int, signed: bool
) -> None:
    headers = {"X-Request-ID": "req-42", **(bearer(clinician_token) if signed else {})}
    response = client.request(method, path, headers=headers, json={} if method == "POST" else None)
    assert response.status_code == status
    assert response.headers["x-request-id"] == "req-42"
    assert response.json()["request_id"] == "req-42"


UNKNOWN = "00000000-0000-4000-8000-000000000000"


@pytest.mark.parametrize(
    ("path", "allowed"),
    [
        ("/v1/subjects", "GET, HEAD, POST"),
        (f"/v1/subjects/{UNKNOWN}", "DELETE, GET, HEAD, PATCH"),
        (f"/v1/subjects/{UNKNOWN}/days", "GET, HEAD, POST"),
        (f"/v1/subjects/{UNKNOWN}/days/2026-01-01", "PUT"),
        ("/healthz", "GET, HEAD"),
    ],
)
def test_a_405_names_every_method_of_the_path(client: TestClient, path: str, allowed: str) -> None:
    response = client.request("OPTIONS", path)  # no Origin: not a CORS preflight
    assert_problem(response, 405, "/problems/method-not-allowed")
    assert response.headers["allow"] == allowed


# HEAD answers like GET without the body (RFC 9110, 9.3.2)


@pytest.mark.parametrize("path", ["/healthz", "/v1/subjects", "/v1/subjects/{id}", "/dashboard/"])
def test_head_answers_like_get_without_a_body(
    client: TestClient, clinician_token: str, subject: dict[str, Any], path: str
) -> None:
    url = path.format(id=subject["id"])
    got = client.get(url, headers=bearer(clinician_token))
    head = client.head(url, headers=bearer(clinician_token))
    assert got.status_code == head.status_code == 200, head.text
    assert head.content == b""
    for name in ("content-type", "content-length", "etag", "cache-control"):
        assert head.headers.get(name) == got.headers.get(name), name
    assert int(head.headers["content-length"]) == len(got.content)


def test_head_of_a_missing_subject_is_a_404_without_a_body(
    client: TestClient, clinician_token: str
) -> None:
    response = client.head(f"/v1/subjects/{UNKNOWN}", headers=bearer(clinician_token))
    assert response.status_code == 404
    assert response.headers["content-type"].startswith("application/problem+json")
    assert response.content == b""
    assert response.headers["x-request-id"]


def test_head_of_a_path_without_get_is_405(client: TestClient, clinician_token: str) -> None:
    response = client.head(
        f"/v1/subjects/{UNKNOWN}/days/2026-01-01", headers=bearer(clinician_token)
    )
    assert response.status_code == 405
    assert response.headers["allow"] == "PUT"
    assert response.content == b""


def test_head_is_logged_as_head_and_writes_nothing(
    client: TestClient, clinician_token: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="bodycomp.access")
    assert client.head("/v1/subjects", headers=bearer(clinician_token)).status_code == 200
    (line,) = _access_lines(caplog)
    assert (line["method"], line["status"]) == ("HEAD", 200)


def test_a_request_id_is_made_when_none_is_sent(client: TestClient) -> None:
    first = client.get("/v1/nothing")
    second = client.get("/v1/nothing")
    assert first.json()["request_id"] == first.headers["x-request-id"]
    assert first.headers["x-request-id"] != second.headers["x-request-id"]


def test_logs_hold_no_health_values_and_no_tokens(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Every logger at DEBUG through a day's writes and reads, good and bad requests."""
    caplog.set_level(logging.DEBUG)
    sid, auth_ = subject["id"], bearer(clinician_token)
    client.put(
        f"/v1/subjects/{sid}/days/{_day(subject, 0)}", json={"weight_kg": 87.654}, headers=auth_
    )
    client.put(
        f"/v1/subjects/{sid}/days/{_day(subject, 1)}",
        json={"weight_kg": 86.543, "energy_intake_kcal": 3123.4, "activity_delta": 4.321},
        headers=auth_,
    )
    client.post(
        f"/v1/subjects/{sid}/measurements",
        headers=auth_,
        json={"date": _day(subject, 1), "method": "dxa", "fat_mass_kg": 21.987},
    )
    client.put(
        f"/v1/subjects/{sid}/days/{_day(subject, 2)}", json={"weight_kg": 87.654e9}, headers=auth_
    )
    minted = client.post(f"/v1/subjects/{sid}/device-tokens", json={"name": "p"}, headers=auth_)
    device = minted.json()["token"]
    client.get(f"/v1/subjects/{sid}/estimates", headers=bearer(device))
    client.get("/v1/subjects", headers=bearer(device + "x"))  # a bad token, logged as a 401
    text = "\n".join(f"{r.getMessage()} {r.exc_text or ''} {r.args!r}" for r in caplog.records)
    assert text
    for value in HEALTH_VALUES:
        assert value not in text, value
    for secret in (clinician_token, device):
        assert secret not in text
        assert secret[4:16] not in text  # no fragment either
    assert auth.TOKEN_PREFIX not in text


# audit


WriteCall = Callable[[TestClient, dict[str, Any], dict[str, str]], Any]


def _write_calls(admin_token: str) -> dict[str, tuple[WriteCall, str, bool]]:
    """write -> (call(client, subject, clinician headers), audit action, names the subject)."""

    def put_day(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        return c.put(
            f"/v1/subjects/{s['id']}/days/{_day(s, 0)}", json={"weight_kg": 87.654}, headers=h
        )

    def post_days(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        body = {"days": [{"date": _day(s, 0), "weight_kg": 87.654}]}
        return c.post(f"/v1/subjects/{s['id']}/days", json=body, headers=h)

    def post_dxa(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        body = {"date": _day(s, 0), "method": "dxa", "fat_mass_kg": 21.987}
        return c.post(f"/v1/subjects/{s['id']}/measurements", json=body, headers=h)

    def patch(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        return c.patch(f"/v1/subjects/{s['id']}", json={"height_cm": 175.5}, headers=h)

    def delete(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        return c.delete(f"/v1/subjects/{s['id']}", headers=h)

    def create(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        return c.post("/v1/subjects", json=subject_payload(), headers=h)

    def device(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        return c.post(f"/v1/subjects/{s['id']}/device-tokens", json={"name": "p"}, headers=h)

    def principal(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        return c.post("/v1/principals", json={"name": "Dr Audit"}, headers=bearer(admin_token))

    def token(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        listing = c.post("/v1/principals", json={"name": "Dr T"}, headers=bearer(admin_token))
        body = {"principal_id": listing.json()["id"]}
        return c.post("/v1/tokens", json=body, headers=bearer(admin_token))

    def revoke(c: TestClient, s: dict[str, Any], h: dict[str, str]) -> Any:
        minted = device(c, s, h).json()
        return c.delete(f"/v1/tokens/{minted['id']}", headers=h)

    return {
        "create-subject": (create, "subject.create", True),
        "patch-subject": (patch, "subject.update", True),
        "delete-subject": (delete, "subject.delete", True),
        "put-day": (put_day, "day.put", True),
        "post-days": (post_days, "days.put", True),
        "post-dxa": (post_dxa, "measurement.create", True),
        "device-token": (device, "token.create", True),
        "create-principal": (principal, "principal.create", False),
        "create-token": (token, "token.create", False),
        "revoke-token": (revoke, "token.revoke", True),
    }


WRITES = [
    "create-subject",
    "patch-subject",
    "delete-subject",
    "put-day",
    "post-days",
    "post-dxa",
    "device-token",
    "create-principal",
    "create-token",
    "revoke-token",
]


@pytest.mark.parametrize("write", WRITES)
def test_every_write_leaves_an_audit_record(
    client: TestClient,
    db_session: Session,
    admin_token: str,
    clinician_token: str,
    subject: dict[str, Any],
    write: str,
) -> None:
    call, action, names_subject = _write_calls(admin_token)[write]
    before = datetime.now(UTC) - timedelta(seconds=1)
    seen = set(db_session.scalars(select(AuditEntry.id)).all())
    response = call(client, subject, bearer(clinician_token))
    assert response.status_code < 300, response.text
    new = [e for e in db_session.scalars(select(AuditEntry)).all() if e.id not in seen]
    entries = [e for e in new if e.action == action]
    assert entries, [e.action for e in new]
    entry = entries[-1]
    role = "admin" if write in ("create-principal", "create-token") else "clinician"
    caller = db_session.scalars(
        select(Principal)
        .join(ApiToken, ApiToken.principal_id == Principal.id)
        .where(
            ApiToken.token_hash
            == auth.hash_secret(admin_token if role == "admin" else clinician_token)
        )
    ).one()
    assert entry.principal_id == caller.id  # who
    assert entry.at >= before  # when
    if names_subject and write != "create-subject":
        assert str(entry.subject_id) == subject["id"]  # what
    for value in HEALTH_VALUES:
        assert value not in json.dumps(entry.detail)


# CORS


def test_cors_simple_request_from_the_dashboard_gets_the_headers(client: TestClient) -> None:
    response = client.get("/healthz", headers={"Origin": DASHBOARD_ORIGIN})
    assert response.headers["access-control-allow-origin"] == DASHBOARD_ORIGIN
    assert "Origin" in response.headers["vary"]
    exposed = response.headers["access-control-expose-headers"]
    assert "X-Request-ID" in exposed
    assert "ETag" in exposed
    assert "access-control-allow-credentials" not in response.headers


def test_cors_preflight_allows_the_api_headers(client: TestClient) -> None:
    response = client.options(
        "/v1/subjects/x/days",
        headers={
            "Origin": DASHBOARD_ORIGIN,
            "Access-Control-Request-Method": "PUT",
            "Access-Control-Request-Headers": "authorization,content-type,idempotency-key,if-match",
        },
    )
    assert response.status_code == 200
    assert response.headers["access-control-allow-origin"] == DASHBOARD_ORIGIN
    allowed = response.headers["access-control-allow-headers"].lower()
    for header in ("authorization", "idempotency-key", "if-match"):
        assert header in allowed


@pytest.mark.parametrize("origin", ["https://evil.example", "null", DASHBOARD_ORIGIN + ".evil"])
def test_cors_refuses_other_origins(client: TestClient, origin: str) -> None:
    simple = client.get("/healthz", headers={"Origin": origin})
    assert "access-control-allow-origin" not in simple.headers
    preflight = client.options(
        "/v1/subjects", headers={"Origin": origin, "Access-Control-Request-Method": "GET"}
    )
    problem = assert_problem(preflight, 400, "/problems/cors-refused")
    assert "origin" in problem["detail"]
    assert problem["instance"] == "/v1/subjects"
    assert "access-control-allow-origin" not in preflight.headers


@pytest.mark.parametrize(
    ("request_headers", "refused"),
    [
        ({"Access-Control-Request-Method": "TRACE"}, "method"),
        (
            {"Access-Control-Request-Method": "GET", "Access-Control-Request-Headers": "x-evil"},
            "headers",
        ),
    ],
)
def test_a_refused_preflight_is_a_problem_document(
    client: TestClient, request_headers: dict[str, str], refused: str
) -> None:
    response = client.options(
        "/v1/subjects", headers={"Origin": DASHBOARD_ORIGIN, **request_headers}
    )
    problem = assert_problem(response, 400, "/problems/cors-refused")
    assert refused in problem["detail"]
    assert response.headers["vary"].startswith("Origin")
    assert int(response.headers["content-length"]) == len(response.content)


def test_a_preflight_for_head_is_allowed(client: TestClient) -> None:
    preflight = {"Origin": DASHBOARD_ORIGIN, "Access-Control-Request-Method": "HEAD"}
    response = client.options("/v1/subjects", headers=preflight)
    assert response.status_code == 200


def test_cors_is_off_without_an_allow_list(tmp_path: Path) -> None:
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'x.db'}"))
    with TestClient(app) as client:
        response = client.get("/healthz", headers={"Origin": DASHBOARD_ORIGIN})
    assert "access-control-allow-origin" not in response.headers


def test_cors_allow_list_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("APP_CORS_ORIGINS", json.dumps([DASHBOARD_ORIGIN, "https://b.example"]))
    assert Settings().cors_origins == [DASHBOARD_ORIGIN, "https://b.example"]


# security headers on every kind of response


@pytest.fixture(scope="module")
def raising_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    url = f"sqlite:///{tmp_path_factory.mktemp('raise') / 'x.db'}"
    app: FastAPI = create_app(Settings(database_url=url, cors_origins=[DASHBOARD_ORIGIN]))

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("internals")

    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def _assert_secure(response: Any) -> None:
    for name, value in SECURITY_HEADERS.items():
        assert response.headers.get(name) == value, (name, response.status_code)
    assert "max-age=" in response.headers["strict-transport-security"]
    assert response.headers["x-request-id"]


def test_an_unexpected_500_still_has_security_cors_and_request_id_headers(
    raising_client: TestClient,
) -> None:
    response = raising_client.get("/boom", headers={"Origin": DASHBOARD_ORIGIN})
    assert response.status_code == 500
    _assert_secure(response)
    assert response.headers["access-control-allow-origin"] == DASHBOARD_ORIGIN
    assert response.json()["request_id"] == response.headers["x-request-id"]
    assert "internals" not in response.text


def test_security_headers_on_every_kind_of_response(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    sid, auth_ = subject["id"], bearer(clinician_token)
    responses = {
        200: client.get(f"/v1/subjects/{sid}", headers=auth_),
        201: client.post("/v1/subjects", json=subject_payload(), headers=auth_),
        401: client.get("/v1/subjects"),
        404: client.get("/v1/nothing"),
        405: client.delete("/healthz"),
        413: client.put(
            f"/v1/subjects/{sid}/days/{_day(subject, 0)}",
            headers=auth_,
            content=b'{"note": "' + b"x" * (2 * 1024 * 1024) + b'"}',
        ),
        422: client.put(f"/v1/subjects/{sid}/days/{_day(subject, 0)}", json={}, headers=auth_),
        204: client.delete(f"/v1/subjects/{sid}", headers=auth_),
    }
    for status, response in responses.items():
        assert response.status_code == status, response.text
        _assert_secure(response)
        assert response.headers["cache-control"] == "no-store"
        assert "default-src 'none'" in response.headers["content-security-policy"]


def test_docs_keep_the_security_headers_but_may_load_their_scripts(client: TestClient) -> None:
    response = client.get("/docs")
    assert response.status_code == 200
    _assert_secure(response)
    assert "default-src 'none'" not in response.headers.get("content-security-policy", "")


def test_revoking_a_token_is_audited_without_the_secret(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    token = db_session.scalars(
        select(ApiToken).where(ApiToken.token_hash == auth.hash_secret(clinician_token))
    ).one()
    assert (
        client.delete(f"/v1/tokens/{token.id}", headers=bearer(clinician_token)).status_code == 204
    )
    entry = db_session.scalars(select(AuditEntry).where(AuditEntry.action == "token.revoke")).one()
    assert entry.detail == {"id": str(token.id)}
    assert clinician_token not in json.dumps(entry.detail)


def test_database_errors_never_carry_the_statement_values(tmp_path: Path) -> None:
    """They are logged with their traceback, and the values would be health data."""
    from sqlalchemy import text
    from sqlalchemy.exc import IntegrityError

    from app.db.session import build_engine

    engine = build_engine(f"sqlite:///{tmp_path / 'x.db'}")
    with engine.connect() as connection:
        connection.execute(text("CREATE TABLE t (weight_kg REAL CHECK (weight_kg < 400))"))
        with pytest.raises(IntegrityError) as raised:
            connection.execute(text("INSERT INTO t VALUES (:w)"), {"w": 987.654})
    engine.dispose()
    assert "987.654" not in str(raised.value)


def test_the_lifespan_freezes_what_start_up_built_and_unfreezes_it_at_shutdown(
    tmp_path: Path,
) -> None:
    """A full collection then skips the start-up heap (decision 0011)."""
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'x.db'}"))
    with TestClient(app) as client:
        assert client.get("/healthz").status_code == 200
        # the modules, the compiled allocator and the app: far more than a request leaves
        assert gc.get_freeze_count() > 50_000
    assert gc.get_freeze_count() == 0
