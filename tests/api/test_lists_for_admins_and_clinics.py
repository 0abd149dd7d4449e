"""Lists for the people who run a clinic: subjects by external id, principals and tokens for
admins (never a secret), a subject's audit trail for its clinician."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

from tests.support import bearer


def test_subjects_filter_by_external_id(
    client: TestClient, clinician_token: str, make_subject: Any, other_clinician_token: str
) -> None:
    mine = make_subject(clinician_token, external_id="mrn-0042")
    make_subject(clinician_token, external_id="mrn-0043")
    make_subject(other_clinician_token, external_id="mrn-0099")
    h = bearer(clinician_token)
    found = client.get("/v1/subjects", params={"external_id": "mrn-0042"}, headers=h).json()
    assert [s["id"] for s in found["items"]] == [mine["id"]]
    assert found["total"] == 1
    # another clinician's subject is not found, as everywhere
    other = client.get("/v1/subjects", params={"external_id": "mrn-0099"}, headers=h).json()
    assert other == {"items": [], "total": 0, "limit": 50, "offset": 0}
    bad = client.get("/v1/subjects", params={"external_id": "has space"}, headers=h)
    assert bad.status_code == 422
    assert bad.json()["errors"][0]["loc"] == ["query", "external_id"]


def test_admins_list_principals_and_tokens_without_secrets(
    client: TestClient, admin_token: str, clinician_token: str, subject: dict[str, Any]
) -> None:
    h = bearer(admin_token)
    device = client.post(
        f"/v1/subjects/{subject['id']}/device-tokens", json={"name": "phone"},
        headers=bearer(clinician_token),
    ).json()  # fmt: skip
    principals = client.get("/v1/principals", headers=h).json()
    roles = sorted(p["role"] for p in principals["items"])
    assert roles == ["admin", "clinician", "device"]
    assert principals["total"] == 3
    tokens = client.get("/v1/tokens", headers=h)
    assert tokens.status_code == 200
    body = tokens.json()
    assert body["total"] == 3
    text = tokens.text
    for secret in (admin_token, clinician_token, device["token"]):
        assert secret not in text
    assert "hash" not in text
    one = client.get("/v1/tokens", params={"principal_id": device["principal_id"]}, headers=h)
    assert [t["id"] for t in one.json()["items"]] == [device["id"]]
    assert one.json()["items"][0]["role"] == "device"


def test_only_admins_list_principals_and_tokens(client: TestClient, clinician_token: str) -> None:
    for path in ("/v1/principals", "/v1/tokens"):
        response = client.get(path, headers=bearer(clinician_token))
        assert response.status_code == 403, path
        assert client.get(path).status_code == 401


def test_a_clinician_reads_the_subjects_audit_trail(
    client: TestClient,
    clinician_token: str,
    other_clinician_token: str,
    subject: dict[str, Any],
) -> None:
    h = bearer(clinician_token)
    day = subject["baseline"]["date"]
    assert client.put(
        f"/v1/subjects/{subject['id']}/days/{day}", json={"weight_kg": 99.5}, headers=h
    ).status_code == 200  # fmt: skip
    trail = client.get(f"/v1/subjects/{subject['id']}/audit", headers=h)
    assert trail.status_code == 200
    # the write's entry; the alerts it raised (the subject has no weigh-in since) follow it
    entries = [e for e in trail.json()["items"] if not e["action"].startswith("alert.")]
    assert entries[-1]["action"] == "day.put"
    assert entries[-1]["detail"] == {"date": day}
    # no health value in the trail
    assert "99.5" not in trail.text
    other = client.get(f"/v1/subjects/{subject['id']}/audit", headers=bearer(other_clinician_token))
    assert other.status_code == 404
