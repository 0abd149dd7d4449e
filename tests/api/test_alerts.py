"""Alerts through the API (issue 31 item 2): one alert per episode whatever the writes, the
evidence, open -> acknowledged -> resolved (by the rules or by hand), audited, the inbox's
filters and reach, a subject's rule overrides, and the sweep for what time alone sets off."""

from __future__ import annotations

import itertools
import uuid
from datetime import date, timedelta
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Alert, AuditEntry, Subject
from app.services import alerts
from tests.support import assert_problem, bearer, error_locs, today

GAP = range(5, 13)  # days after the baseline with nothing logged
ODD = 20  # the morning someone else stood on the scale
LOG_RULES = ("no_weigh_in", "no_intake_log", "wrong_person")


def _days(baseline: str) -> list[dict[str, Any]]:
    """Days 1-29 after the baseline (the last is yesterday): a gap in the logs on days 5-12
    and a weigh-in 9 kg off on day 20, noted (and the day after, back)."""
    start = date.fromisoformat(baseline)
    out = []
    for k in range(1, 30):
        if k in GAP:
            continue
        day: dict[str, Any] = {
            "date": (start + timedelta(days=k)).isoformat(),
            "weight_kg": round(100.0 - 0.05 * k, 2),
            "energy_intake_kcal": 3000.0,
        }
        if k == ODD:
            day.update(weight_kg=109.0, note="visitor")
        if k == ODD + 1:
            day["note"] = "own weight again"
        out.append(day)
    return out


def _alerts(client: TestClient, token: str, **params: Any) -> list[dict[str, Any]]:
    r = client.get("/v1/alerts", params={"limit": 1000, **params}, headers=bearer(token))
    assert r.status_code == 200, r.text
    items: list[dict[str, Any]] = r.json()["items"]
    return items


def _episodes(items: list[dict[str, Any]], subject_id: str) -> list[tuple[str, str]]:
    return sorted(
        (a["rule"], a["started_on"])
        for a in items
        if a["subject_id"] == subject_id and a["rule"] in LOG_RULES
    )


def test_a_30_day_batch_sync_raises_each_episode_once(
    client: TestClient, clinician_token: str, make_subject: Any, db_session: Session
) -> None:
    h = bearer(clinician_token)
    batched, daily = make_subject(clinician_token), make_subject(clinician_token)
    days = _days(batched["baseline"]["date"])
    r = client.post(f"/v1/subjects/{batched['id']}/days", json={"days": days}, headers=h)
    assert r.status_code == 200, r.text
    for day in days:  # the twin posts the same days one at a time, as a phone would
        body = {k: v for k, v in day.items() if k != "date"}
        r = client.put(f"/v1/subjects/{daily['id']}/days/{day['date']}", json=body, headers=h)
        assert r.status_code == 200, r.text
    items = _alerts(client, clinician_token)
    start = date.fromisoformat(batched["baseline"]["date"])
    # the gap: 4 days without a weigh-in (and an intake log) from day 8, cleared on day 13
    gap_start = (start + timedelta(days=4 + 4)).isoformat()
    odd = (start + timedelta(days=ODD)).isoformat()
    want = [("no_intake_log", gap_start), ("no_weigh_in", gap_start), ("wrong_person", odd)]
    assert _episodes(items, batched["id"]) == want
    # one day at a time, each write saw the weeks not yet posted as a gap: those episodes were
    # real when raised and resolved as the days came in; the batch's are among its own, and no
    # two of its alerts are one episode (no two of a rule share a day)
    twin = [a for a in items if a["subject_id"] == daily["id"] and a["rule"] in LOG_RULES]
    assert set(want) <= set(_episodes(twin, daily["id"]))
    assert all(a["state"] == "resolved" for a in twin if (a["rule"], a["started_on"]) not in want)
    for rule in LOG_RULES:
        spans = sorted((a["started_on"], a["last_seen_on"]) for a in twin if a["rule"] == rule)
        assert all(b[0] > a[1] for a, b in itertools.pairwise(spans)), spans
    by_rule = {a["rule"]: a for a in items if a["subject_id"] == batched["id"]}
    gap = by_rule["no_weigh_in"]
    assert (gap["state"], gap["resolution"]) == ("resolved", "cleared")
    assert gap["resolved_by"] is None
    assert gap["last_seen_on"] == (start + timedelta(days=12)).isoformat()
    assert gap["evidence"]["last_weighed_on"] == (start + timedelta(days=4)).isoformat()
    assert gap["evidence"]["days_without"] == 8
    assert by_rule["wrong_person"]["evidence"]["weight_score_sd"] >= 8.0
    # the same batch again, and every day once more: nothing new
    before = len(items)
    r = client.post(f"/v1/subjects/{batched['id']}/days", json={"days": days}, headers=h)
    assert r.status_code == 200
    assert len(_alerts(client, clinician_token)) == before
    raised = db_session.scalars(select(AuditEntry).where(AuditEntry.action == "alert.raise")).all()
    assert len(raised) == before
    assert all(e.principal_id is None for e in raised)
    assert {e.detail["id"] for e in raised} == {a["id"] for a in items}


