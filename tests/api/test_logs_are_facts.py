"""Logs are facts (issue 21, item 8): any day log the schema allows is stored whatever the
plan's bounds, and the next recommendation still lies inside those bounds (the clinician's
bounds always win over the daily rails around yesterday's inputs)."""

from __future__ import annotations

from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.support import bearer, subject_payload

INTAKE = (3000.0, 3100.0)
DELTA = (0.0, 1.0)
# every day-input field at both ends of its schema range (app/schemas/day.py); a weight far
# from the baseline's 100 kg needs a note (the jump rule), the note is at its length limit
LIMITS: dict[str, dict[str, Any]] = {
    "weight-min": {"weight_kg": 20.0, "note": "scale reset"},
    "weight-max": {"weight_kg": 400.0, "note": "scale reset"},
    "intake-min": {"energy_intake_kcal": 0.0},
    "intake-max": {"energy_intake_kcal": 15000.0},
    "carbohydrate-min": {"carbohydrate_g": 0.0},
    "carbohydrate-max": {"carbohydrate_g": 4000.0},
    "fat-min": {"fat_g": 0.0},
    "fat-max": {"fat_g": 2000.0},
    "protein-min": {"protein_g": 0.0},
    "protein-max": {"protein_g": 4000.0},
    "delta-min": {"activity_delta": 0.0},
    "delta-max": {"activity_delta": 100.0},
    "activity-kcal-min": {"physical_activity_kcal": 0.0},
    "activity-kcal-max": {"physical_activity_kcal": 20000.0},
    "activity-kcal-max-on-the-lightest-body": {
        "weight_kg": 20.0, "physical_activity_kcal": 20000.0, "note": "delta 1000",
    },
    "note-max": {"note": "n" * 500},
    "all-at-max": {
        "weight_kg": 400.0, "energy_intake_kcal": 15000.0, "carbohydrate_g": 4000.0,
        "fat_g": 2000.0, "protein_g": 4000.0, "activity_delta": 100.0, "note": "n" * 500,
    },
    "all-at-min": {
        "weight_kg": 20.0, "energy_intake_kcal": 0.0, "carbohydrate_g": 0.0, "fat_g": 0.0,
        "protein_g": 0.0, "physical_activity_kcal": 0.0, "note": "n",
    },
}  # fmt: skip
CONTROLLERS = ["allocation_fl", "allocation_smc", "tdc", "switching"]


def _tight_subject(client: TestClient, token: str, controller: str) -> dict[str, Any]:
    payload = subject_payload()
    payload["plan"] = {
        **payload["plan"],
        "controller": controller,
        "bounds": {
            "energy_intake_kcal": {"min": INTAKE[0], "max": INTAKE[1]},
            "activity_delta": {"min": DELTA[0], "max": DELTA[1]},
        },
    }
    response = client.post("/v1/subjects", json=payload, headers=bearer(token))
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def _date(subject: dict[str, Any], offset: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


def _within_plan(recommendation: dict[str, Any]) -> None:
    assert INTAKE[0] - 1e-6 <= recommendation["energy_intake_kcal"] <= INTAKE[1] + 1e-6
    assert DELTA[0] - 1e-9 <= recommendation["activity_delta"] <= DELTA[1] + 1e-9
    bounds = recommendation["bounds"]
    assert INTAKE[0] - 1e-6 <= bounds["energy_intake_kcal"]["min"]
    assert bounds["energy_intake_kcal"]["max"] <= INTAKE[1] + 1e-6
    assert DELTA[0] - 1e-9 <= bounds["activity_delta"]["min"]
    assert bounds["activity_delta"]["max"] <= DELTA[1] + 1e-9


def _stored_as_sent(day: dict[str, Any], sent: dict[str, Any]) -> None:
    for name, value in sent.items():
        assert day[name] == value, name


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("case", list(LIMITS))
def test_a_day_at_its_schema_limits_is_stored_against_a_tight_plan(
    client: TestClient, clinician_token: str, controller: str, case: str
) -> None:
    subject = _tight_subject(client, clinician_token, controller)
    sent = LIMITS[case]
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{_date(subject, 1)}",
        json=sent,
        headers=bearer(clinician_token),
    )
    assert response.status_code == 200, response.text
    body = response.json()
    _stored_as_sent(body["day"], sent)
    _within_plan(body["recommendation"])
    # the stored recommendation, read back, is the same valid one
    read = client.get(
        f"/v1/subjects/{subject['id']}/recommendation", headers=bearer(clinician_token)
    )
    assert read.status_code == 200, read.text
    _within_plan(read.json())


@pytest.mark.parametrize("controller", ["allocation_fl", "tdc"])
def test_a_batch_at_the_limits_is_stored_and_advised_within_the_plan(
    client: TestClient, clinician_token: str, controller: str
) -> None:
    subject = _tight_subject(client, clinician_token, controller)
    days = [{"date": _date(subject, k + 1), **sent} for k, sent in enumerate(LIMITS.values())]
    response = client.post(
        f"/v1/subjects/{subject['id']}/days", json={"days": days}, headers=bearer(clinician_token)
    )
    assert response.status_code == 200, response.text
    body = response.json()
    for stored, sent in zip(body["days"], LIMITS.values(), strict=True):
        _stored_as_sent(stored, sent)
    _within_plan(body["recommendation"])


@pytest.mark.parametrize("controller", ["allocation_fl", "tdc"])
def test_held_advice_without_a_recent_weight_stays_within_the_plan(
    client: TestClient, clinician_token: str, controller: str
) -> None:
    """No weigh-in for over a week: the advice holds yesterday's inputs, clamped into the plan."""
    subject = _tight_subject(client, clinician_token, controller)
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{_date(subject, 10)}",
        json={"energy_intake_kcal": 15000.0, "activity_delta": 100.0},
        headers=bearer(clinician_token),
    )
    assert response.status_code == 200, response.text
    recommendation = response.json()["recommendation"]
    assert recommendation["status"] == "insufficient_data"
    _within_plan(recommendation)


def test_an_error_names_only_fields_the_request_sent(
    client: TestClient, clinician_token: str
) -> None:
    """The fault the issue reports: delta 21 on a plan whose delta maximum is 15."""
    payload = subject_payload()
    payload["plan"]["bounds"] = {"activity_delta": {"min": 0.0, "max": 15.0}}
    subject = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token)).json()
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{_date(subject, 1)}",
        json={"weight_kg": 99.8, "activity_delta": 21.0},
        headers=bearer(clinician_token),
    )
    assert response.status_code == 200, response.text
    recommendation = response.json()["recommendation"]
    assert 0.0 <= recommendation["activity_delta"] <= 15.0
