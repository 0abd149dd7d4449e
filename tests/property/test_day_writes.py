"""Day writes in any order (issue 21, item 6), through the application's real client on both
engines: any interleaving of a set of day writes, with corrections (earlier versions of a day
written before its final one), partial writes (fields absent keep, ``null`` clears) and
retries (the same write sent again, by ``PUT`` or by the batch route), stores what a serial
write of each day's final values stores: the same day rows, the same estimates with the same
controller memories, and a recommendation for the same state (its intake and activity start
from the advice issued the day before, decision 0022, so they may differ). And the stored
estimates, built by the writes' resumed replays, are what the service's replay from the
baseline gives (the service level of "resuming a replay from any day equals the full replay").

Every day from the baseline to the last one written carries a logged intake and activity in
the end, so no estimate depends on a recommendation issued at the time of a write (the fill
of days without them is issue 21, item 5: once that is order-independent, these writes should
leave days out and clear intakes too).
"""

from __future__ import annotations

import uuid
from datetime import date, timedelta
from typing import Any

from fastapi.testclient import TestClient
from hypothesis import given, note
from hypothesis import strategies as st
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models, repository
from app.services import estimation
from tests.support import bearer, subject_payload

Version = dict[str, Any]
# (offset from the baseline, the day's versions oldest first, times each is sent)
DayPlan = tuple[int, list[Version], list[int]]
DAY_COLUMNS = (
    "date", "weight_kg", "energy_intake_kcal", "carbohydrate_g", "fat_g", "protein_g",
    "activity_delta", "physical_activity_kcal", "note",
)  # fmt: skip
ESTIMATE_COLUMNS = (
    "date", "fat_mass_kg", "lean_mass_kg", "ecf_kg", "weight_kg", "measured_weight_kg",
    "days_since_dxa", "inputs_assumed", "q", "weight_residual_kg", "controller_memory",
)  # fmt: skip
RECOMMENDATION_FIELDS = (
    "date", "energy_intake_kcal", "activity_delta", "physical_activity_kcal", "reference_kg",
    "output_kg", "status", "active_bounds", "residual_slope_kg_per_day",
)  # fmt: skip

# values a day may take: weights within 5 kg of each other (no note needed for a jump),
# intake and activity inside the default plan's bounds
weights = st.floats(98.0, 101.0).map(lambda w: round(w, 2))
intakes = st.floats(2600.0, 3500.0).map(lambda e: round(e, 1))
deltas = st.floats(0.0, 12.0).map(lambda d: round(d, 3))
carbs = st.floats(150.0, 500.0).map(lambda c: round(c, 1))
notes = st.sampled_from(["ate out", "travel day", "late weigh-in"])


@st.composite
def partial_versions(draw: st.DrawFn) -> Version:
    """An earlier write of a day: any non-empty subset of its fields, a value or null each."""
    options: dict[str, st.SearchStrategy[Any]] = {
        "weight_kg": st.none() | weights,
        "energy_intake_kcal": st.none() | intakes,
        "activity_delta": st.none() | deltas,
        "carbohydrate_g": st.none() | carbs,
        "note": st.none() | notes,
    }
    names = draw(st.sets(st.sampled_from(sorted(options)), min_size=1))
    return {name: draw(options[name]) for name in sorted(names)}


@st.composite
def final_versions(draw: st.DrawFn) -> Version:
    """A day's last write: intake and activity logged; weight, carbohydrate and note given,
    cleared or left as the earlier writes made them."""
    version: Version = {"energy_intake_kcal": draw(intakes), "activity_delta": draw(deltas)}
    for name, values in (("weight_kg", weights), ("carbohydrate_g", carbs), ("note", notes)):
        choice = draw(st.sampled_from(["set", "clear", "keep"]))
        if choice == "set":
            version[name] = draw(values)
        elif choice == "clear":
            version[name] = None
    return version


@st.composite
def day_plans(draw: st.DrawFn, offset: int) -> DayPlan:
    versions = [*draw(st.lists(partial_versions(), max_size=2)), draw(final_versions())]
    sends = draw(st.lists(st.integers(1, 2), min_size=len(versions), max_size=len(versions)))
    return offset, versions, sends


