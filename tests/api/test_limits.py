"""Bounds everywhere (issue 21, item 1): each limit of ``app/limits.py`` refused as a problem
document naming the field, on both engines, and shown in the OpenAPI schema.

Limits relative to today use a pinned clock (``pinned_today``) wherever the test sits on the
boundary itself, so a run across midnight UTC cannot change the answer.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from app import limits
from app.db import models
from tests.support import assert_problem, bearer, error_locs, subject_payload, today

PINNED = date(2031, 6, 15)


@pytest.fixture
def pinned_today(monkeypatch: pytest.MonkeyPatch) -> date:
    """The service's clock reads ``PINNED`` as today (UTC)."""
    monkeypatch.setattr(limits, "today_utc", lambda: PINNED)
    return PINNED


def _subject(baseline: date, target: date | None = None, **plan: Any) -> dict[str, Any]:
    payload = subject_payload()
    payload["baseline"]["date"] = baseline.isoformat()
    payload["plan"]["target_date"] = (target or baseline + timedelta(days=500)).isoformat()
    payload["plan"].update(plan)
    return payload


def _locs(response: Any) -> list[str]:
    body = assert_problem(response, 422, "/problems/validation-error")
    return [".".join(map(str, loc)) for loc in error_locs(body)]


def _count(session: Session, model: type[models.Base]) -> int:
    return int(session.scalar(select(func.count()).select_from(model)) or 0)


# the baseline date: 1900-01-01 .. today


@pytest.mark.parametrize(
    ("baseline", "ok"),
    [
        (date(1899, 12, 31), False),
        (date(1, 1, 1), False),
        (date(1900, 1, 1), True),
        (PINNED, True),
        (PINNED + timedelta(days=1), False),
        (date(2100, 1, 1), False),
        (date(9999, 12, 31), False),
    ],
)
def test_the_baseline_date_lies_between_1900_and_today(
    client: TestClient,
    clinician_token: str,
    db_session: Session,
    pinned_today: date,
    baseline: date,
    ok: bool,
) -> None:
    target = date.fromordinal(min(baseline.toordinal() + 500, date.max.toordinal()))
    payload = _subject(baseline, target)
    payload["birth_date"] = None
    response = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    if ok:
        assert response.status_code == 201, response.text
        return
    assert _locs(response) == ["body.baseline.date"]
    assert _count(db_session, models.Subject) == 0


def test_a_birth_date_before_1900_is_refused(client: TestClient, clinician_token: str) -> None:
    payload = subject_payload(birth_date="1899-12-31")
    response = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    assert _locs(response) == ["body.birth_date"]


# the history cap: nothing is dated after baseline + MAX_HISTORY_DAYS


@pytest.fixture
def old_subject(client: TestClient, clinician_token: str) -> dict[str, Any]:
    """A subject whose baseline lies more than the history cap before today."""
    baseline = today() - timedelta(days=limits.MAX_HISTORY_DAYS + 40)
    response = client.post("/v1/subjects", json=_subject(baseline), headers=bearer(clinician_token))
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def _after_baseline(subject: dict[str, Any], days: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=days)).isoformat()


def test_a_day_after_the_history_cap_is_refused(
    client: TestClient, clinician_token: str, old_subject: dict[str, Any], db_session: Session
) -> None:
    day = _after_baseline(old_subject, limits.MAX_HISTORY_DAYS + 1)
    response = client.put(
        f"/v1/subjects/{old_subject['id']}/days/{day}",
        json={"weight_kg": 99.0},
        headers=bearer(clinician_token),
    )
    assert _locs(response) == ["path.day"]
    assert str(limits.MAX_HISTORY_DAYS) in response.json()["errors"][0]["msg"]
    assert _count(db_session, models.DayLog) == 0
    assert _count(db_session, models.Estimate) == 0


def test_the_last_day_of_the_history_cap_is_stored(
    client: TestClient, clinician_token: str, old_subject: dict[str, Any], db_session: Session
) -> None:
    day = _after_baseline(old_subject, limits.MAX_HISTORY_DAYS)
    response = client.put(
        f"/v1/subjects/{old_subject['id']}/days/{day}",
        json={"weight_kg": 99.0},
        headers=bearer(clinician_token),
    )
    assert response.status_code == 200, response.text
    # one estimate per morning from the baseline through the advised day, no more
    assert _count(db_session, models.Estimate) <= limits.MAX_HISTORY_DAYS + 2


def test_a_batch_day_after_the_history_cap_is_refused(
    client: TestClient, clinician_token: str, old_subject: dict[str, Any], db_session: Session
) -> None:
    days = [
        {"date": _after_baseline(old_subject, 1), "weight_kg": 99.0},
        {"date": _after_baseline(old_subject, limits.MAX_HISTORY_DAYS + 1), "weight_kg": 99.0},
    ]
    response = client.post(
        f"/v1/subjects/{old_subject['id']}/days",
        json={"days": days},
        headers=bearer(clinician_token),
    )
    assert _locs(response) == ["body.days.1.date"]
    assert _count(db_session, models.DayLog) == 0


