"""Advice within the clinician's bounds and the safety limits, over HTTP (decision 0022)."""

from __future__ import annotations

from datetime import date, timedelta
from typing import Any

from fastapi.testclient import TestClient

from tests.support import bearer, planned_subject, subject_payload


def _put(client: TestClient, token: str, subject: dict[str, Any], k: int, **log: Any) -> Any:
    day = date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=k)
    r = client.put(f"/v1/subjects/{subject['id']}/days/{day}", json=log, headers=bearer(token))
    assert r.status_code == 200, r.text
    return r.json()


def test_one_logged_700_kcal_day_keeps_the_next_advice_within_the_plan_bounds(
    client: TestClient, clinician_token: str
) -> None:
    subject = planned_subject(client, clinician_token)
    for k in range(1, 20):
        _put(client, clinician_token, subject, k, weight_kg=100.0 - 0.05 * k,
             energy_intake_kcal=2000.0, activity_delta=1.0)  # fmt: skip
    body = _put(client, clinician_token, subject, 20, weight_kg=99.0,
                energy_intake_kcal=700.0, activity_delta=1.0)  # fmt: skip
    rec = body["recommendation"]
    # the rail (700 + 300 = 1000 kcal) lies below the plan's floor: the floor wins
    assert rec["energy_intake_kcal"] >= 1200.0 - 1e-6
    assert rec["bounds"]["energy_intake_kcal"]["min"] >= 1200.0


def test_plan_settings_round_trip_and_default(client: TestClient, clinician_token: str) -> None:
    default = planned_subject(client, clinician_token)["plan"]
    assert (default["ei_change_weight"], default["delta_change_weight"]) == (200.0, 2e6)
    assert default["max_lean_fraction_of_loss"] is None
    stated = planned_subject(
        client, clinician_token, ei_change_weight=50.0, delta_change_weight=5e5,
        max_lean_fraction_of_loss=0.25,
    )["plan"]  # fmt: skip
    assert (stated["ei_change_weight"], stated["delta_change_weight"]) == (50.0, 5e5)
    assert stated["max_lean_fraction_of_loss"] == 0.25


def test_a_lean_share_goal_that_binds_is_reported(client: TestClient, clinician_token: str) -> None:
    # 30 kg of fat: about a quarter of a loss is lean in the model, above a 10% goal
    subject = planned_subject(client, clinician_token, max_lean_fraction_of_loss=0.1)
    # a steady weight above the plan's reference on the logged maintenance: a loss is due
    body = _put(client, clinician_token, subject, 1, weight_kg=100.0,
                energy_intake_kcal=2300.0, activity_delta=0.0)  # fmt: skip
    rec = body["recommendation"]
    assert rec["output_kg"] > rec["reference_kg"]
    assert "max_lean_fraction_of_loss" in rec["active_bounds"]
    # no loss at all: the intake stays at the plan's maximum, no activity asked
    assert rec["energy_intake_kcal"] == 2300.0
    assert rec["activity_delta"] == 0.0


def test_one_change_weight_alone_is_422(client: TestClient, clinician_token: str) -> None:
    payload = subject_payload()
    payload["plan"]["ei_change_weight"] = 10.0
    response = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    assert response.status_code == 422
