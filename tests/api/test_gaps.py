"""A gap in the logs (issue 27 item 1, decision 0033): advice dated the day it is for and
``stale`` after a gap."""

from __future__ import annotations

from datetime import date, timedelta
from typing import Any

from fastapi.testclient import TestClient

from tests.support import bearer, clinic_subject, today

GAP = 21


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
    subject = clinic_subject(client, token)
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