def test_a_measurement_after_the_history_cap_is_refused(
    client: TestClient, clinician_token: str, old_subject: dict[str, Any], db_session: Session
) -> None:
    body = {
        "date": _after_baseline(old_subject, limits.MAX_HISTORY_DAYS + 1),
        "method": "dxa",
        "fat_mass_kg": 29.0,
    }
    response = client.post(
        f"/v1/subjects/{old_subject['id']}/measurements",
        json=body,
        headers=bearer(clinician_token),
    )
    assert _locs(response) == ["body.date"]
    assert _count(db_session, models.Measurement) == 0


def test_a_day_before_the_baseline_is_refused(
    client: TestClient, clinician_token: str, old_subject: dict[str, Any]
) -> None:
    response = client.put(
        f"/v1/subjects/{old_subject['id']}/days/{_after_baseline(old_subject, -1)}",
        json={"weight_kg": 99.0},
        headers=bearer(clinician_token),
    )
    assert _locs(response) == ["path.day"]


# target dates: after the plan's start, within the history cap


@pytest.mark.parametrize(
    ("offset", "ok"),
    [(0, False), (1, True), (limits.MAX_HISTORY_DAYS, True), (limits.MAX_HISTORY_DAYS + 1, False)],
)
def test_the_target_date_lies_after_the_baseline_within_the_cap(
    client: TestClient, clinician_token: str, db_session: Session, offset: int, ok: bool
) -> None:
    baseline = today() - timedelta(days=30)
    # a one-day plan keeps the weight (any change in a day is faster than the safe rate)
    payload = _subject(baseline, baseline + timedelta(days=offset), target_kg=100.0)
    response = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    if ok:
        assert response.status_code == 201, response.text
        return
    assert _locs(response) == ["body.plan.target_date"]
    assert _count(db_session, models.Subject) == 0


def test_a_new_plan_version_past_the_cap_is_refused(
    client: TestClient, clinician_token: str, subject: dict[str, Any], db_session: Session
) -> None:
    plan = {
        **subject_payload()["plan"],
        "target_date": _after_baseline(subject, limits.MAX_HISTORY_DAYS + 1),
    }
    url = f"/v1/subjects/{subject['id']}"
    etag = client.get(url, headers=bearer(clinician_token)).headers["etag"]
    response = client.patch(
        url, json={"plan": plan}, headers={**bearer(clinician_token), "If-Match": etag}
    )
    assert _locs(response) == ["body.plan.target_date"]
    assert _count(db_session, models.Plan) == 1


# forecast horizons


def _forecast(days: Any) -> dict[str, Any]:
    return {
        "baseline": {"weight_kg": 100, "fat_mass_kg": 30, "energy_intake_kcal": 3500},
        "days": days,
    }


def test_the_stateless_forecast_horizon_is_capped(client: TestClient, clinician_token: str) -> None:
    at_cap = client.post(
        "/v1/forecast", json=_forecast(limits.MAX_FORECAST_DAYS), headers=bearer(clinician_token)
    )
    assert at_cap.status_code == 200, at_cap.text
    assert len(at_cap.json()["day"]) == limits.MAX_FORECAST_DAYS + 1
    over = client.post(
        "/v1/forecast",
        json=_forecast(limits.MAX_FORECAST_DAYS + 1),
        headers=bearer(clinician_token),
    )
    assert _locs(over) == ["body.days"]


def test_a_schedule_entry_past_the_horizon_cap_is_refused(
    client: TestClient, clinician_token: str
) -> None:
    body = _forecast(10)
    body["schedule"] = [
        {"from_day": limits.MAX_FORECAST_DAYS + 1, "energy_intake_kcal": 3000, "activity_delta": 0}
    ]
    response = client.post("/v1/forecast", json=body, headers=bearer(clinician_token))
    assert _locs(response) == ["body.schedule.0.from_day"]


def test_the_subject_forecast_horizon_is_capped(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    path = f"/v1/subjects/{subject['id']}/forecast"
    h = bearer(clinician_token)
    schedule = [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 2}]
    at_cap = client.post(
        path, json={"days": limits.MAX_SUBJECT_FORECAST_DAYS, "schedule": schedule}, headers=h
    )
    assert at_cap.status_code == 200, at_cap.text
    assert len(at_cap.json()["day"]) == limits.MAX_SUBJECT_FORECAST_DAYS + 1
    over = client.post(path, json={"days": limits.MAX_SUBJECT_FORECAST_DAYS + 1}, headers=h)
    assert _locs(over) == ["body.days"]


