"""Estimates, recommendations (issued once, versioned, immutable) and forecasts over HTTP."""

from __future__ import annotations

import uuid
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Recommendation
from tests.support import PROBLEM_JSON, assert_problem, bearer, error_locs


def _day(subject: dict[str, Any], k: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=k)).isoformat()


def _log(client: TestClient, token: str, subject: dict[str, Any], k: int, **fields: Any) -> Any:
    body = {"weight_kg": 100.0 - 0.05 * k, "energy_intake_kcal": 3300.0, "activity_delta": 2.0}
    body.update(fields)
    r = client.put(
        f"/v1/subjects/{subject['id']}/days/{_day(subject, k)}", json=body, headers=bearer(token)
    )
    assert r.status_code == 200, r.text
    return r.json()


def test_first_read_issues_later_reads_return_the_record(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    _log(client, clinician_token, subject, 1)
    url = f"/v1/subjects/{subject['id']}/recommendation"
    first = client.get(url, headers=bearer(clinician_token)).json()
    again = client.get(url, headers=bearer(clinician_token)).json()
    assert again == first
    assert first["date"] == _day(subject, 2)  # the day after the latest log


def test_a_changed_log_issues_a_new_version_and_keeps_the_old(
    client: TestClient, clinician_token: str, subject: dict[str, Any], db_session: Session
) -> None:
    _log(client, clinician_token, subject, 1)
    _log(client, clinician_token, subject, 2)
    url = f"/v1/subjects/{subject['id']}/recommendation"
    v1 = client.get(url, headers=bearer(clinician_token)).json()
    _log(client, clinician_token, subject, 2, weight_kg=99.2)  # a corrected weigh-in
    v2 = client.get(url, headers=bearer(clinician_token)).json()
    assert v2["date"] == v1["date"]
    assert v2["version"] == v1["version"] + 1
    assert v2["id"] != v1["id"]
    listed = client.get(
        f"/v1/subjects/{subject['id']}/recommendations", headers=bearer(clinician_token)
    ).json()["items"]
    assert [r["id"] for r in listed if r["date"] == v1["date"]] == [v1["id"], v2["id"]]
    row = db_session.scalars(
        select(Recommendation).where(Recommendation.id == uuid.UUID(v1["id"]))
    ).one()
    row.energy_intake_kcal = 1.0
    with pytest.raises(ValueError, match="immutable"):
        db_session.flush()
    db_session.rollback()


def test_a_late_log_changes_estimates_from_its_date_only(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    for k in range(1, 8):
        if k != 4:
            _log(client, clinician_token, subject, k)
    url = f"/v1/subjects/{subject['id']}/estimates"
    before = client.get(url, headers=bearer(clinician_token)).json()["items"]
    _log(client, clinician_token, subject, 4, weight_kg=99.9)
    after = client.get(url, headers=bearer(clinician_token)).json()["items"]
    assert before[:4] == after[:4]
    assert before[4] != after[4]
    assert after[4]["measured_weight_kg"] == 99.9


def test_missing_inputs_are_assumed_from_the_recommendation(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    _log(client, clinician_token, subject, 1)
    rec = client.get(
        f"/v1/subjects/{subject['id']}/recommendation", headers=bearer(clinician_token)
    ).json()
    # day 2: a weigh-in only; intake and activity fall back to day 2's recommendation
    r = client.put(
        f"/v1/subjects/{subject['id']}/days/{_day(subject, 2)}",
        json={"weight_kg": 99.9},
        headers=bearer(clinician_token),
    )
    assert r.status_code == 200
    _log(client, clinician_token, subject, 3)
    est = client.get(
        f"/v1/subjects/{subject['id']}/estimates?from={_day(subject, 3)}&to={_day(subject, 3)}",
        headers=bearer(clinician_token),
    ).json()["items"]
    assert rec["date"] == _day(subject, 2)
    assert est[0]["inputs_assumed"] is True


def test_estimates_filter_and_errors(
    client: TestClient, clinician_token: str, subject: dict[str, Any], other_clinician_token: str
) -> None:
    _log(client, clinician_token, subject, 1)
    url = f"/v1/subjects/{subject['id']}/estimates"
    assert client.get(url, headers=bearer(clinician_token)).json()["total"] == 3  # days 0, 1, 2
    body = assert_problem(
        client.get(url + "?from=12", headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )
    assert ["query", "from"] in error_locs(body)
    assert_problem(
        client.get(url, headers=bearer(other_clinician_token)), 404, "/problems/not-found"
    )
    assert_problem(client.get(url), 401, "/problems/unauthorized")


def test_recommendation_errors(
    client: TestClient, clinician_token: str, other_clinician_token: str, subject: dict[str, Any]
) -> None:
    url = f"/v1/subjects/{subject['id']}/recommendation"
    assert_problem(
        client.get(url, headers=bearer(other_clinician_token)), 404, "/problems/not-found"
    )
    assert_problem(client.get(url), 401, "/problems/unauthorized")
    r = client.get("/v1/subjects/not-a-uuid/recommendation", headers=bearer(clinician_token))
    assert r.status_code == 422
    assert r.headers["content-type"].startswith(PROBLEM_JSON)


def test_stateless_forecast_and_its_errors(client: TestClient, clinician_token: str) -> None:
    body = {
        "baseline": {"weight_kg": 100, "fat_mass_kg": 30, "energy_intake_kcal": 3500},
        "days": 10,
        "schedule": [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 4}],
    }
    r = client.post("/v1/forecast", json=body, headers=bearer(clinician_token))
    assert r.status_code == 200, r.text
    assert len(r.json()["weight_kg"]) == 11
    assert r.json()["weight_kg"][-1] < 100
    bad = {**body, "days": 0}
    problem = assert_problem(
        client.post("/v1/forecast", json=bad, headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )
    assert ["body", "days"] in error_locs(problem)
    fat = {**body, "baseline": {**body["baseline"], "fat_mass_kg": 120}}
    assert_problem(
        client.post("/v1/forecast", json=fat, headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )
    assert_problem(client.post("/v1/forecast", json=body), 401, "/problems/unauthorized")


def test_subject_forecast_under_schedule_and_plan(
    client: TestClient, clinician_token: str, subject: dict[str, Any], other_clinician_token: str
) -> None:
    _log(client, clinician_token, subject, 1)
    url = f"/v1/subjects/{subject['id']}/forecast"
    sched = client.post(
        url,
        json={
            "days": 20,
            "schedule": [{"from_day": 0, "energy_intake_kcal": 2500, "activity_delta": 5}],
        },
        headers=bearer(clinician_token),
    )
    assert sched.status_code == 200, sched.text
    doc = sched.json()
    assert doc["mode"] == "schedule"
    assert doc["date"][0] == _day(subject, 2)
    assert len(doc["weight_kg"]) == 21
    plan = client.post(url, json={"days": 20}, headers=bearer(clinician_token)).json()
    assert plan["mode"] == "plan"
    assert len(plan["energy_intake_kcal"]) == 20
    assert plan["weight_kg"][-1] < plan["weight_kg"][0]
    assert_problem(
        client.post(url, json={"days": 20}, headers=bearer(other_clinician_token)),
        404,
        "/problems/not-found",
    )
    assert_problem(
        client.post(url, json={"days": 9999}, headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )


def test_reference_endpoint_matches_issued_recommendations(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    _log(client, clinician_token, subject, 1)
    rec = client.get(
        f"/v1/subjects/{subject['id']}/recommendation", headers=bearer(clinician_token)
    ).json()
    url = f"/v1/subjects/{subject['id']}/reference"
    points = client.get(url, params={"limit": 1000}, headers=bearer(clinician_token)).json()
    points = points["items"]
    assert points[0]["date"] == subject["baseline"]["date"]
    assert points[0]["reference_kg"] == pytest.approx(100.0)
    assert points[-1]["date"] == subject["plan"]["target_date"]
    assert points[-1]["reference_kg"] == pytest.approx(70.0)
    by_date = {p["date"]: p["reference_kg"] for p in points}
    assert by_date[rec["date"]] == pytest.approx(rec["reference_kg"], abs=1e-12)
    later = client.get(
        url + f"?from={subject['plan']['target_date']}&to=2099-01-01",
        headers=bearer(clinician_token),
    )
    assert later.status_code == 422  # over ten years in one request
    assert_problem(later, 422, "/problems/validation-error")


def test_recommendation_reports_the_bounds_in_force(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    _log(client, clinician_token, subject, 1, energy_intake_kcal=3300.0, activity_delta=2.0)
    rec = client.get(
        f"/v1/subjects/{subject['id']}/recommendation", headers=bearer(clinician_token)
    ).json()
    ei, delta = rec["bounds"]["energy_intake_kcal"], rec["bounds"]["activity_delta"]
    # the plan's 3000-3500 kcal and 0-20, narrowed by the 300 kcal and 5 daily-step rails
    assert ei["max"] == pytest.approx(min(3500.0, 3300.0 + 300.0))
    assert delta["max"] == pytest.approx(2.0 + 5.0)
    assert ei["min"] <= rec["energy_intake_kcal"] <= ei["max"]
    assert delta["min"] <= rec["activity_delta"] <= delta["max"]
