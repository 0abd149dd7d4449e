"""The stateless forecast's choice of physiology: the paper's model or Hall's adult model."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

from tests.support import assert_problem, bearer, error_locs

BODY: dict[str, Any] = {
    "baseline": {"weight_kg": 100, "fat_mass_kg": 30, "energy_intake_kcal": 3500},
    "days": 60,
    "schedule": [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 0}],
}
PERSON = {"sex": "male", "age_years": 40, "height_m": 1.8}


def test_forecast_states_the_model_that_produced_it(
    client: TestClient, clinician_token: str
) -> None:
    paper = client.post("/v1/forecast", json=BODY, headers=bearer(clinician_token))
    hall = client.post(
        "/v1/forecast", json={**BODY, "model": "hall", "person": PERSON},
        headers=bearer(clinician_token),
    )  # fmt: skip
    assert paper.status_code == 200, paper.text
    assert hall.status_code == 200, hall.text
    assert paper.json()["model"] == "paper"
    doc = hall.json()
    assert doc["model"] == "hall"
    assert len(doc["weight_kg"]) == 61
    assert doc["weight_kg"][0] == 100
    assert doc["fat_mass_kg"][0] == 30
    parts = doc["fat_mass_kg"][-1] + doc["lean_mass_kg"][-1] + doc["ecf_kg"][-1]
    assert abs(parts - doc["weight_kg"][-1]) < 1e-9
    # A 500 kcal/day cut loses weight on both physiologies, by different amounts.
    assert doc["weight_kg"][-1] < 100
    assert doc["weight_kg"][-1] != paper.json()["weight_kg"][-1]


def test_hall_forecast_needs_a_person_and_derives_lean_mass(
    client: TestClient, clinician_token: str
) -> None:
    problem = assert_problem(
        client.post("/v1/forecast", json={**BODY, "model": "hall"},
                    headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )  # fmt: skip
    assert ["body"] in error_locs(problem)
    given_lean = {**BODY, "model": "hall", "person": PERSON,
                  "baseline": {**BODY["baseline"], "lean_mass_kg": 45}}  # fmt: skip
    assert_problem(
        client.post("/v1/forecast", json=given_lean, headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )
    unknown = {**BODY, "model": "other"}
    problem = assert_problem(
        client.post("/v1/forecast", json=unknown, headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )
    assert ["body", "model"] in error_locs(problem)


def test_a_forecast_that_leaves_the_physical_ranges_is_422(
    client: TestClient, clinician_token: str
) -> None:
    starving = {
        "baseline": {"weight_kg": 75, "fat_mass_kg": 5, "energy_intake_kcal": 2500},
        "days": 3000,
        "schedule": [{"from_day": 0, "energy_intake_kcal": 0, "activity_delta": 0}],
    }
    for model in ("paper", "hall"):
        body = {**starving, "model": model}
        if model == "hall":
            body["person"] = PERSON
        problem = assert_problem(
            client.post("/v1/forecast", json=body, headers=bearer(clinician_token)),
            422,
            "/problems/out-of-physical-range",
        )
        assert "would fall to" in problem["detail"]