@st.composite
def write_patterns(draw: st.DrawFn) -> tuple[list[DayPlan], list[tuple[int, Version, str]]]:
    """Every day from the baseline on for a few days (a day left out would be filled with a
    recommendation: see the module docstring), and every send of every version in one
    interleaving that keeps each day's versions in order (a retry of a stale version after a
    newer one would be a new write, not a retry). Each send goes by PUT or by the batch
    route."""
    days = draw(st.integers(2, 6))
    plans = [draw(day_plans(offset)) for offset in range(days)]
    queues = {
        offset: [v for v, n in zip(versions, sends, strict=True) for _ in range(n)]
        for offset, versions, sends in plans
    }
    labels = [offset for offset, queue in queues.items() for _ in queue]
    order = draw(st.permutations(labels))
    events = []
    for offset in order:
        route = draw(st.sampled_from(["put", "put", "batch"]))
        events.append((offset, queues[offset].pop(0), route))
    return plans, events


def _final(versions: list[Version]) -> Version:
    merged: Version = {}
    for version in versions:
        merged.update(version)
    return merged


def _write(
    client: TestClient, token: str, subject: dict[str, Any], offset: int, body: Version, route: str
) -> None:
    day = (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()
    base = f"/v1/subjects/{subject['id']}/days"
    if route == "put":
        response = client.put(f"{base}/{day}", json=body, headers=bearer(token))
    else:
        response = client.post(base, json={"days": [{"date": day, **body}]}, headers=bearer(token))
    assert response.status_code in (200, 201), response.text


def _stored(db_session: Session, subject_id: str) -> tuple[list[tuple[Any, ...]], ...]:
    sid = uuid.UUID(subject_id)
    days = db_session.scalars(
        select(models.DayLog).where(models.DayLog.subject_id == sid).order_by(models.DayLog.date)
    ).all()
    estimates = db_session.scalars(
        select(models.Estimate)
        .where(models.Estimate.subject_id == sid)
        .order_by(models.Estimate.date)
    ).all()
    return (
        [tuple(getattr(row, c) for c in DAY_COLUMNS) for row in days],
        [tuple(getattr(row, c) for c in ESTIMATE_COLUMNS) for row in estimates],
    )


def _recommendation(client: TestClient, token: str, subject_id: str) -> dict[str, Any]:
    response = client.get(f"/v1/subjects/{subject_id}/recommendation", headers=bearer(token))
    assert response.status_code == 200, response.text
    body = response.json()
    return {name: body.get(name) for name in RECOMMENDATION_FIELDS}


@given(write_patterns())
def test_any_order_and_retries_store_what_a_serial_write_stores(
    client: TestClient,
    clinician_token: str,
    db_session: Session,
    pattern: tuple[list[DayPlan], list[tuple[int, Version, str]]],
) -> None:
    plans, events = pattern
    payload = subject_payload()
    created = [
        client.post(
            "/v1/subjects",
            json={**payload, "external_id": f"{payload['external_id']}-{k}"},
            headers=bearer(clinician_token),
        )
        for k in ("any", "serial")
    ]
    assert [r.status_code for r in created] == [201, 201]
    shuffled, serial = (r.json() for r in created)

    for offset, body, route in events:
        _write(client, clinician_token, shuffled, offset, body, route)
    for offset, versions, _ in sorted(plans):
        final = {name: value for name, value in _final(versions).items() if value is not None}
        _write(client, clinician_token, serial, offset, final, "put")
    note(f"{len(events)} writes for {len(plans)} days")

    got, expected = _stored(db_session, shuffled["id"]), _stored(db_session, serial["id"])
    assert got[0] == expected[0], "the day rows differ"
    assert got[1] == expected[1], "the estimates differ"
    # The recommendation's state (its date, the output and the reference it steers by) is the
    # same; its inputs are not compared: they start from the advice issued the day before
    # (decision 0022's rails and change penalty), which is what was told at the time, so a
    # history of other writes may leave a different one.
    got_rec = _recommendation(client, clinician_token, shuffled["id"])
    want_rec = _recommendation(client, clinician_token, serial["id"])
    for name in ("date", "output_kg", "reference_kg"):
        assert got_rec[name] == want_rec[name], name

    # the service's replay from the baseline gives what the writes' resumed replays stored
    subject = db_session.get(models.Subject, uuid.UUID(shuffled["id"]))
    assert subject is not None
    window = estimation.replay(
        db_session, subject, repository.current_plan(db_session, subject.id), subject.baseline_date
    )
    db_session.rollback()
    stored = got[1]
    assert [e.day for e in window.estimates] == list(range(len(stored)))
    for est, memory, row in zip(window.estimates, window.memories, stored, strict=True):
        assert row[1:4] == (est.F, est.L, est.ECF)
        assert memory == row[-1]
