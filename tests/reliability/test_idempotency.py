"""Idempotency (issue 4, item 2) on every POST route that takes an ``Idempotency-Key``:
same key and body replay the stored response, another body is 422, a key held by a request
in flight is 409 (PostgreSQL; on SQLite writers queue, so a retry waits and replays: see
tests/reliability/test_servers.py), keys are scoped to caller and subject, and a failed
write stores no key. A PUT of a day is idempotent by nature; ``If-Match`` guards plans.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Callable
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select, text
from sqlalchemy.orm import Session

from app.db.models import (
    ApiToken,
    AuditEntry,
    DayLog,
    IdempotencyKey,
    Measurement,
    Plan,
    Principal,
    Recommendation,
    Subject,
)
from app.services.idempotency import _lock_id
from tests.support import assert_problem, bearer, subject_payload

Body = Callable[[dict[str, Any], int], dict[str, Any]]


def _day(subject: dict[str, Any], offset: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


def _count(db_session: Session, model: Any) -> int:
    return int(db_session.scalar(select(func.count()).select_from(model)) or 0)


def _principal_id(db_session: Session, name: str) -> uuid.UUID:
    return db_session.scalars(select(Principal.id).where(Principal.name == name)).first()  # type: ignore[return-value]


# route -> (path under the subject or absolute, body(subject, variant), caller, model, status)
KEYED: dict[str, tuple[str, Body, str, Any, int]] = {
    "subjects": (
        "/v1/subjects",
        lambda s, v: subject_payload(external_id=f"x-{v}"),
        "clinician",
        Subject,
        201,
    ),
    "days": (
        "/days",
        lambda s, v: {"days": [{"date": _day(s, v), "weight_kg": 99.0}]},
        "clinician",
        DayLog,
        200,
    ),
    "measurements": (
        "/measurements",
        lambda s, v: {"date": _day(s, v), "method": "dxa", "fat_mass_kg": 29.0},
        "device",
        Measurement,
        201,
    ),
    "principals": ("/v1/principals", lambda s, v: {"name": f"Dr Key {v}"}, "admin", Principal, 201),
    "device-tokens": (
        "/device-tokens",
        lambda s, v: {"name": f"phone-{v}"},
        "clinician",
        ApiToken,
        201,
    ),
}


def _url(path: str, subject: dict[str, Any]) -> str:
    return path if path.startswith("/v1/") else f"/v1/subjects/{subject['id']}{path}"


@pytest.fixture
def tokens(admin_token: str, clinician_token: str, device_token: str) -> dict[str, str]:
    return {"admin": admin_token, "clinician": clinician_token, "device": device_token}


@pytest.mark.parametrize("route", list(KEYED))
def test_same_key_same_body_answers_the_stored_response_once(
    client: TestClient,
    db_session: Session,
    tokens: dict[str, str],
    subject: dict[str, Any],
    route: str,
) -> None:
    path, body, caller, model, status = KEYED[route]
    headers = {**bearer(tokens[caller]), "Idempotency-Key": f"k-{route}"}
    before = _count(db_session, model)
    first = client.post(_url(path, subject), json=body(subject, 1), headers=headers)
    assert first.status_code == status, first.text
    again = client.post(_url(path, subject), json=body(subject, 1), headers=headers)
    assert _count(db_session, model) == before + 1
    if route == "device-tokens":  # a secret is shown once: the replay refuses, never repeats it
        problem = assert_problem(again, 409, "/problems/secret-already-issued")
        assert problem["token_id"] == first.json()["id"]
        assert first.json()["token"] not in again.text
        return
    assert again.status_code == status
    assert again.json() == first.json()
    assert again.headers["idempotent-replayed"] == "true"
    for name in ("location", "etag"):  # the original headers too (issue 21, item 9)
        assert again.headers.get(name) == first.headers.get(name), name


@pytest.mark.parametrize("route", list(KEYED))
def test_same_key_other_body_is_422_and_stores_nothing(
    client: TestClient,
    db_session: Session,
    tokens: dict[str, str],
    subject: dict[str, Any],
    route: str,
) -> None:
    path, body, caller, model, status = KEYED[route]
    headers = {**bearer(tokens[caller]), "Idempotency-Key": f"k2-{route}"}
    assert (
        client.post(_url(path, subject), json=body(subject, 1), headers=headers).status_code
        == status
    )
    before = (_count(db_session, model), _count(db_session, AuditEntry))
    other = client.post(_url(path, subject), json=body(subject, 2), headers=headers)
    assert_problem(other, 422, "/problems/idempotency-key-reused")
    assert (_count(db_session, model), _count(db_session, AuditEntry)) == before


def test_a_replayed_201_carries_the_location_and_etag_of_the_first_answer(
    client: TestClient, clinician_token: str
) -> None:
    """The replay repeats the original headers, not the subject's headers now."""
    headers = {**bearer(clinician_token), "Idempotency-Key": "created-then-changed"}
    payload = subject_payload()
    first = client.post("/v1/subjects", json=payload, headers=headers)
    assert first.status_code == 201, first.text
    assert first.headers["location"] == f"/v1/subjects/{first.json()['id']}"
    changed = client.patch(
        first.headers["location"],
        json={"height_cm": 181.0},
        headers={**bearer(clinician_token), "If-Match": first.headers["etag"]},
    )
    assert changed.status_code == 200, changed.text
    again = client.post("/v1/subjects", json=payload, headers=headers)
    assert again.status_code == 201
    assert again.headers["location"] == first.headers["location"]
    assert again.headers["etag"] == first.headers["etag"] != changed.headers["etag"]
    assert again.json() == first.json()