@pytest.mark.parametrize("mode", ["plan", "schedule"])
def test_a_subject_forecast_past_the_end_of_the_calendar_is_422_not_500(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    db_session: Session,
    mode: str,
) -> None:
    """A subject stored before the baseline bounds (here: its baseline moved to 9999-12-01)."""
    db_session.execute(
        update(models.Subject)
        .where(models.Subject.id == uuid.UUID(subject["id"]))
        .values(baseline_date=date(9999, 12, 1))
    )
    db_session.execute(delete(models.Estimate))
    db_session.commit()
    body: dict[str, Any] = {"days": 60}
    if mode == "schedule":
        body["schedule"] = [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 2}]
    response = client.post(
        f"/v1/subjects/{subject['id']}/forecast", json=body, headers=bearer(clinician_token)
    )
    assert _locs(response) == ["body.days"]
    assert "9999-12-31" in response.json()["errors"][0]["msg"]


# whole numbers: JSON Schema's integer includes 730.0


@pytest.mark.parametrize(("days", "ok"), [(30.0, True), (30, True), (30.5, False), ("30", False),
                                          (True, False), (-0.0, False)])  # fmt: skip
def test_a_forecast_horizon_is_a_whole_number_written_either_way(
    client: TestClient, clinician_token: str, days: Any, ok: bool
) -> None:
    body = _forecast(days)
    body["schedule"] = [{"from_day": 0.0, "energy_intake_kcal": 3000, "activity_delta": 0}]
    response = client.post("/v1/forecast", json=body, headers=bearer(clinician_token))
    if ok:
        assert response.status_code == 200, response.text
        assert response.json()["day"][-1] == 30
        return
    assert _locs(response) == ["body.days"]


def test_a_subject_forecast_takes_730_point_0_days(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    path = f"/v1/subjects/{subject['id']}/forecast"
    schedule = [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 2}]
    response = client.post(
        path, json={"days": 730.0, "schedule": schedule}, headers=bearer(clinician_token)
    )
    assert response.status_code == 200, response.text
    refused = client.post(
        path, json={"days": 730.5, "schedule": schedule}, headers=bearer(clinician_token)
    )
    assert _locs(refused) == ["body.days"]


@pytest.mark.parametrize(("lifetime", "ok"), [(30.0, True), (30.5, False)])
def test_a_token_lifetime_is_a_whole_number_written_either_way(
    client: TestClient, clinician_token: str, subject: dict[str, Any], lifetime: float, ok: bool
) -> None:
    response = client.post(
        f"/v1/subjects/{subject['id']}/device-tokens",
        json={"name": "phone", "expires_in_days": lifetime},
        headers=bearer(clinician_token),
    )
    if ok:
        assert response.status_code == 201, response.text
        return
    assert _locs(response) == ["body.expires_in_days"]


# the limits in the OpenAPI document


def _property(schemas: dict[str, Any], model: str, name: str) -> dict[str, Any]:
    prop: dict[str, Any] = schemas[model]["properties"][name]
    return prop


def test_the_openapi_schema_shows_every_limit(client: TestClient) -> None:
    document = client.get("/openapi.json").json()
    schemas = document["components"]["schemas"]
    prop: Callable[[str, str], dict[str, Any]] = lambda m, n: _property(schemas, m, n)  # noqa: E731
    assert "1900-01-01" in prop("BaselineIn", "date")["description"]
    assert "future" in prop("BaselineIn", "date")["description"]
    assert str(limits.MAX_HISTORY_DAYS) in prop("PlanIn", "target_date")["description"]
    assert str(limits.MAX_HISTORY_DAYS) in prop("DayBatchItem", "date")["description"]
    assert str(limits.MAX_HISTORY_DAYS) in prop("MeasurementCreate", "date")["description"]
    put_day = document["paths"]["/v1/subjects/{subject_id}/days/{day}"]["put"]
    day = next(p for p in put_day["parameters"] if p["name"] == "day")
    assert str(limits.MAX_HISTORY_DAYS) in day["description"]
    assert prop("ForecastRequest", "days")["maximum"] == limits.MAX_FORECAST_DAYS
    assert prop("ScheduleItem", "from_day")["maximum"] == limits.MAX_FORECAST_DAYS
    assert prop("SubjectForecastRequest", "days")["maximum"] == limits.MAX_SUBJECT_FORECAST_DAYS
    assert prop("ForecastRequest", "days")["type"] == "integer"
    assert prop("DayBatch", "days")["maxItems"] == limits.MAX_BATCH_DAYS


def test_the_reference_span_is_capped(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    url = f"/v1/subjects/{subject['id']}/reference?from={_after_baseline(subject, 0)}"
    h = bearer(clinician_token)
    at_cap = client.get(
        f"{url}&to={_after_baseline(subject, limits.MAX_REFERENCE_DAYS)}", headers=h
    )
    assert at_cap.status_code == 200, at_cap.text
    assert at_cap.json()["total"] == limits.MAX_REFERENCE_DAYS + 1
    over = client.get(
        f"{url}&to={_after_baseline(subject, limits.MAX_REFERENCE_DAYS + 1)}", headers=h
    )
    assert _locs(over) == ["query.to"]
