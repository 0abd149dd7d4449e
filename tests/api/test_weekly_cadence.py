"""A weekly check-in plan through the API (issue 32 item 2, decision 0038): the advice changes at
most once a week, a late log mid-week changes nothing told, a missed check-in happens on the
first day back, and the cadence is a plan version."""

from __future__ import annotations

from datetime import date, timedelta
from typing import Any

from fastapi.testclient import TestClient

from tests.support import bearer, clinic_subject, error_locs, subject_payload, today


def _day(subject: dict[str, Any], k: int) -> date:
    return date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=k)


def _put(client: TestClient, token: str, subject: dict[str, Any], k: int, weight: float) -> Any:
    log = {"weight_kg": weight, "energy_intake_kcal": 2100.0, "activity_delta": 1.0}
    url = f"/v1/subjects/{subject['id']}/days/{_day(subject, k)}"
    r = client.put(url, json=log, headers=bearer(token))
    assert r.status_code == 200, r.text
    rec = r.json()["recommendation"]
    assert rec["date"] == _day(subject, k + 1).isoformat()
    return rec


def _targets(rec: dict[str, Any]) -> tuple[float, float]:
    return rec["energy_intake_kcal"], rec["activity_delta"]


def _weight(k: int) -> float:
    # a subject behind the plan: a slow loss with a day-to-day swing, so a daily plan moves
    return 100.0 - 0.01 * k + (0.4 if k % 2 else -0.4)


def test_weekly_advice_changes_only_at_a_check_in(client: TestClient, clinician_token: str) -> None:
    subject = clinic_subject(client, clinician_token, cadence="weekly")
    assert subject["plan"]["cadence"] == "weekly"
    assert subject["plan"]["maintenance_band_kg"] == 1.0
    told = {k + 1: _put(client, clinician_token, subject, k, _weight(k)) for k in range(1, 22)}
    assert all(told[d]["check_in_date"] is not None for d in told)
    changes = [d for d in range(3, 23) if _targets(told[d]) != _targets(told[d - 1])]
    assert changes
    assert all(d % 7 == 0 for d in changes), changes
    # each record names the check-in its targets were set on
    assert told[10]["check_in_date"] == _day(subject, 7).isoformat()
    assert told[7]["check_in_date"] == _day(subject, 7).isoformat()
    # and the check-in's reasons: why the week's targets are what they are
    assert told[7]["reasons"]
    assert told[10]["reasons"] == told[7]["reasons"]
    assert told[10]["explanation"] == told[7]["explanation"]
    # a daily plan given the same logs moves more often
    daily = clinic_subject(client, clinician_token)
    advice = {k + 1: _put(client, clinician_token, daily, k, _weight(k)) for k in range(1, 22)}
    moved = [d for d in range(3, 23) if _targets(advice[d]) != _targets(advice[d - 1])]
    assert len(moved) > len(changes)


def test_a_late_log_mid_week_changes_nothing_told(client: TestClient, clinician_token: str) -> None:
    subject = clinic_subject(client, clinician_token, cadence="weekly")
    for k in range(1, 10):
        before = _put(client, clinician_token, subject, k, _weight(k))
    # day 5 corrected by 3 kg on day 9: the estimates move, this week's advice does not
    url = f"/v1/subjects/{subject['id']}/days/{_day(subject, 5)}"
    r = client.put(url, json={"weight_kg": 97.0, "energy_intake_kcal": 2100.0,
                              "activity_delta": 1.0}, headers=bearer(clinician_token))  # fmt: skip
    assert r.status_code == 200, r.text
    after = r.json()["recommendation"]
    assert after["date"] == before["date"]
    assert _targets(after) == _targets(before)
    got = client.get(f"/v1/subjects/{subject['id']}/recommendation",
                     headers=bearer(clinician_token)).json()  # fmt: skip
    assert _targets(got) == _targets(before)


def test_a_missed_check_in_happens_on_the_first_day_back(
    client: TestClient, clinician_token: str
) -> None:
    subject = clinic_subject(client, clinician_token, cadence="weekly")
    for k in range(1, 6):
        last_week = _put(client, clinician_token, subject, k, _weight(k))
    # nothing logged on days 6-9: the check-in of day 7 passed; advice for day 10 is asked
    back = [_put(client, clinician_token, subject, k, _weight(k) - 1.0) for k in range(9, 16)]
    # day 10 is the week's check-in (asked late); days 11-13 hold it; day 14 is the next one
    assert _targets(back[0]) != _targets(last_week)
    assert all(_targets(rec) == _targets(back[0]) for rec in back[1:4])
    assert [rec["date"] for rec in back[:5]] == [_day(subject, k).isoformat()
                                                 for k in range(10, 15)]  # fmt: skip


def test_weekly_advice_needs_an_allocation_controller(
    client: TestClient, clinician_token: str
) -> None:
    payload = subject_payload()
    payload["plan"].update(controller="tdc", cadence="weekly")
    r = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    assert r.status_code == 422, r.text
    assert ["body", "plan", "cadence"] in error_locs(r.json())
    payload["plan"].update(controller="allocation_fl", cadence="monthly")
    r = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    assert r.status_code == 422
    assert ["body", "plan", "cadence"] in error_locs(r.json())
    payload["plan"].update(cadence="weekly", maintenance_band_kg=0.0)
    r = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    assert r.status_code == 422
    assert ["body", "plan", "maintenance_band_kg"] in error_locs(r.json())


def test_switching_cadence_is_a_plan_version(client: TestClient, clinician_token: str) -> None:
    subject = clinic_subject(client, clinician_token)
    assert subject["plan"]["cadence"] == "daily"
    url = f"/v1/subjects/{subject['id']}"
    etag = client.get(url, headers=bearer(clinician_token)).headers["etag"]
    plan = {k: subject["plan"][k] for k in ("output", "controller", "target_kg")}
    plan["target_date"] = (today() + timedelta(days=200)).isoformat()  # a version starts today
    r = client.patch(url, json={"plan": {**plan, "cadence": "weekly", "maintenance_band_kg": 0.5}},
                     headers={**bearer(clinician_token), "If-Match": etag})  # fmt: skip
    assert r.status_code == 200, r.text
    got = r.json()["plan"]
    assert (got["version"], got["cadence"], got["maintenance_band_kg"]) == (2, "weekly", 0.5)
    rec = client.get(f"/v1/subjects/{subject['id']}/recommendation",
                     headers=bearer(clinician_token)).json()  # fmt: skip
    assert rec["check_in_date"] == rec["date"]  # the new version's first advice is a check-in