def test_an_explicit_null_is_another_request_than_an_absent_field(
    client: TestClient, db_session: Session, clinician_token: str, subject: dict[str, Any]
) -> None:
    """For a day, ``null`` clears a field and absence keeps it: the same key with the other
    form must not replay the first answer (issue 21, item 4)."""
    url = f"/v1/subjects/{subject['id']}/days"
    day = _day(subject, 1)
    stored = {"date": day, "weight_kg": 99.0, "energy_intake_kcal": 3100.0}
    assert client.post(url, json={"days": [stored]}, headers=bearer(clinician_token)).is_success
    headers = {**bearer(clinician_token), "Idempotency-Key": "null-or-absent"}
    keep = client.post(url, json={"days": [{"date": day, "weight_kg": 98.0}]}, headers=headers)
    assert keep.status_code == 200, keep.text
    assert keep.json()["days"][0]["energy_intake_kcal"] == 3100.0
    before = _count(db_session, AuditEntry)
    clear = {"date": day, "weight_kg": 98.0, "energy_intake_kcal": None}
    other = client.post(url, json={"days": [clear]}, headers=headers)
    assert_problem(other, 422, "/problems/idempotency-key-reused")
    assert _count(db_session, AuditEntry) == before
    row = db_session.scalars(select(DayLog)).one()
    assert row.energy_intake_kcal == 3100.0


