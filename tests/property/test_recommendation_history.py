"""A recommendation is a function of the stored logs, the plan versions and the recommendations
issued before it (decision 0022, "After the merge"; issue 21, items 5 and 6).

Its daily rails and change penalty start from the advice issued for the day before, an
immutable stored record, so that record is one of its inputs. Two subjects that reach the same
stored logs and the same issued recommendation for day L (the latest logged day) by different
write orders get the same recommendation for day L + 1, every field: intake, activity, status,
active bounds, the bounds, the bias and the inputs recorded with it.

How two write histories reach the same issued recommendation for day L: a recommendation is
issued for the morning after the latest log, and logs are never deleted, so once day L is
logged no recommendation for a day up to L is issued again. Before that (phase 1) the two
subjects either make the same writes in the same order, or make the same writes in different
orders that both start with the latest of those days, so that neither ever issues one for a
day before it (the first recommendation of the chain has no advice before it, and the last
version of it is a function of the logs alone). After it (phase 2), day L's versions, late
corrections of earlier days (clears included) and DXA results arrive in a different order in
each subject, the first being a write of day L.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import date
from typing import Any

from fastapi.testclient import TestClient
from hypothesis import event, given, note
from hypothesis import strategies as st
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.schemas.day import DAY_FIELDS
from tests.property.test_day_writes import (
    Pattern,
    Version,
    Writer,
    cleared_versions,
    day_versions,
    dxa_results,
    final_values,
    interleavings,
    stored,
    two_subjects,
    versions,
    write_all,
)

# every stored field of a recommendation but its identity, version and time of issue, and the
# recorded inputs but the plan's id (each subject has its own plan)
RECOMMENDATION_COLUMNS = (
    "date", "energy_intake_kcal", "activity_delta", "physical_activity_kcal", "reference_kg",
    "output_kg", "controller", "status", "active_bounds", "residual_slope_kg_per_day",
    "reasons", "model_version",
)  # fmt: skip
PUBLIC_IGNORED = ("id", "version", "issued_at")


@dataclass(frozen=True)
class History:
    """Phase 1 and phase 2 of each subject (events as ``test_day_writes.interleavings``), and
    each day's final values."""

    last: int
    mode: str
    phase1: tuple[Pattern, Pattern]
    phase2: tuple[Pattern, Pattern]
    final: dict[int, Version]


@st.composite
def histories(draw: st.DrawFn) -> History:
    mode = draw(st.sampled_from(["other orders", "same, in date order", "same"]))
    last = draw(st.integers(2, 6))  # day L; the recommendation compared is for L + 1
    earlier = draw(st.sets(st.integers(0, last - 3))) if last > 2 else set()
    prior = sorted(earlier | {last - 2, last - 1})
    early = {o: [(v, draw(st.integers(1, 2))) for v in draw(day_versions())] for o in prior}
    late: dict[int, list[tuple[Version, int]]] = {}
    for o in prior:
        if draw(st.booleans()):
            before = final_values([v for v, _ in early[o]])
            version = draw(cleared_versions(before) | versions())
            late[o] = [(version, draw(st.integers(1, 2)))]
    late[last] = [(v, draw(st.integers(1, 2))) for v in draw(day_versions())]
    dxas = [
        draw(dxa_results(offset))
        for offset in sorted(draw(st.sets(st.integers(1, last), max_size=2)))
    ]
    shared = mode != "other orders"
    if shared:
        one = draw(interleavings(early, []))
        if mode == "same, in date order":  # every day then gets advice with some before it
            one.sort(key=lambda ev: ev[1] if ev[0] == "day" else -1)
        phase1 = (Pattern(early, [], one), Pattern(early, [], one))
    else:
        a, b = (draw(interleavings(early, [], first=prior[-1])) for _ in "ab")
        phase1 = (Pattern(early, [], a), Pattern(early, [], b))
    a, b = (draw(interleavings(late, dxas, first=last)) for _ in "ab")
    phase2 = (Pattern(late, dxas, a), Pattern(late, dxas, b))
    final = {
        o: final_values([v for v, _ in early.get(o, [])] + [v for v, _ in late.get(o, [])])
        for o in sorted({*early, *late})
    }
    return History(last, mode, phase1, phase2, final)


def issued(db_session: Session, subject_id: str) -> dict[str, tuple[Any, ...]]:
    """The newest issued recommendation per date, every stored field but its identity."""
    rows = db_session.scalars(
        select(models.Recommendation)
        .where(models.Recommendation.subject_id == uuid.UUID(subject_id))
        .order_by(models.Recommendation.date, models.Recommendation.version)
    ).all()
    newest = {}
    for row in rows:
        inputs = {k: v for k, v in row.inputs.items() if k != "plan_id"}
        newest[row.date.isoformat()] = (*(getattr(row, c) for c in RECOMMENDATION_COLUMNS), inputs)
    return newest


@given(histories())
def test_the_same_logs_and_advice_before_give_the_same_recommendation(
    client: TestClient, clinician_token: str, db_session: Session, history: History
) -> None:
    writers = [Writer(client, clinician_token, s) for s in two_subjects(client, clinician_token)]
    requests = 0
    for writer, one, two in zip(writers, history.phase1, history.phase2, strict=True):
        requests += write_all(writer, one) + write_all(writer, two)
    event(f"phase 1: {history.mode}")
    note(f"{requests} requests in all, days up to {history.last}")
    a, b = (w.subject["id"] for w in writers)

    got, want = stored(db_session, a), stored(db_session, b)
    assert got["days"] == want["days"], "the day rows differ"
    assert got["days"] == [
        (date.fromisoformat(writers[0].day(o)), *(v[f] for f in DAY_FIELDS))
        for o, v in history.final.items()
    ]
    assert got["estimates"] == want["estimates"], "the estimates differ"
    # the recommendation for day L + 1 as answered now: a DXA result changes its inputs
    # without issuing one (the next read or day write does), so it is asked for first
    answered = [
        {k: v for k, v in w.recommendation().items() if k not in PUBLIC_IGNORED} for w in writers
    ]
    # the recommendations issued up to day L are the same (phase 1 made them so)...
    recs_a, recs_b = issued(db_session, a), issued(db_session, b)
    day_l = writers[0].day(history.last)
    day_next = writers[0].day(history.last + 1)
    assert max(recs_a) == max(recs_b) == day_next
    before_a = {d: r for d, r in recs_a.items() if d <= day_l}
    before_b = {d: r for d, r in recs_b.items() if d <= day_l}
    assert before_a == before_b, "the recommendations issued before differ"
    if day_l in before_a:
        event("advice for day L issued with advice before it"
              if before_a[day_l][-1]["previous_advice"] is not None
              else "advice for day L issued without advice before it")  # fmt: skip
    # ...so the one for day L + 1 is too, every field, stored and as answered
    assert recs_a[day_next] == recs_b[day_next], "the recommendations for day L + 1 differ"
    assert answered[0] == answered[1]
    assert answered[0]["date"] == day_next