def test_an_open_alert_resolves_when_its_condition_clears(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    h = bearer(clinician_token)
    base = subject["baseline"]["date"]
    r = client.put(
        f"/v1/subjects/{subject['id']}/days/{base}", json={"weight_kg": 100.0}, headers=h
    )
    assert r.status_code == 200
    open_ = _alerts(client, clinician_token, rule="no_weigh_in", state="open")
    assert len(open_) == 1
    assert open_[0]["started_on"] == (date.fromisoformat(base) + timedelta(days=4)).isoformat()
    assert open_[0]["last_seen_on"] == today().isoformat()
    r = client.put(
        f"/v1/subjects/{subject['id']}/days/{today().isoformat()}",
        json={"weight_kg": 99.0, "note": "back"},
        headers=h,
    )
    assert r.status_code == 200, r.text
    [done] = _alerts(client, clinician_token, rule="no_weigh_in")
    assert (done["id"], done["state"], done["resolution"]) == (
        open_[0]["id"],
        "resolved",
        "cleared",
    )


def test_acknowledge_then_resolve_by_hand_is_audited_and_idempotent(
    client: TestClient,
    clinician_token: str,
    other_clinician_token: str,
    subject: dict[str, Any],
) -> None:
    h = bearer(clinician_token)
    base = subject["baseline"]["date"]
    client.put(f"/v1/subjects/{subject['id']}/days/{base}", json={"weight_kg": 100.0}, headers=h)
    [alert] = _alerts(client, clinician_token, rule="no_weigh_in")
    url = f"/v1/alerts/{alert['id']}"
    # another clinician's alert is not found, as everywhere
    assert_problem(
        client.post(f"{url}/acknowledge", headers=bearer(other_clinician_token)),
        404,
        "/problems/not-found",
    )
    ack = client.post(f"{url}/acknowledge", headers=h)
    assert ack.status_code == 200, ack.text
    body = ack.json()
    assert body["state"] == "acknowledged"
    assert body["acknowledged_at"] is not None
    assert client.post(f"{url}/acknowledge", headers=h).json() == body
    done = client.post(f"{url}/resolve", headers=h).json()
    assert (done["state"], done["resolution"]) == ("resolved", "by_hand")
    assert done["resolved_by"] == body["acknowledged_by"]
    assert client.post(f"{url}/resolve", headers=h).json() == done
    assert_problem(client.post(f"{url}/acknowledge", headers=h), 409, "/problems/conflict")
    # the episode goes on (still no weigh-in), but is not raised again
    client.put(f"/v1/subjects/{subject['id']}/days/{base}", json={"weight_kg": 100.1}, headers=h)
    assert [a["id"] for a in _alerts(client, clinician_token, rule="no_weigh_in")] == [alert["id"]]
    trail = client.get(
        f"/v1/subjects/{subject['id']}/audit", params={"limit": 1000}, headers=h
    ).json()["items"]
    actions = [e["action"] for e in trail if e["action"].startswith("alert.")]
    assert actions.count("alert.raise") >= 1
    assert actions.count("alert.acknowledge") == 1
    assert [
        e["detail"].get("resolution")
        for e in trail
        if e["action"] == "alert.resolve" and e["detail"]["id"] == alert["id"]
    ] == ["by_hand"]


def test_the_inbox_filters_and_keeps_to_the_callers_reach(
    client: TestClient,
    clinician_token: str,
    other_clinician_token: str,
    admin_token: str,
    subject: dict[str, Any],
    other_subject: dict[str, Any],
    device_token: str,
) -> None:
    for token, s in ((clinician_token, subject), (other_clinician_token, other_subject)):
        base = s["baseline"]["date"]
        client.put(
            f"/v1/subjects/{s['id']}/days/{base}", json={"weight_kg": 100.0}, headers=bearer(token)
        )
    mine = _alerts(client, clinician_token)
    assert mine
    assert {a["subject_id"] for a in mine} == {subject["id"]}
    assert {a["subject_id"] for a in _alerts(client, admin_token)} == {
        subject["id"],
        other_subject["id"],
    }
    assert _alerts(client, clinician_token, state="resolved") == []
    assert {a["rule"] for a in _alerts(client, clinician_token, rule="no_intake_log")} == {
        "no_intake_log"
    }
    assert _alerts(client, clinician_token, subject_id=subject["id"]) == mine
    page = client.get("/v1/alerts", params={"limit": 1}, headers=bearer(clinician_token)).json()
    assert (len(page["items"]), page["total"]) == (1, len(mine))
    assert_problem(
        client.get(
            "/v1/alerts",
            params={"subject_id": other_subject["id"]},
            headers=bearer(clinician_token),
        ),
        404,
        "/problems/not-found",
    )
    bad = client.get(
        "/v1/alerts", params={"state": "closed", "rule": "nope"}, headers=bearer(clinician_token)
    )
    body = assert_problem(bad, 422, "/problems/validation-error")
    assert error_locs(body) == [["query", "state", 0], ["query", "rule", 0]]
    assert_problem(
        client.get("/v1/alerts", headers=bearer(device_token)), 403, "/problems/forbidden"
    )


def test_rule_overrides_are_checked_field_by_field_and_re_evaluate(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    h = bearer(clinician_token)
    url = f"/v1/subjects/{subject['id']}/alert-rules"
    base = subject["baseline"]["date"]
    client.put(f"/v1/subjects/{subject['id']}/days/{base}", json={"weight_kg": 100.0}, headers=h)
    shown = client.get(url, headers=h).json()
    assert shown["overrides"] == {}
    assert shown["effective"]["no_weigh_in"] == {"enabled": True, "days": 4}
    bad = client.put(
        url,
        json={
            "no_weigh_in": {"days": 0},
            "fluid_shift": {"sd": "3"},
            "low_adherence": {"level": 2},
            "saturated": {"enabled": 0},  # a switch is true or false, not a number
            "nope": {},
        },
        headers=h,
    )
    body = assert_problem(bad, 422, "/problems/validation-error")
    assert sorted(error_locs(body)) == sorted(
        [
            ["body", "no_weigh_in", "days"],
            ["body", "fluid_shift", "sd"],
            ["body", "low_adherence", "level"],
            ["body", "saturated", "enabled"],
            ["body", "nope"],
        ]
    )
    assert client.get(url, headers=h).json() == shown  # nothing changed
    ok = client.put(
        url, json={"no_weigh_in": {"enabled": False}, "no_intake_log": {"days": 10}}, headers=h
    )
    assert ok.status_code == 200, ok.text
    assert ok.json()["effective"]["no_weigh_in"]["enabled"] is False
    assert ok.json()["effective"]["no_intake_log"]["days"] == 10
    assert ok.json()["defaults"] == shown["defaults"]
    # the open no-weigh-in alert resolves (its rule is off); no-intake-log's restarts at day 10
    states = {a["rule"]: (a["state"], a["started_on"]) for a in _alerts(client, clinician_token)}
    assert states["no_weigh_in"][0] == "resolved"
    start = date.fromisoformat(base)
    open_logs = _alerts(client, clinician_token, rule="no_intake_log", state="open")
    assert [a["started_on"] for a in open_logs] == [(start + timedelta(days=10)).isoformat()]


def test_the_sweep_raises_what_time_alone_sets_off_once(
    client: TestClient, clinician_token: str, subject: dict[str, Any], db_session: Session
) -> None:
    # created 30 days after its baseline, nothing logged since: no write evaluated it
    assert _alerts(client, clinician_token) == []
    first = alerts.sweep(db_session)
    assert first["subjects"] == 1
    assert first["raised"] >= 2
    rules = {a["rule"] for a in _alerts(client, clinician_token, state="open")}
    assert {"no_weigh_in", "no_intake_log"} <= rules
    again = alerts.sweep(db_session)
    assert (again["raised"], again["resolved"]) == (0, 0)
    stored = db_session.scalars(select(Alert)).all()
    assert len(stored) == first["raised"]
    # tomorrow the episodes go on: still one alert each, seen one day later
    later = alerts.sweep(db_session, today=today() + timedelta(days=1))
    assert later["raised"] == 0
    assert later["updated"] >= 2


def test_a_fluid_episode_stays_one_alert_as_the_window_moves_past_it(
    client: TestClient, subject: dict[str, Any], db_session: Session
) -> None:
    # a week of high weigh-in scores, then ordinary ones: each morning stored and evaluated as
    # its write would (from its own day), and on after it: one alert, resolved once
    from app.db.models import Estimate
    from app.db.session import write_transaction

    start = date.fromisoformat(subject["baseline"]["date"])
    scores = dict.fromkeys(range(1, 30), 0.0)
    scores.update({10: 2.4, 11: 1.2, 12: 1.9, 13: 2.0, 14: 2.0, 15: 1.8, 16: -0.9, 17: 0.7})
    sid = uuid.UUID(subject["id"])
    for k, z in scores.items():
        day = start + timedelta(days=k)
        db_session.add(Estimate(
            subject_id=sid, date=day, fat_mass_kg=30.0, lean_mass_kg=45.0, ecf_kg=25.0,
            weight_kg=100.0, measured_weight_kg=100.0, inputs_assumed=False, q=0.0,
            weight_score_sd=z,
        ))  # fmt: skip
        db_session.commit()
        row = db_session.get(Subject, sid)
        assert row is not None
        with write_transaction(db_session, row):
            alerts.evaluate(db_session, row, day, today=day)
    fluid = db_session.scalars(select(Alert).where(Alert.rule == "fluid_shift")).all()
    # the CUSUM (score - 0.5 sd) reaches 3 sd on day 12 and stays there through day 18
    assert [(a.started_on, a.last_seen_on, a.state) for a in fluid] == [
        (start + timedelta(days=12), start + timedelta(days=18), "resolved")
    ]