def test_key_order_does_not_make_another_request(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    url = f"/v1/subjects/{subject['id']}/measurements"
    headers = {**bearer(clinician_token), "Idempotency-Key": "reordered"}
    body = {"date": _day(subject, 3), "method": "dxa", "fat_mass_kg": 29.0, "lean_mass_kg": None}
    first = client.post(url, json=body, headers=headers)
    assert first.status_code == 201, first.text
    reordered = dict(reversed(list(body.items())))
    assert list(reordered) != list(body)
    again = client.post(url, json=reordered, headers=headers)
    assert again.status_code == 201
    assert again.headers["idempotent-replayed"] == "true"
    without_null = {k: v for k, v in body.items() if v is not None}
    other = client.post(url, json=without_null, headers=headers)
    assert_problem(other, 422, "/problems/idempotency-key-reused")


def test_the_token_route_refuses_a_replay_and_another_body(
    client: TestClient, db_session: Session, admin_token: str, clinician_token: str
) -> None:
    clinician = _principal_id(db_session, "dr-one")
    headers = {**bearer(admin_token), "Idempotency-Key": "tok-1"}
    first = client.post("/v1/tokens", json={"principal_id": str(clinician)}, headers=headers)
    assert first.status_code == 201, first.text
    again = client.post("/v1/tokens", json={"principal_id": str(clinician)}, headers=headers)
    assert_problem(again, 409, "/problems/secret-already-issued")
    assert first.json()["token"] not in again.text
    other = client.post(
        "/v1/tokens", json={"principal_id": str(clinician), "expires_in_days": 5}, headers=headers
    )
    assert_problem(other, 422, "/problems/idempotency-key-reused")


def test_keys_are_scoped_to_the_subject(
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    make_subject: Callable[..., dict[str, Any]],
) -> None:
    first, second = make_subject(clinician_token), make_subject(clinician_token)
    headers = {**bearer(clinician_token), "Idempotency-Key": "same-key"}
    for s in (first, second):
        body = {"date": _day(s, 3), "method": "dxa", "fat_mass_kg": 29.0}
        response = client.post(f"/v1/subjects/{s['id']}/measurements", json=body, headers=headers)
        assert response.status_code == 201, response.text
        assert "idempotent-replayed" not in response.headers
    assert _count(db_session, Measurement) == 2


def test_keys_are_scoped_to_the_caller(
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    other_clinician_token: str,
) -> None:
    for token in (clinician_token, other_clinician_token):
        response = client.post(
            "/v1/subjects",
            json=subject_payload(external_id="same"),
            headers={**bearer(token), "Idempotency-Key": "same-key"},
        )
        assert response.status_code == 201
        assert "idempotent-replayed" not in response.headers
    assert _count(db_session, Subject) == 2


def test_a_failed_write_stores_no_key(
    client: TestClient, db_session: Session, clinician_token: str, subject: dict[str, Any]
) -> None:
    """The key is stored in the write's transaction: a refused request leaves the key free."""
    url = f"/v1/subjects/{subject['id']}/measurements"
    headers = {**bearer(clinician_token), "Idempotency-Key": "retry-after-fix"}
    too_heavy = {"date": _day(subject, 3), "method": "dxa", "fat_mass_kg": 100.5}
    assert_problem(
        client.post(url, json=too_heavy, headers=headers), 422, "/problems/validation-error"
    )
    assert _count(db_session, IdempotencyKey) == 0
    fixed = {**too_heavy, "fat_mass_kg": 29.5}
    response = client.post(url, json=fixed, headers=headers)
    assert response.status_code == 201, response.text
    assert _count(db_session, IdempotencyKey) == 1
    duplicate = client.post(
        url, json={**fixed, "fat_mass_kg": 28.0}, headers=bearer(clinician_token)
    )
    assert_problem(duplicate, 409, "/problems/conflict")
    assert _count(db_session, IdempotencyKey) == 1


@pytest.mark.parametrize("key", ["", "a" * 256, "with space", "tab\there"])
def test_a_malformed_key_is_422(
    client: TestClient, clinician_token: str, db_session: Session, key: str
) -> None:
    response = client.post(
        "/v1/subjects",
        json=subject_payload(),
        headers={**bearer(clinician_token), "Idempotency-Key": key},
    )
    assert_problem(response, 422, "/problems/validation-error")
    assert _count(db_session, Subject) == 0


@pytest.mark.parametrize("route", ["subjects", "days", "measurements", "principals"])
def test_a_key_in_flight_is_409(
    client: TestClient,
    db_session: Session,
    engine: Engine,
    tokens: dict[str, str],
    subject: dict[str, Any],
    route: str,
) -> None:
    """PostgreSQL: another transaction holds the key's advisory lock, so the first request
    is still running; the retry is told so at once and stores nothing."""
    if engine.dialect.name != "postgresql":
        pytest.skip("SQLite serialises writers: a retry waits for the first, then replays")
    path, body, caller, model, _ = KEYED[route]
    names = {"admin": "admin", "clinician": "dr-one"}
    if caller == "device":
        principal = db_session.scalars(
            select(Principal.id).where(Principal.role == "device")
        ).first()
    else:
        principal = _principal_id(db_session, names[caller])
    assert principal is not None
    scope = None if path.startswith("/v1/") else uuid.UUID(subject["id"])
    before = _count(db_session, model)
    with engine.connect() as other:
        other.execute(
            text("SELECT pg_advisory_xact_lock(:id)"),
            {"id": _lock_id(principal, scope, "busy-key")},
        )
        response = client.post(
            _url(path, subject),
            json=body(subject, 1),
            headers={**bearer(tokens[caller]), "Idempotency-Key": "busy-key"},
        )
        other.rollback()
    assert_problem(response, 409, "/problems/request-in-flight")
    assert _count(db_session, model) == before


# PUT is idempotent by nature


def test_a_repeated_put_changes_nothing_and_issues_no_new_recommendation(
    client: TestClient, db_session: Session, clinician_token: str, subject: dict[str, Any]
) -> None:
    url = f"/v1/subjects/{subject['id']}/days/{_day(subject, 1)}"
    body = {"weight_kg": 99.2, "energy_intake_kcal": 3100.0, "activity_delta": 2.0}
    first = client.put(url, json=body, headers=bearer(clinician_token))
    again = client.put(url, json=body, headers=bearer(clinician_token))
    assert first.status_code == again.status_code == 200
    assert again.json()["estimate"] == first.json()["estimate"]
    assert again.json()["recommendation"] == first.json()["recommendation"]
    assert _count(db_session, DayLog) == 1
    assert _count(db_session, Recommendation) == 1


# If-Match on plan updates


def test_two_editors_with_one_etag_the_second_gets_412(
    client: TestClient, db_session: Session, clinician_token: str, subject: dict[str, Any]
) -> None:
    url = f"/v1/subjects/{subject['id']}"
    etag = client.get(url, headers=bearer(clinician_token)).headers["etag"]
    plan = {**subject_payload()["plan"], "target_kg": 85.0}
    plan["target_date"] = (
        date.fromisoformat(plan["target_date"]) + timedelta(days=100)
    ).isoformat()
    first = client.patch(
        url, json={"plan": plan}, headers={**bearer(clinician_token), "If-Match": etag}
    )
    assert first.status_code == 200, first.text
    before = (_count(db_session, Plan), _count(db_session, AuditEntry))
    second = client.patch(
        url,
        json={"plan": {**plan, "target_kg": 90.0}},
        headers={**bearer(clinician_token), "If-Match": etag},
    )
    assert_problem(second, 412, "/problems/precondition-failed")
    assert (_count(db_session, Plan), _count(db_session, AuditEntry)) == before
    current = client.get(url, headers=bearer(clinician_token)).json()
    assert current["plan"]["target_kg"] == 85.0
    assert current["plan"]["version"] == 2


@pytest.mark.parametrize(
    ("make", "status"),
    [
        (lambda tag: tag, 200),
        (lambda tag: f"W/{tag}", 412),  # If-Match compares strongly (RFC 9110, 13.1.1)
        (lambda tag: "*", 200),
        (lambda tag: f'"0-0", {tag}', 200),
        (lambda tag: f'W/"0-0",{tag} ', 200),
        (lambda tag: '"0-0"', 412),
        (lambda tag: "garbage", 412),
        (lambda tag: tag.strip('"'), 412),  # not an entity tag: unquoted
    ],
)
def test_if_match_forms(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    make: Callable[[str], str],
    status: int,
) -> None:
    url = f"/v1/subjects/{subject['id']}"
    etag = client.get(url, headers=bearer(clinician_token)).headers["etag"]
    response = client.patch(
        url, json={"height_cm": 177.0}, headers={**bearer(clinician_token), "If-Match": make(etag)}
    )
    assert response.status_code == status, response.text
    if status == 200:
        assert response.headers["etag"] != etag


def test_the_subject_etag_is_strong(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    """The subject's JSON is serialised deterministically from its stored row and plan
    version, so its ETag is strong: an If-Match can match it."""
    response = client.get(f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token))
    etag = response.headers["etag"]
    assert re.fullmatch(r'"[^"]+"', etag), etag  # no W/ prefix
    again = client.get(f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token))
    assert again.headers["etag"] == etag
    assert again.content == response.content


