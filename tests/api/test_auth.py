"""Bearer tokens and roles: 401 without a valid token, 403 for a role's forbidden routes,
404 (never 403) for another owner's subject; secrets stored only hashed; revocation."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import ApiToken, AuditEntry, Principal
from app.services import auth
from tests.support import assert_problem, bearer


def test_no_token_is_401_with_a_bearer_challenge(client: TestClient) -> None:
    response = client.get("/v1/subjects")
    assert_problem(response, 401, "/problems/unauthorized")
    assert response.headers["www-authenticate"] == "Bearer"


@pytest.mark.parametrize("header", ["Bearer nope", "Basic dXNlcjpwYXNz", "Bearer "])
def test_bad_token_is_401(client: TestClient, header: str) -> None:
    response = client.get("/v1/subjects", headers={"Authorization": header})
    assert_problem(response, 401, "/problems/unauthorized")
    assert response.headers["www-authenticate"].startswith("Bearer")


def test_expired_token_is_401(client: TestClient, db_session: Session) -> None:
    _, secret = auth.create_token(db_session, "clinician", "late", timedelta(seconds=-1))
    body = assert_problem(
        client.get("/v1/subjects", headers=bearer(secret)), 401, "/problems/unauthorized"
    )
    assert "expired" in body["detail"]


def test_revoked_token_is_401(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    token = db_session.scalars(
        select(ApiToken).where(ApiToken.token_hash == auth.hash_secret(clinician_token))
    ).one()
    response = client.delete(f"/v1/tokens/{token.id}", headers=bearer(clinician_token))
    assert response.status_code == 204
    body = assert_problem(
        client.get("/v1/subjects", headers=bearer(clinician_token)), 401, "/problems/unauthorized"
    )
    assert "revoked" in body["detail"]


def test_token_is_stored_only_as_its_hash(clinician_token: str, db_session: Session) -> None:
    hashes = db_session.scalars(select(ApiToken.token_hash)).all()
    assert auth.hash_secret(clinician_token) in hashes
    assert all(clinician_token not in h for h in hashes)
    assert len(clinician_token) >= 40


def test_tokens_are_random(db_session: Session) -> None:
    secrets = {auth.create_token(db_session, "clinician", "same")[1] for _ in range(5)}
    assert len(secrets) == 5


def test_create_token_reuses_the_principal_by_role_and_name(db_session: Session) -> None:
    first, _ = auth.create_token(db_session, "clinician", "dr-x")
    second, _ = auth.create_token(db_session, "clinician", "dr-x")
    assert first.id == second.id


def test_admin_creates_a_clinician_and_its_token(client: TestClient, admin_token: str) -> None:
    created = client.post("/v1/principals", json={"name": "Dr New"}, headers=bearer(admin_token))
    assert created.status_code == 201, created.text
    assert created.json()["role"] == "clinician"
    token = client.post(
        "/v1/tokens",
        json={"principal_id": created.json()["id"], "expires_in_days": 30},
        headers=bearer(admin_token),
    )
    assert token.status_code == 201, token.text
    listing = client.get("/v1/subjects", headers=bearer(token.json()["token"]))
    assert listing.status_code == 200
    assert listing.json()["total"] == 0


def test_duplicate_clinician_name_is_409(client: TestClient, admin_token: str) -> None:
    client.post("/v1/principals", json={"name": "Dr Dup"}, headers=bearer(admin_token))
    again = client.post("/v1/principals", json={"name": "Dr Dup"}, headers=bearer(admin_token))
    assert_problem(again, 409, "/problems/conflict")


def test_token_for_an_unknown_principal_is_422(client: TestClient, admin_token: str) -> None:
    response = client.post(
        "/v1/tokens",
        json={"principal_id": "00000000-0000-4000-8000-000000000000"},
        headers=bearer(admin_token),
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert body["errors"][0]["loc"] == ["body", "principal_id"]


def test_clinician_cannot_use_admin_routes(client: TestClient, clinician_token: str) -> None:
    response = client.post("/v1/principals", json={"name": "x"}, headers=bearer(clinician_token))
    assert_problem(response, 403, "/problems/forbidden")


def test_admin_cannot_read_subjects(
    client: TestClient, admin_token: str, subject: dict[str, Any]
) -> None:
    response = client.get(f"/v1/subjects/{subject['id']}", headers=bearer(admin_token))
    assert_problem(response, 403, "/problems/forbidden")


def test_other_clinicians_subject_is_404(
    client: TestClient, subject: dict[str, Any], other_clinician_token: str
) -> None:
    for method, suffix in (("GET", ""), ("PATCH", ""), ("DELETE", ""), ("GET", "/measurements")):
        response = client.request(
            method,
            f"/v1/subjects/{subject['id']}{suffix}",
            json={"height_cm": 170.0} if method == "PATCH" else None,
            headers=bearer(other_clinician_token),
        )
        assert_problem(response, 404, "/problems/not-found")


def test_unknown_subject_is_404(client: TestClient, clinician_token: str) -> None:
    response = client.get(
        "/v1/subjects/00000000-0000-4000-8000-000000000000", headers=bearer(clinician_token)
    )
    assert_problem(response, 404, "/problems/not-found")


def test_other_owners_subject_does_not_appear_in_the_list(
    client: TestClient, subject: dict[str, Any], other_clinician_token: str
) -> None:
    listing = client.get("/v1/subjects", headers=bearer(other_clinician_token)).json()
    assert subject["id"] not in [item["id"] for item in listing["items"]]


def test_device_logs_its_own_subject(
    client: TestClient, subject: dict[str, Any], device_token: str
) -> None:
    day = subject["baseline"]["date"]
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{day}",
        json={"weight_kg": 99.0},
        headers=bearer(device_token),
    )
    assert response.status_code == 200, response.text


def test_device_cannot_read_or_change_the_subject(
    client: TestClient, subject: dict[str, Any], device_token: str
) -> None:
    url = f"/v1/subjects/{subject['id']}"
    assert_problem(client.get(url, headers=bearer(device_token)), 403, "/problems/forbidden")
    assert_problem(
        client.get("/v1/subjects", headers=bearer(device_token)), 403, "/problems/forbidden"
    )
    response = client.post(f"{url}/device-tokens", json={}, headers=bearer(device_token))
    assert_problem(response, 403, "/problems/forbidden")
    assert_problem(
        client.get(f"{url}/measurements", headers=bearer(device_token)), 403, "/problems/forbidden"
    )


def test_device_of_another_subject_gets_404(
    client: TestClient, subject: dict[str, Any], other_device_token: str
) -> None:
    day = subject["baseline"]["date"]
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{day}",
        json={"weight_kg": 99.0},
        headers=bearer(other_device_token),
    )
    assert_problem(response, 404, "/problems/not-found")


def test_device_token_stops_working_when_the_subject_is_deleted(
    client: TestClient, subject: dict[str, Any], clinician_token: str, device_token: str
) -> None:
    client.delete(f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token))
    day = subject["baseline"]["date"]
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{day}",
        json={"weight_kg": 99.0},
        headers=bearer(device_token),
    )
    assert_problem(response, 404, "/problems/not-found")


def test_clinician_revokes_its_device_token(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    minted = client.post(
        f"/v1/subjects/{subject['id']}/device-tokens", json={}, headers=bearer(clinician_token)
    ).json()
    assert minted["role"] == "device"
    assert (
        client.delete(f"/v1/tokens/{minted['id']}", headers=bearer(clinician_token)).status_code
        == 204
    )
    day = subject["baseline"]["date"]
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{day}",
        json={"weight_kg": 99.0},
        headers=bearer(minted["token"]),
    )
    assert_problem(response, 401, "/problems/unauthorized")


def test_revoking_someone_elses_token_is_404(
    client: TestClient, clinician_token: str, other_clinician_token: str, db_session: Session
) -> None:
    token = db_session.scalars(
        select(ApiToken).where(ApiToken.token_hash == auth.hash_secret(clinician_token))
    ).one()
    response = client.delete(f"/v1/tokens/{token.id}", headers=bearer(other_clinician_token))
    assert_problem(response, 404, "/problems/not-found")


def test_revoking_an_unknown_token_is_404(client: TestClient, admin_token: str) -> None:
    response = client.delete(
        "/v1/tokens/00000000-0000-4000-8000-000000000000", headers=bearer(admin_token)
    )
    assert_problem(response, 404, "/problems/not-found")


def test_device_token_replay_never_returns_the_secret(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    headers = {**bearer(clinician_token), "Idempotency-Key": "mint-1"}
    url = f"/v1/subjects/{subject['id']}/device-tokens"
    first = client.post(url, json={"name": "phone"}, headers=headers)
    assert first.status_code == 201
    again = client.post(url, json={"name": "phone"}, headers=headers)
    body = assert_problem(again, 409, "/problems/secret-already-issued")
    assert body["token_id"] == first.json()["id"]
    assert first.json()["token"] not in again.text


def test_writes_are_audited_with_ids_only(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    day = subject["baseline"]["date"]
    client.put(
        f"/v1/subjects/{subject['id']}/days/{day}",
        json={"weight_kg": 98.75},
        headers=bearer(clinician_token),
    )
    entries = db_session.scalars(select(AuditEntry).order_by(AuditEntry.at)).all()
    actions = [entry.action for entry in entries]
    assert "subject.create" in actions
    assert "day.put" in actions
    assert all("98.75" not in str(entry.detail) for entry in entries)
    clinician = db_session.scalars(select(Principal).where(Principal.name == "dr-one")).one()
    # the write's own entry (the alerts it raised follow it, by the service: no principal)
    written = [e for e in entries if e.action == "day.put"]
    assert written[-1].principal_id == clinician.id
    assert all(e.principal_id is None for e in entries[entries.index(written[-1]) + 1 :])
