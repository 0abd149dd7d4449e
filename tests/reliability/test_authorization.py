"""Authorization beyond the subject-route matrix (issue 4, item 1).

* The routes that are not under a subject (collections, principals, tokens, forecast),
  for every caller, including an expired token.
* An expired token on every route of tests/api/test_authorization_matrix.py.
* A held measurement's confirm and reject, for every caller and object.
* Every ``/v1`` route the app serves is in one of the matrices.
* Token expiry and lifetimes; mass assignment: a field the caller may not set is refused.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.models import ApiToken, DayLog, Measurement, Principal, Subject
from app.services import auth
from tests.api.test_authorization_matrix import ALERT_ROUTES, UNKNOWN
from tests.api.test_authorization_matrix import ROUTES as SUBJECT_ROUTES
from tests.api.test_webhooks import WEBHOOK_ROUTES
from tests.support import PROBLEM_JSON, assert_problem, bearer, error_locs, subject_payload

CALLERS = [
    "admin",
    "clinician",
    "other_clinician",
    "device",
    "other_device",
    "none",
    "revoked",
    "expired",
]


def _token_id(db_session: Session, secret_hash: str) -> str:
    row = db_session.scalars(select(ApiToken).where(ApiToken.token_hash == secret_hash)).one()
    return str(row.id)


# the routes outside a subject: (name, method, path, body, {caller: status})
FORECAST = {
    "baseline": {"weight_kg": 100, "fat_mass_kg": 30, "energy_intake_kcal": 3500},
    "days": 3,
}
OUT = {"none": 401, "revoked": 401, "expired": 401}
COLLECTION_ROUTES: list[tuple[str, str, str, Any, dict[str, int]]] = [
    (
        "create-subject",
        "POST",
        "/v1/subjects",
        subject_payload,
        {**OUT, "admin": 403, "device": 403, "other_device": 403},
    ),
    (
        "list-subjects",
        "GET",
        "/v1/subjects",
        None,
        {**OUT, "admin": 403, "device": 403, "other_device": 403},
    ),
    (
        "create-principal",
        "POST",
        "/v1/principals",
        lambda: {"name": f"dr-{uuid.uuid4().hex[:6]}"},
        {**OUT, "clinician": 403, "other_clinician": 403, "device": 403, "other_device": 403},
    ),
    (
        "list-principals",
        "GET",
        "/v1/principals",
        None,
        {**OUT, "clinician": 403, "other_clinician": 403, "device": 403, "other_device": 403},
    ),
    (
        "list-tokens",
        "GET",
        "/v1/tokens",
        None,
        {**OUT, "clinician": 403, "other_clinician": 403, "device": 403, "other_device": 403},
    ),
    ("forecast", "POST", "/v1/forecast", lambda: FORECAST, OUT),
]
SUCCESS = {"create-subject": 201, "list-subjects": 200, "create-principal": 201, "forecast": 200,
           "list-principals": 200, "list-tokens": 200}  # fmt: skip


@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize("route", COLLECTION_ROUTES, ids=[r[0] for r in COLLECTION_ROUTES])
def test_collection_routes(
    client: TestClient,
    callers: dict[str, dict[str, str]],
    caller: str,
    route: tuple[str, str, str, Any, dict[str, int]],
) -> None:
    name, method, path, body, refused = route
    want = refused.get(caller, SUCCESS[name])
    response = client.request(
        method, path, json=None if body is None else body(), headers=callers[caller]
    )
    assert response.status_code == want, (caller, name, response.text)
    if want >= 400:
        assert response.headers["content-type"].startswith(PROBLEM_JSON)


def test_an_admin_issues_tokens_to_admins_and_clinicians_only(
    client: TestClient, callers: dict[str, dict[str, str]], db_session: Session
) -> None:
    clinician = db_session.scalars(select(Principal).where(Principal.name == "dr-one")).first()
    device = db_session.scalars(select(Principal).where(Principal.role == "device")).first()
    assert clinician is not None
    assert device is not None
    for caller in CALLERS:
        body = {"principal_id": str(clinician.id)}
        response = client.post("/v1/tokens", json=body, headers=callers[caller])
        want = 201 if caller == "admin" else OUT.get(caller, 403)
        assert response.status_code == want, (caller, response.text)
    response = client.post(
        "/v1/tokens", json={"principal_id": str(device.id)}, headers=callers["admin"]
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["body", "principal_id"] in error_locs(body)


# revocation: (caller, whose token) -> status; anything not one's own or one's device's is 404
REVOKE = {
    ("admin", "clinician"): 204,
    ("admin", "device"): 204,
    ("clinician", "device"): 204,
    ("clinician", "other_device"): 404,
    ("clinician", "other_clinician"): 404,
    ("other_clinician", "device"): 404,
    ("device", "clinician"): 404,
    ("device", "other_device"): 404,
    ("device", "device"): 204,
    ("none", "device"): 401,
    ("revoked", "device"): 401,
    ("expired", "device"): 401,
}


@pytest.mark.parametrize(("caller", "holder"), list(REVOKE), ids=[f"{c}-{h}" for c, h in REVOKE])
def test_token_revocation_matrix(
    client: TestClient,
    callers: dict[str, dict[str, str]],
    db_session: Session,
    caller: str,
    holder: str,
) -> None:
    secret = callers[holder]["Authorization"].removeprefix("Bearer ")
    token_id = _token_id(db_session, auth.hash_secret(secret))
    response = client.delete(f"/v1/tokens/{token_id}", headers=callers[caller])
    assert response.status_code == REVOKE[(caller, holder)], response.text
    unknown = client.delete(f"/v1/tokens/{UNKNOWN}", headers=callers[caller])
    assert unknown.status_code in (401, 404)


@pytest.mark.parametrize("route", SUBJECT_ROUTES, ids=[r[0] for r in SUBJECT_ROUTES])
def test_an_expired_token_is_401_on_every_subject_route(
    client: TestClient,
    callers: dict[str, dict[str, str]],
    subject: dict[str, Any],
    other_subject: dict[str, Any],
    route: tuple[str, str, str, Any, int, bool],
) -> None:
    _, method, suffix, body, _, _ = route
    baseline = subject["baseline"]["date"]
    for subject_id in (UNKNOWN, other_subject["id"], subject["id"]):
        url = f"/v1/subjects/{subject_id}{suffix.format(baseline=baseline)}"
        response = client.request(
            method, url, json=None if body is None else body(baseline), headers=callers["expired"]
        )
        problem = assert_problem(response, 401, "/problems/unauthorized")
        assert "expired" in problem["detail"]
        assert response.headers["www-authenticate"].startswith("Bearer")


# a held measurement's decisions: the subject's clinician only (a device may post a DXA result,
# not confirm or reject one); another owner's measurement, or one of another subject, is 404
DECISIONS = ("confirm", "reject")
DECIDED = {"confirm": "confirmed", "reject": "rejected"}
DECISION_STATUS = {
    "admin": 403, "clinician": 200, "other_clinician": 404, "device": 403, "other_device": 403,
    "none": 401, "revoked": 401, "expired": 401,
}  # fmt: skip


def _held(db_session: Session, subject: dict[str, Any]) -> str:
    day = datetime.fromisoformat(subject["baseline"]["date"]).date() + timedelta(days=2)
    row = Measurement(
        subject_id=uuid.UUID(subject["id"]), date=day, method="dxa", fat_mass_kg=25.0,
        status="held", status_reason="far from the expected fat",
    )  # fmt: skip
    db_session.add(row)
    db_session.commit()
    return str(row.id)


@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize("action", DECISIONS)
def test_only_the_subjects_clinician_decides_on_a_held_measurement(
    client: TestClient,
    callers: dict[str, dict[str, str]],
    db_session: Session,
    subject: dict[str, Any],
    other_subject: dict[str, Any],
    caller: str,
    action: str,
) -> None:
    own, other = _held(db_session, subject), _held(db_session, other_subject)
    want = DECISION_STATUS[caller]
    # another subject's measurement under this subject, the other owner's, an unknown one; own last
    for subject_id, measurement_id, obj in (
        (subject["id"], other, "elsewhere"),
        (other_subject["id"], other, "other"),
        (subject["id"], UNKNOWN, "unknown"),
        (subject["id"], own, "own"),
    ):
        url = f"/v1/subjects/{subject_id}/measurements/{measurement_id}/{action}"
        response = client.post(url, headers=callers[caller])
        expected = 404 if want == 200 and obj != "own" else want
        if caller == "other_clinician" and obj == "other":
            expected = 200  # its own subject
        assert response.status_code == expected, (caller, obj, response.text)
        if expected >= 400:
            assert response.headers["content-type"].startswith(PROBLEM_JSON)
    db_session.expire_all()
    statuses = {str(m.id): m.status for m in db_session.scalars(select(Measurement))}
    assert statuses[own] == (DECIDED[action] if want == 200 else "held")
    assert statuses[other] == (DECIDED[action] if caller == "other_clinician" else "held")


def _templates(routes: list[tuple[str, str, str, Any, int, bool]]) -> set[tuple[str, str]]:
    out = set()
    for _, method, suffix, *_ in routes:
        path = "/v1/subjects/{subject_id}" + suffix.replace("{baseline}", "{day}")
        out.add((method, path))
    return out


def test_every_v1_route_is_in_a_matrix(client: TestClient) -> None:
    covered = _templates(SUBJECT_ROUTES)
    covered |= {(method, path) for _, method, path, _, _ in COLLECTION_ROUTES}
    covered |= {("POST", "/v1/tokens"), ("DELETE", "/v1/tokens/{token_id}")}
    covered |= {(method, path) for _, method, path, _ in WEBHOOK_ROUTES}
    covered |= {(method, path.split("?")[0].replace("{alert}", "{alert_id}"))
                for _, method, path, _ in ALERT_ROUTES}  # fmt: skip
    covered |= {
        ("POST", f"/v1/subjects/{{subject_id}}/measurements/{{measurement_id}}/{action}")
        for action in DECISIONS
    }
    paths: dict[str, dict[str, Any]] = client.get("/openapi.json").json()["paths"]
    served = {
        (method.upper(), path)
        for path, operations in paths.items()
        if path.startswith("/v1/")
        for method in operations
    }
    assert len(served) >= 20
    missing = served - covered
    assert not missing, f"add these routes to an authorization matrix: {sorted(missing)}"


# expiry and lifetimes


def test_a_token_is_refused_from_the_moment_it_expires(
    client: TestClient, db_session: Session
) -> None:
    _, secret = auth.create_token(db_session, "clinician", "dr-clock", timedelta(hours=1))
    assert client.get("/v1/subjects", headers=bearer(secret)).status_code == 200
    row = db_session.scalars(
        select(ApiToken).where(ApiToken.token_hash == auth.hash_secret(secret))
    ).one()
    row.expires_at = datetime.now(UTC)
    db_session.commit()
    assert_problem(
        client.get("/v1/subjects", headers=bearer(secret)), 401, "/problems/unauthorized"
    )


def test_an_expired_device_token_cannot_write(
    client: TestClient,
    db_session: Session,
    device_token: str,
    subject: dict[str, Any],
) -> None:
    row = db_session.scalars(
        select(ApiToken).where(ApiToken.token_hash == auth.hash_secret(device_token))
    ).one()
    row.expires_at = datetime.now(UTC) - timedelta(seconds=1)
    db_session.commit()
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{subject['baseline']['date']}",
        json={"weight_kg": 99.0},
        headers=bearer(device_token),
    )
    assert_problem(response, 401, "/problems/unauthorized")
    assert db_session.scalar(select(func.count()).select_from(DayLog)) == 0


@pytest.mark.parametrize(("asked", "days"), [(None, 365), (30, 30), (1, 1)])
def test_tokens_get_the_asked_or_the_default_lifetime(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    asked: int | None,
    days: int,
) -> None:
    body: dict[str, Any] = {"name": "phone"}
    if asked is not None:
        body["expires_in_days"] = asked
    response = client.post(
        f"/v1/subjects/{subject['id']}/device-tokens", json=body, headers=bearer(clinician_token)
    )
    assert response.status_code == 201, response.text
    created = response.json()
    lifetime = datetime.fromisoformat(created["expires_at"]) - datetime.fromisoformat(
        created["created_at"]
    )
    assert lifetime == timedelta(days=days)


def test_an_admin_issued_token_without_an_expiry_gets_the_default_lifetime(
    client: TestClient, db_session: Session, admin_token: str, clinician_token: str
) -> None:
    clinician = db_session.scalars(select(Principal.id).where(Principal.name == "dr-one")).one()
    response = client.post(
        "/v1/tokens", json={"principal_id": str(clinician)}, headers=bearer(admin_token)
    )
    assert response.status_code == 201, response.text
    created = response.json()
    lifetime = datetime.fromisoformat(created["expires_at"]) - datetime.fromisoformat(
        created["created_at"]
    )
    assert lifetime == timedelta(days=365)


@pytest.mark.parametrize("days", [0, -1, 3651, "30", 1.5, True])
def test_a_token_lifetime_out_of_range_is_422(
    client: TestClient, clinician_token: str, subject: dict[str, Any], days: Any
) -> None:
    response = client.post(
        f"/v1/subjects/{subject['id']}/device-tokens",
        json={"expires_in_days": days},
        headers=bearer(clinician_token),
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["body", "expires_in_days"] in error_locs(body)


# mass assignment: fields a caller may not set are unknown fields, refused with 422


def _counts(db_session: Session) -> tuple[int, ...]:
    return tuple(
        db_session.scalar(select(func.count()).select_from(model)) or 0
        for model in (Subject, DayLog, Measurement, Principal, ApiToken)
    )


MASS_ASSIGNMENT: list[tuple[str, str, str, dict[str, Any], str]] = [
    # (name, method, path under the subject or absolute, extra field, value)
    ("subject-owner", "POST", "/v1/subjects", {"owner_id": UNKNOWN}, "owner_id"),
    ("subject-id", "POST", "/v1/subjects", {"id": UNKNOWN}, "id"),
    (
        "subject-deleted",
        "POST",
        "/v1/subjects",
        {"deleted_at": "2026-01-01T00:00:00Z"},
        "deleted_at",
    ),
    ("patch-owner", "PATCH", "", {"owner_id": UNKNOWN}, "owner_id"),
    ("patch-baseline", "PATCH", "", {"baseline": {"weight_kg": 90.0}}, "baseline"),
    ("patch-created", "PATCH", "", {"created_at": "2026-01-01T00:00:00Z"}, "created_at"),
    ("day-subject", "PUT", "/days/{day}", {"subject_id": UNKNOWN}, "subject_id"),
    ("day-updated", "PUT", "/days/{day}", {"updated_at": "2026-01-01T00:00:00Z"}, "updated_at"),
    ("dxa-subject", "POST", "/measurements", {"subject_id": UNKNOWN}, "subject_id"),
    ("device-role", "POST", "/device-tokens", {"role": "admin"}, "role"),
    ("device-subject", "POST", "/device-tokens", {"subject_id": UNKNOWN}, "subject_id"),
    ("device-owner", "POST", "/device-tokens", {"owner_id": UNKNOWN}, "owner_id"),
]


@pytest.mark.parametrize("case", MASS_ASSIGNMENT, ids=[c[0] for c in MASS_ASSIGNMENT])
def test_mass_assignment_is_refused(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    db_session: Session,
    case: tuple[str, str, str, dict[str, Any], str],
) -> None:
    _, method, path, extra, name = case
    day = subject["baseline"]["date"]
    bodies = {
        "/v1/subjects": subject_payload(),
        "": {"height_cm": 170.0},
        "/days/{day}": {"weight_kg": 99.0},
        "/measurements": {"date": day, "method": "dxa", "fat_mass_kg": 29.0},
        "/device-tokens": {"name": "phone"},
    }
    url = path if path.startswith("/v1") else f"/v1/subjects/{subject['id']}{path}"
    before = _counts(db_session)
    response = client.request(
        method, url.format(day=day), json={**bodies[path], **extra}, headers=bearer(clinician_token)
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["body", name] in error_locs(body), body
    assert _counts(db_session) == before


@pytest.mark.parametrize(
    ("path", "extra", "name"),
    [
        ("/v1/principals", {"role": "admin"}, "role"),
        ("/v1/principals", {"owner_id": UNKNOWN}, "owner_id"),
        ("/v1/tokens", {"token_hash": "0" * 64}, "token_hash"),
        ("/v1/tokens", {"expires_at": "2999-01-01T00:00:00Z"}, "expires_at"),
    ],
)
def test_admins_cannot_mass_assign_either(
    client: TestClient,
    admin_token: str,
    db_session: Session,
    path: str,
    extra: dict[str, Any],
    name: str,
) -> None:
    admin = db_session.scalars(select(Principal).where(Principal.role == "admin")).first()
    assert admin is not None
    base = {"name": "Dr Mass"} if path == "/v1/principals" else {"principal_id": str(admin.id)}
    before = _counts(db_session)
    response = client.post(path, json={**base, **extra}, headers=bearer(admin_token))
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["body", name] in error_locs(body), body
    assert _counts(db_session) == before
