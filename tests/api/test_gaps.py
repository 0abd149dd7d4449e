"""A gap in the logs (issue 27 item 1, decision 0033): advice dated the day it is for and
``stale`` after a gap; the plan re-planned from the first day back, with no catch-up."""

from __future__ import annotations

import uuid
from datetime import date, timedelta
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import AuditEntry, Recommendation
from tests.support import bearer, subject_payload, today

GAP = 21


def _subject(client: TestClient, token: str) -> dict[str, Any]:
    payload = subject_payload()
    start = today() - timedelta(days=120)
    payload["baseline"].update(date=start.isoformat(), weight_kg=100.0, energy_intake_kcal=2300.0)
    payload["plan"].update(
        target_kg=92.0,
        target_date=(date.fromisoformat(payload["baseline"]["date"]) + timedelta(days=180))
        .isoformat(),
        bounds={"energy_intake_kcal": {"min": 1200.0, "max": 2300.0},
                "activity_delta": {"min": 0.0, "max": 10.0}},
    )  # fmt: skip
    response = client.post("/v1/subjects", json=payload, headers=bearer(token))
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def _day(subject: dict[str, Any], k: int) -> date:
    return date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=k)


def _put(client: TestClient, token: str, subject: dict[str, Any], k: int, weight: float) -> Any:
    log = {"weight_kg": weight, "energy_intake_kcal": 2000.0, "activity_delta": 1.0}
    url = f"/v1/subjects/{subject['id']}/days/{_day(subject, k)}"
    r = client.put(url, json=log, headers=bearer(token))
    assert r.status_code == 200, r.text
    return r.json()


def _logged(client: TestClient, token: str, days: int) -> dict[str, Any]:
    """A subject who logged days 1..days, losing a little, then stopped."""
    subject = _subject(client, token)
    for k in range(1, days + 1):
        _put(client, token, subject, k, 100.0 - 0.04 * k)
    return subject


def _recommendation(client: TestClient, token: str, subject: dict[str, Any], **q: Any) -> Any:
    return client.get(f"/v1/subjects/{subject['id']}/recommendation", params=q,
                      headers=bearer(token))  # fmt: skip


def test_advice_asked_for_a_day_after_a_gap_is_dated_that_day_and_stale(
    client: TestClient, clinician_token: str
) -> None:
    subject = _logged(client, clinician_token, 30)
    latest = _recommendation(client, clinician_token, subject).json()
    assert latest["date"] == _day(subject, 31).isoformat()
    today = _day(subject, 30 + GAP + 1)
    r = _recommendation(client, clinician_token, subject, date=today.isoformat())
    assert r.status_code == 200, r.text
    rec = r.json()
    assert rec["date"] == today.isoformat()
    assert rec["status"] == "stale"
    # what the subject was last told is held, and nothing was stored for the unlogged days
    assert rec["energy_intake_kcal"] == latest["energy_intake_kcal"]
    assert rec["activity_delta"] == latest["activity_delta"]
    estimates = client.get(f"/v1/subjects/{subject['id']}/estimates",
                           headers=bearer(clinician_token)).json()  # fmt: skip
    assert estimates["items"][-1]["date"] == _day(subject, 31).isoformat()
    # the same question answers the same record; the default still advises the day after
    assert _recommendation(client, clinician_token, subject, date=today.isoformat()).json() == rec
    assert _recommendation(client, clinician_token, subject).json()["date"] == latest["date"]


def test_a_day_within_the_gap_limit_is_advised_as_usual(
    client: TestClient, clinician_token: str
) -> None:
    subject = _logged(client, clinician_token, 20)
    day = _day(subject, 24)  # three unlogged days after the day advised by default
    rec = _recommendation(client, clinician_token, subject, date=day.isoformat()).json()
    assert rec["date"] == day.isoformat()
    assert rec["status"] in ("ok", "saturated")


def test_a_day_after_tomorrow_is_422_naming_the_query(
    client: TestClient, clinician_token: str
) -> None:
    subject = _logged(client, clinician_token, 5)
    r = _recommendation(client, clinician_token, subject,
                        date=(today() + timedelta(days=2)).isoformat())  # fmt: skip
    assert r.status_code == 422
    assert r.json()["errors"][0]["loc"] == ["query", "date"]