def _new_plan(subject: dict[str, Any], target_kg: float) -> dict[str, Any]:
    plan = {k: subject["plan"][k] for k in ("output", "controller", "target_date")}
    return {**plan, "target_kg": target_kg}


def test_a_plan_change_without_if_match_is_428_and_changes_nothing(
    client: TestClient, db_session: Session, clinician_token: str, subject: dict[str, Any]
) -> None:
    url = f"/v1/subjects/{subject['id']}"
    before = (_count(db_session, Plan), _count(db_session, AuditEntry))
    response = client.patch(
        url, json={"plan": _new_plan(subject, 80.0)}, headers=bearer(clinician_token)
    )
    problem = assert_problem(response, 428, "/problems/precondition-required")
    assert "If-Match" in problem["detail"]
    assert (_count(db_session, Plan), _count(db_session, AuditEntry)) == before
    assert client.get(url, headers=bearer(clinician_token)).json()["plan"]["version"] == 1


def test_a_plan_change_with_the_weak_form_of_the_etag_is_412(
    client: TestClient, db_session: Session, clinician_token: str, subject: dict[str, Any]
) -> None:
    url = f"/v1/subjects/{subject['id']}"
    etag = client.get(url, headers=bearer(clinician_token)).headers["etag"]
    response = client.patch(
        url,
        json={"plan": _new_plan(subject, 80.0)},
        headers={**bearer(clinician_token), "If-Match": f"W/{etag.removeprefix('W/')}"},
    )
    assert_problem(response, 412, "/problems/precondition-failed")
    assert _count(db_session, Plan) == 1


def test_the_428_is_documented_on_the_patch(client: TestClient) -> None:
    operation = client.get("/openapi.json").json()["paths"]["/v1/subjects/{subject_id}"]["patch"]
    assert "428" in operation["responses"]
    if_match = next(p for p in operation["parameters"] if p["name"] == "If-Match")
    assert "428" in if_match["description"]


@pytest.mark.parametrize(
    ("make", "status"),
    [
        (lambda tag: tag, 304),
        (lambda tag: f"W/{tag}", 304),  # If-None-Match compares weakly (RFC 9110, 13.1.2)
        (lambda tag: f'"0-0", {tag}', 304),
        (lambda tag: "*", 304),
        (lambda tag: '"0-0"', 200),
    ],
)
def test_a_conditional_get_of_an_unchanged_subject_is_304(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    make: Callable[[str], str],
    status: int,
) -> None:
    url = f"/v1/subjects/{subject['id']}"
    etag = client.get(url, headers=bearer(clinician_token)).headers["etag"]
    response = client.get(url, headers={**bearer(clinician_token), "If-None-Match": make(etag)})
    assert response.status_code == status, response.text
    assert response.headers["etag"] == etag
    if status == 304:
        assert response.content == b""
    else:
        assert response.json()["id"] == subject["id"]
