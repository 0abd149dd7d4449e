"""One salty morning is an outlier, not a month of advice (issue 27 item 3, decision 0031): a
+2 kg overnight jump is Huber-weighted by the filter, fed to the observer pulled in to 3 sd,
flagged on its estimate, and the flag clears when the weight returns."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.support import bearer, subject_payload, today

DAYS = 40
JUMP_DAY = 20


def _subject(
    client: TestClient, token: str, jump: float
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    base = today() - timedelta(days=DAYS)
    payload = subject_payload()
    payload["external_id"] = f"{payload['external_id']}-{jump}"
    payload["baseline"]["date"] = base.isoformat()
    r = client.post("/v1/subjects", json=payload, headers=bearer(token))
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    advice = []
    for k in range(DAYS):
        weight = 100.0 - 0.05 * k + (jump if k == JUMP_DAY else 0.0)
        body = {"weight_kg": round(weight, 2), "energy_intake_kcal": 3300.0, "activity_delta": 1.0}
        r = client.put(f"/v1/subjects/{sid}/days/{(base + timedelta(days=k)).isoformat()}",
                       json=body, headers=bearer(token))  # fmt: skip
        assert r.status_code == 200, r.text
        advice.append(r.json()["recommendation"])
    rows = client.get(f"/v1/subjects/{sid}/estimates?limit=1000", headers=bearer(token))
    return rows.json()["items"], advice


def test_a_salty_morning_is_flagged_and_moves_little(
    client: TestClient, clinician_token: str
) -> None:
    steady, steady_advice = _subject(client, clinician_token, 0.0)
    salty, salty_advice = _subject(client, clinician_token, 2.0)
    assert all(e["flags"] == [] for e in steady)
    flagged = [i for i, e in enumerate(salty) if e["flags"]]
    assert flagged == [JUMP_DAY]
    assert salty[JUMP_DAY]["flags"] == ["suspected_fluid_shift"]
    assert salty[JUMP_DAY]["weight_score_sd"] > 3.0
    # the reading is kept; the observer was fed it less the filter's transient water: less
    # than half of the jump reached it
    jump = salty[JUMP_DAY]["measured_weight_kg"] - steady[JUMP_DAY]["measured_weight_kg"]
    assert jump == pytest.approx(2.0)
    fed = salty[JUMP_DAY]["observer_weight_kg"] - steady[JUMP_DAY]["observer_weight_kg"]
    assert 0.0 < fed < 1.0
    for a, b in zip(steady, salty, strict=True):
        # served fat and the observer's fat, at any time
        assert abs(a["fat_mass_kg"] - b["fat_mass_kg"]) <= 0.3
        assert abs(a["observer_fat_mass_kg"] - b["observer_fat_mass_kg"]) <= 0.3
    # the advice a week later (the advice issued after the morning of JUMP_DAY + 7)
    week = JUMP_DAY + 7
    change = salty_advice[week]["energy_intake_kcal"] - steady_advice[week]["energy_intake_kcal"]
    assert abs(change) <= 50.0


def test_the_day_itself_carries_the_flag_in_writes_and_lists(
    client: TestClient, clinician_token: str
) -> None:
    base = today() - timedelta(days=DAYS)
    payload = subject_payload()
    payload["baseline"]["date"] = base.isoformat()
    r = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    sid = r.json()["id"]
    days = [{"date": (base + timedelta(days=k)).isoformat(),
             "weight_kg": round(100.0 - 0.05 * k + (2.0 if k == JUMP_DAY else 0.0), 2),
             "energy_intake_kcal": 3300.0, "activity_delta": 1.0}
            for k in range(JUMP_DAY + 1)]  # fmt: skip
    r = client.post(f"/v1/subjects/{sid}/days", json={"days": days},
                    headers=bearer(clinician_token))  # fmt: skip
    assert r.status_code == 200, r.text
    batch = r.json()["days"]
    assert [d["flags"] for d in batch[:-1]] == [[]] * JUMP_DAY
    assert batch[-1]["flags"] == ["suspected_fluid_shift"]
    listed = client.get(f"/v1/subjects/{sid}/days", headers=bearer(clinician_token)).json()
    assert [d["flags"] for d in listed["items"]] == [d["flags"] for d in batch]
    # the next morning back on the trend: its own day is clean, the jump day stays flagged
    nxt = {"weight_kg": round(100.0 - 0.05 * (JUMP_DAY + 1), 2), "energy_intake_kcal": 3300.0,
           "activity_delta": 1.0}  # fmt: skip
    day = (base + timedelta(days=JUMP_DAY + 1)).isoformat()
    r = client.put(f"/v1/subjects/{sid}/days/{day}", json=nxt, headers=bearer(clinician_token))
    assert r.json()["day"]["flags"] == []
    listed = client.get(f"/v1/subjects/{sid}/days", headers=bearer(clinician_token)).json()
    assert listed["items"][JUMP_DAY]["flags"] == ["suspected_fluid_shift"]
    assert listed["items"][-1]["flags"] == []
