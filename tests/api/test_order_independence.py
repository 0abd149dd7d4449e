"""Estimates are a function of the stored inputs and plan versions alone (issue 21 item 5): the
same writes in another order give identical estimates, and a day without an intake log is filled
by the intake-bias filter, not by the recommendation issued at the time."""

from __future__ import annotations

import random
from datetime import timedelta
from typing import Any

from fastapi.testclient import TestClient

from tests.support import bearer, subject_payload, today

DAYS = 24


def _days() -> dict[int, dict[str, Any]]:
    """A subject losing weight who under-logs by 25% and skips some intake logs and weigh-ins."""
    rng = random.Random(3)
    out = {}
    for k in range(DAYS):
        day: dict[str, Any] = {"activity_delta": 2.0}
        if k % 5 != 3:
            day["weight_kg"] = round(100.0 - 0.08 * k + rng.uniform(-0.3, 0.3), 2)
        if k % 4 != 1:
            day["energy_intake_kcal"] = round(0.75 * 3100.0 * (1 + rng.uniform(-0.1, 0.1)), 1)
        out[k] = day
    return out


def _subject(client: TestClient, token: str) -> tuple[str, Any]:
    base_date = today() - timedelta(days=DAYS)
    payload = subject_payload()
    payload["baseline"]["date"] = base_date.isoformat()
    r = client.post("/v1/subjects", json=payload, headers=bearer(token))
    assert r.status_code == 201, r.text
    return r.json()["id"], base_date


def _estimates(client: TestClient, token: str, sid: str) -> list[dict[str, Any]]:
    r = client.get(f"/v1/subjects/{sid}/estimates", headers=bearer(token))
    assert r.status_code == 200, r.text
    return list(r.json()["items"])


def test_the_same_writes_in_two_orders_give_identical_estimates(
    client: TestClient, clinician_token: str
) -> None:
    days = _days()
    auth = bearer(clinician_token)
    results = []
    for order_seed in (None, 11):
        sid, base_date = _subject(client, clinician_token)
        order = list(range(DAYS))
        if order_seed is not None:
            random.Random(order_seed).shuffle(order)
        dxa_after = order.index(12)  # the DXA arrives in the middle of the writes
        for i, k in enumerate(order):
            d = (base_date + timedelta(days=k)).isoformat()
            r = client.put(f"/v1/subjects/{sid}/days/{d}", json=days[k], headers=auth)
            assert r.status_code == 200, r.text
            # a recommendation is issued after every write, for whatever day is next then
            assert client.get(f"/v1/subjects/{sid}/recommendation", headers=auth).status_code == 200
            if i == dxa_after:
                body = {"date": (base_date + timedelta(days=10)).isoformat(),
                        "method": "dxa", "fat_mass_kg": 29.1}  # fmt: skip
                headers = {**auth, "Idempotency-Key": f"dxa-{sid}"}
                r = client.post(f"/v1/subjects/{sid}/measurements", json=body, headers=headers)
                assert r.status_code == 201, r.text
        results.append(_estimates(client, clinician_token, sid))
    chronological, shuffled = results
    assert len(chronological) == DAYS + 1
    # identical to the bit, every field (intervals, bias, adherence included)
    assert chronological == shuffled
    assert any(e["inputs_assumed"] for e in chronological)
    # the under-report is seen: the bias is positive by the end
    assert chronological[-1]["intake_bias_kcal"] > 0


def test_an_unlogged_intake_is_not_read_as_zero_nor_as_the_recommendation(
    client: TestClient, clinician_token: str
) -> None:
    auth = bearer(clinician_token)
    sid, base_date = _subject(client, clinician_token)
    for k in range(6):
        d = (base_date + timedelta(days=k)).isoformat()
        log = {"weight_kg": 100.0, "energy_intake_kcal": 3500.0, "activity_delta": 0.0}
        assert client.put(f"/v1/subjects/{sid}/days/{d}", json=log, headers=auth).status_code == 200
    # day 6 logs a weight only; days 7 and 8 log nothing but day 8's weight
    d6 = (base_date + timedelta(days=6)).isoformat()
    r = client.put(f"/v1/subjects/{sid}/days/{d6}", json={"weight_kg": 100.0}, headers=auth)
    assert r.status_code == 200, r.text
    d8 = (base_date + timedelta(days=8)).isoformat()
    r = client.put(f"/v1/subjects/{sid}/days/{d8}", json={"weight_kg": 100.0}, headers=auth)
    assert r.status_code == 200, r.text
    est = {e["date"]: e for e in _estimates(client, clinician_token, sid)}
    # a stable weight at the logged 3500 kcal: the fill is near 3500, so the estimate holds;
    # read as 0 kcal the fat estimate would fall by about 0.3 kg a day
    morning9 = est[(base_date + timedelta(days=9)).isoformat()]
    morning6 = est[d6]
    assert morning9["inputs_assumed"]
    assert abs(morning9["fat_mass_kg"] - morning6["fat_mass_kg"]) < 0.05
    assert abs(morning9["intake_bias_kcal"]) < 200.0


def test_advice_follows_the_advice_issued_the_day_before(
    client: TestClient, clinician_token: str
) -> None:
    """Decision 0022: an issued recommendation is a stored input of the next one. The same logs
    written in date order (advice issued every day, each from the one before) and latest day
    first (no advice before day 5's) give the same estimates, different advice for day 5, and so
    different advice for day 6; what differs is exactly what was issued before."""
    auth = bearer(clinician_token)
    logs = {
        k: {"weight_kg": round(100.0 - 0.1 * k, 2), "energy_intake_kcal": 2900.0,
            "activity_delta": 1.0}
        for k in range(6)
    }  # fmt: skip
    advice = []
    for order in ([0, 1, 2, 3, 4], [4, 0, 1, 2, 3]):
        sid, base_date = _subject(client, clinician_token)
        for k in [*order, 5]:
            d = (base_date + timedelta(days=k)).isoformat()
            r = client.put(f"/v1/subjects/{sid}/days/{d}", json=logs[k], headers=auth)
            assert r.status_code == 200, r.text
        r = client.get(f"/v1/subjects/{sid}/recommendations", headers=auth)
        assert r.status_code == 200, r.text
        newest = {item["date"]: item for item in r.json()["items"]}  # in version order
        advice.append((newest, _estimates(client, clinician_token, sid)))
    (dated, dated_estimates), (latest_first, latest_first_estimates) = advice
    assert dated_estimates == latest_first_estimates
    day = [(base_date + timedelta(days=k)).isoformat() for k in (2, 5, 6)]
    assert day[0] in dated
    assert day[0] not in latest_first  # no advice before day 5's
    for d in day[1:]:
        # the rails and the change penalty hold each day near the advice before it
        assert abs(dated[d]["energy_intake_kcal"] - latest_first[d]["energy_intake_kcal"]) > 50, d