def test_a_day_before_the_advised_one_is_422_naming_the_query(
    client: TestClient, clinician_token: str
) -> None:
    subject = _logged(client, clinician_token, 5)
    r = _recommendation(client, clinician_token, subject, date=_day(subject, 3).isoformat())
    assert r.status_code == 422
    problem = r.json()
    assert problem["errors"][0]["loc"] == ["query", "date"]
    assert _day(subject, 6).isoformat() in problem["errors"][0]["msg"]


def test_the_first_day_back_after_a_gap_replans_from_there(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    subject = _logged(client, clinician_token, 40)
    back = 40 + GAP + 1
    # 1.5 kg up after the holiday: the old reference is about 3 kg below it by now
    body = _put(client, clinician_token, subject, back, 100.0 - 0.04 * 40 + 1.5)
    rec = body["recommendation"]
    read = client.get(f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token)).json()
    plan = read["plan"]
    assert plan["version"] == 2
    assert plan["starts_on"] == _day(subject, back).isoformat()
    assert plan["initial_slope_kg_per_day"] == 0.0
    assert plan["target_kg"] == subject["plan"]["target_kg"]
    assert plan["target_date"] >= subject["plan"]["target_date"]
    # no catch-up: the reference starts at the output of the day back, the memory at zero
    # no catch-up: the reference starts at the output the controllers saw on the day back
    # (the weight as the observer was fed it), and the controller's memory at zero
    estimates = client.get(f"/v1/subjects/{subject['id']}/estimates",
                           headers=bearer(clinician_token)).json()["items"]  # fmt: skip
    on_back = next(e for e in estimates if e["date"] == _day(subject, back).isoformat())
    reference = client.get(
        f"/v1/subjects/{subject['id']}/reference", headers=bearer(clinician_token),
        params={"from": _day(subject, back).isoformat(), "to": _day(subject, back).isoformat()},
    ).json()  # fmt: skip
    assert abs(reference["items"][0]["reference_kg"] - on_back["observer_weight_kg"]) < 1e-6
    stored = db_session.get(Recommendation, uuid.UUID(rec["id"]))
    assert stored is not None
    assert stored.inputs["plan_version"] == 2
    assert abs(stored.inputs["controller_memory"]) < 0.1
    event = db_session.scalars(
        select(AuditEntry).where(
            AuditEntry.action == "plan.replan", AuditEntry.subject_id == uuid.UUID(subject["id"])
        )
    ).one()
    assert event.detail["gap_days"] == GAP
    assert event.detail["starts_on"] == _day(subject, back).isoformat()
    # the next day is not a new gap
    _put(client, clinician_token, subject, back + 1, 100.0 - 0.04 * 40 + 1.4)
    again = client.get(f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token)).json()
    assert again["plan"]["version"] == 2


def test_a_short_break_or_a_late_day_inside_it_keeps_the_plan(
    client: TestClient, clinician_token: str
) -> None:
    subject = _logged(client, clinician_token, 10)
    _put(client, clinician_token, subject, 18, 99.5)  # seven days without a log: not a gap
    _put(client, clinician_token, subject, 14, 99.6)  # a late day inside the break
    read = client.get(f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token)).json()
    assert read["plan"]["version"] == 1
    assert read["plan"]["starts_on"] == subject["baseline"]["date"]


def test_a_batch_that_comes_back_after_a_gap_replans_once(
    client: TestClient, clinician_token: str
) -> None:
    subject = _logged(client, clinician_token, 10)
    days = [{"date": _day(subject, k).isoformat(), "weight_kg": 99.0, "activity_delta": 1.0}
            for k in range(30, 33)]  # fmt: skip
    r = client.post(f"/v1/subjects/{subject['id']}/days", json={"days": days},
                   headers=bearer(clinician_token))  # fmt: skip
    assert r.status_code == 200, r.text
    read = client.get(f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token)).json()
    assert read["plan"]["version"] == 2
    assert read["plan"]["starts_on"] == _day(subject, 30).isoformat()
