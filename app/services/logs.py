"""Daily logs and DXA measurements: validate against stored history, store, re-estimate.

Each write holds the subject's lock, re-runs the observer from the earliest changed date
(``estimation.replay``) and commits once, so a response never reports unsaved data.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import date, timedelta
from types import SimpleNamespace
from typing import Any, Literal

from sqlalchemy.orm import Session

from app import limits
from app.core.advisor import SafetyRails
from app.core.allocation import Allocator
from app.db import repository
from app.db.base import utcnow
from app.db.models import DayLog, Measurement, Plan, Principal, Subject
from app.db.session import write_transaction
from app.errors import Conflict, NotFound, ValidationProblem
from app.schemas.common import Page
from app.schemas.day import (
    DAY_FIELDS,
    DayBatch,
    DayBatchResponse,
    DayFields,
    DayPut,
    DayRead,
    DayWriteResponse,
)
from app.schemas.estimate import EstimateRead, RecommendationRead
from app.schemas.fhir import ObservationImport, ObservationImportResponse
from app.schemas.measurement import MeasurementCreate, MeasurementRead
from app.services import alerts, estimation, gating, idempotency, subjects, webhooks

MAX_DAILY_WEIGHT_CHANGE_KG = 5.0
Loc = list[str | int]
Values = dict[str, Any]


def check_date(subject: Subject, day: date, loc: Loc) -> None:
    """A log date lies between the baseline and tomorrow (server UTC), and at most
    ``limits.MAX_HISTORY_DAYS`` after the baseline."""
    if day < subject.baseline_date:
        raise ValidationProblem.single(
            loc, f"must not be before the baseline date {subject.baseline_date.isoformat()}"
        )
    last = limits.last_history_date(subject.baseline_date)
    if day > last:
        raise ValidationProblem.single(
            loc,
            f"must not be after {last.isoformat()}: a subject's history ends "
            f"{limits.MAX_HISTORY_DAYS} days after its baseline",
        )
    if day > limits.today_utc() + timedelta(days=limits.MAX_FUTURE_DAYS):
        raise ValidationProblem.single(
            loc, f"must not be more than {limits.MAX_FUTURE_DAYS} day in the future"
        )


def _values(row: DayLog | None) -> Values:
    return {name: None if row is None else getattr(row, name) for name in DAY_FIELDS}


def _merge(stored: Values, payload: DayFields) -> Values:
    """Sent fields overwrite (null clears); logging one kind of activity clears the other."""
    given = payload.given()
    merged = {**stored, **given}
    if given.get("activity_delta") is not None:
        merged["physical_activity_kcal"] = None
    if given.get("physical_activity_kcal") is not None:
        merged["activity_delta"] = None
    return merged


def _check_jumps(
    subject: Subject, days: Mapping[date, Values], changed: Mapping[date, Loc]
) -> None:
    """Refuse a day-to-day weight change over the limit unless the later day has a note."""

    def weight(day: date) -> float | None:
        if day in days and days[day]["weight_kg"] is not None:
            return float(days[day]["weight_kg"])
        return subject.baseline_weight_kg if day == subject.baseline_date else None

    def has_note(day: date) -> bool:
        return day in days and bool(days[day]["note"])

    errors: list[tuple[Loc, str]] = []
    for day, loc in changed.items():
        here = weight(day)
        if here is None:
            continue
        for earlier, later in ((day - timedelta(days=1), day), (day, day + timedelta(days=1))):
            a, b = weight(earlier), weight(later)
            if a is None or b is None or has_note(later):
                continue
            if abs(b - a) > MAX_DAILY_WEIGHT_CHANGE_KG:
                side = "the day before" if later == day else "the day after"
                errors.append((
                    [*loc, "weight_kg"],
                    f"differs by {abs(b - a):.1f} kg from {side} (over "
                    f"{MAX_DAILY_WEIGHT_CHANGE_KG:g} kg); add a note to the later day if real",
                ))  # fmt: skip
    if errors:
        raise ValidationProblem(errors)


def _store(
    session: Session, subject: Subject, rows: dict[date, DayLog], day: date, v: Values
) -> DayLog:
    row = rows.get(day)
    if row is None:
        row = rows[day] = DayLog(subject_id=subject.id, date=day)
        session.add(row)
    for name, value in v.items():
        setattr(row, name, value)
    row.updated_at = utcnow()
    return row


def _day_window(
    session: Session, subject: Subject, plan: Plan | None, first: date, last: date, changed: date
) -> tuple[Sequence[Any], tuple[Sequence[Any], Any | None, Sequence[Any]] | None]:
    """The stored logs of [first, last] (column rows: ``repository.attached_day_log`` makes one
    a persistent object) and, read in the same statement, the rows a replay from ``changed``
    starts from (None when it starts at the baseline)."""
    dates = estimation.start_dates(subject, plan, changed)
    if not dates:
        return repository.day_window_rows(session, subject.id, first, last), None
    return repository.day_window_rows_and_start(session, subject.id, first, last, dates)


def _date(row: DayLog) -> date:
    return row.date


def _extras(
    session: Session,
    subject: Subject,
    day: date,
    allocator: Allocator | None,
    replayed: estimation.Window,
    rails: SafetyRails | None = None,
) -> tuple[EstimateRead | None, RecommendationRead | None]:
    estimate, recommendation = estimation.day_response_extras(
        session, subject, day, allocator, replayed, rails
    )
    return (
        None if estimate is None else EstimateRead.model_validate(estimate),
        None if recommendation is None else RecommendationRead.model_validate(recommendation),
    )


def put_day(
    session: Session,
    principal: Principal,
    subject: Subject,
    day: date,
    payload: DayPut,
    allocator: Allocator | None,
    rails: SafetyRails | None = None,
) -> DayWriteResponse:
    """Upsert one day's log, re-estimate from that day, issue the next recommendation, commit.
    ``rails``: the app's safety limits (None: the process settings')."""
    with write_transaction(session, subject) as plan:
        computed = _day_write(session, subject, plan, day, payload, allocator, rails)
        row, estimate, recommendation = _store_day(session, principal, subject, computed)
        alerts.evaluate(session, subject, day)
    return DayWriteResponse(
        day=_day_read(row, None if estimate is None else estimate.get("weight_score_sd")),
        estimate=None if estimate is None else EstimateRead.model_validate(estimate),
        recommendation=None
        if recommendation is None
        else RecommendationRead.model_validate(recommendation),
    )


@dataclass(slots=True)
class _DayWrite:
    """What a day write stores, computed before anything is: the day's merged values (every
    field), the replay and the next recommendation's values (None without a plan)."""

    day: date
    values: Values
    replayed: estimation.Window
    advice: dict[str, Any] | None


def _day_write(
    session: Session,
    subject: Subject,
    plan: Plan | None,
    day: date,
    payload: DayPut,
    allocator: Allocator | None,
    rails: SafetyRails | None = None,
) -> _DayWrite:
    """Validate the day against the stored window around it, merge it, replay and advise:
    reads only."""
    check_date(subject, day, ["path", "day"])
    first, last = day - timedelta(days=1), day + timedelta(days=1)
    window, start_rows = _day_window(session, subject, plan, first, last, day)
    rows = {row.date: row for row in window}
    days = {d: _values(row) for d, row in rows.items()}
    days[day] = _merge(days.get(day, _values(None)), payload)
    _check_jumps(subject, days, {day: ["body"]})
    # the merged logs, standing in for the rows the replay would read once they are stored
    merged = [SimpleNamespace(date=d, **days[d]) for d in sorted(days)]
    known = estimation.KnownLogs(first, last, merged, start_rows)
    replayed = estimation.replay(session, subject, plan, day, known)
    advice = estimation.advise_if_planned(subject, allocator, replayed, rails)
    return _DayWrite(day, days[day], replayed, advice)


def _store_day(
    session: Session, principal: Principal, subject: Subject, w: _DayWrite
) -> tuple[Any, dict[str, Any] | None, dict[str, Any] | None]:
    """Store what :func:`_day_write` computed: the day row, the audit entry, the estimates and
    the recommendation."""
    day = w.day
    # the merged values, every field: one upsert returning the stored row (decision 0015)
    row = repository.store_day_log(session, subject.id, day, w.values)
    repository.add_audit(session, principal.id, "day.put", subject.id, {"date": day.isoformat()})
    estimate, recommendation = estimation.store_day_extras(
        session, subject, day, w.replayed, w.advice
    )
    return row, estimate, recommendation


def put_days(
    session: Session,
    principal: Principal,
    subject: Subject,
    payload: DayBatch,
    allocator: Allocator | None,
    key: str | None,
    rails: SafetyRails | None = None,
) -> DayBatchResponse | idempotency.Replay:
    """Upsert many days, all or nothing; re-estimate from the earliest, commit. A retry with
    the same ``key`` answers the stored response."""
    changed: dict[date, Loc] = {}
    for i, item in enumerate(payload.days):
        loc: Loc = ["body", "days", i]
        check_date(subject, item.date, [*loc, "date"])
        if item.date in changed:
            raise ValidationProblem.single([*loc, "date"], "appears more than once in the batch")
        changed[item.date] = loc
    with write_transaction(session, subject) as plan:
        return idempotency.once(
            session, principal.id, subject.id, key, "days", payload, 200,
            lambda: _store_days(
                session, principal, subject, plan, payload, changed, allocator, rails
            ),
        )  # fmt: skip


def _store_days(
    session: Session,
    principal: Principal,
    subject: Subject,
    plan: Plan | None,
    payload: DayBatch,
    changed: dict[date, Loc],
    allocator: Allocator | None,
    rails: SafetyRails | None = None,
) -> DayBatchResponse:
    first, last = min(changed), max(changed)
    span = (first - timedelta(days=1), last + timedelta(days=1))
    window, start_rows = _day_window(session, subject, plan, *span, first)
    rows = {row.date: repository.attached_day_log(session, subject.id, row) for row in window}
    days = {d: _values(row) for d, row in rows.items()}
    for item in payload.days:
        days[item.date] = _merge(days.get(item.date, _values(None)), item)
    _check_jumps(subject, days, changed)
    stored = [_store(session, subject, rows, d, days[d]) for d in sorted(changed)]
    session.flush()
    repository.add_audit(
        session, principal.id, "days.put", subject.id,
        {"dates": [d.isoformat() for d in sorted(changed)]},
    )  # fmt: skip
    known = estimation.KnownLogs(*span, sorted(rows.values(), key=_date), start_rows)
    replayed = estimation.replay(session, subject, plan, first, known)
    estimate, recommendation = _extras(session, subject, last, allocator, replayed, rails)
    alerts.evaluate(session, subject, first)
    return DayBatchResponse(
        days=[_day_read(row, _score(subject, replayed, row.date)) for row in stored],
        estimate=estimate,
        recommendation=recommendation,
    )


def _score(subject: Subject, window: estimation.Window, day: date) -> float | None:
    """A day's weigh-in score as the write's replay computed it (None outside it)."""
    extra = window.uncertainty_on(estimation.day_index(subject, day))
    return None if extra is None else extra.get("weight_score_sd")


def list_days(
    session: Session,
    subject: Subject,
    from_date: date | None,
    to_date: date | None,
    limit: int | None = None,
    offset: int = 0,
) -> Page[DayRead]:
    """One page of the logged days in date order (every one when ``limit`` is None)."""
    rows, total = repository.page_days(session, subject.id, from_date, to_date, limit, offset)
    scores = _weight_scores(session, subject, rows)
    items = [_day_read(row, scores.get(row.date)) for row in rows]
    return Page[DayRead](items=items, total=total, limit=_limit(limit, total), offset=offset)


def _weight_scores(session: Session, subject: Subject, rows: Sequence[Any]) -> dict[date, Any]:
    """The stored weigh-in scores of the weighed days among ``rows`` (one read)."""
    weighed = [row.date for row in rows if row.weight_kg is not None]
    if not weighed:
        return {}
    return repository.weight_scores(session, subject.id, min(weighed), max(weighed))


def _day_read(row: Any, score: float | None) -> DayRead:
    """A stored day with the flags its weigh-in's score raises."""
    day = DayRead.model_validate(row)
    day.flags = estimation.weight_flags(score)  # type: ignore[assignment]
    return day


def _limit(limit: int | None, total: int) -> int:
    return total if limit is None else limit


def add_measurement(
    session: Session,
    principal: Principal,
    subject: Subject,
    payload: MeasurementCreate,
    allocator: Allocator | None,
    key: str | None,
    headers: Callable[[MeasurementRead], Mapping[str, str]] | None = None,
) -> MeasurementRead | idempotency.Replay:
    """Store a DXA result (one per date), re-estimate from its date, commit. A retry with the
    same ``key`` answers the stored response, with the ``headers`` the first answer had."""
    check_date(subject, payload.date, ["body", "date"])
    with write_transaction(session, subject) as plan:
        return idempotency.once(
            session, principal.id, subject.id, key, "measurements", payload, 201,
            lambda: _store_measurement(session, principal, subject, plan, payload), headers,
        )  # fmt: skip


def _store_measurement(
    session: Session,
    principal: Principal,
    subject: Subject,
    plan: Plan | None,
    payload: MeasurementCreate,
) -> MeasurementRead:
    row, since = _insert_measurement(session, principal, subject, payload, ["body"])
    if since is not None:  # a held measurement changes no estimate: no replay
        estimation.store(session, estimation.replay(session, subject, plan, since))
    alerts.evaluate(session, subject, payload.date if since is None else since)
    return MeasurementRead.model_validate(row)


def _insert_measurement(
    session: Session, principal: Principal, subject: Subject, payload: MeasurementCreate, loc: Loc
) -> tuple[Measurement, date | None]:
    """Check a DXA result against the stored ones, the body weight and the physiological
    ranges (``limits.composition_errors``), gate it by the estimate of its date
    (``gating.judge``: accepted, or held) and store it with its audit entry, confirming the
    held ones it agrees with (no replay); ``loc`` is where the payload sits in the request.
    Also the date to re-estimate from (None: no estimate changes, it is held)."""
    if repository.get_measurement_on(session, subject.id, payload.date, payload.method):
        raise Conflict(f"A {payload.method} result for {payload.date.isoformat()} already exists.")
    weight = repository.latest_weight_on_or_before(session, subject.id, payload.date)
    weight = subject.baseline_weight_kg if weight is None else weight
    errors = limits.composition_errors(
        subject.sex, subject.height_cm, weight, payload.fat_mass_kg, payload.lean_mass_kg
    )
    if errors:
        raise ValidationProblem([([*loc, name], msg) for name, msg in errors])
    verdict = gating.judge(session, subject, payload.date, payload.fat_mass_kg)
    if verdict.status != "held" and payload.date == subject.baseline_date:
        subjects.measured_baseline_fat(subject, payload.fat_mass_kg, payload.lean_mass_kg)
    for held in verdict.confirms:
        _confirm(subject, held, f"confirmed by the measurement of {payload.date.isoformat()}")
    row = Measurement(
        subject_id=subject.id,
        date=payload.date,
        method=payload.method,
        fat_mass_kg=payload.fat_mass_kg,
        lean_mass_kg=payload.lean_mass_kg,
        status=verdict.status,
        status_reason=verdict.reason,
    )
    session.add(row)
    session.flush()
    repository.add_audit(
        session, principal.id, "measurement.create", subject.id,
        {"id": str(row.id), "date": payload.date.isoformat(), "status": row.status},
    )  # fmt: skip
    for held in verdict.confirms:
        repository.add_audit(
            session, principal.id, "measurement.confirm", subject.id,
            {"id": str(held.id), "date": held.date.isoformat(), "by": str(row.id)},
        )  # fmt: skip
    if verdict.status == "held":
        webhooks.enqueue(session, subject, "measurement.held", {
            "measurement_id": str(row.id), "date": payload.date.isoformat(),
            "method": payload.method,
        })  # fmt: skip
        return row, None
    return row, min([payload.date, *(m.date for m in verdict.confirms)])


def _confirm(subject: Subject, row: Measurement, reason: str) -> None:
    """A held measurement becomes confirmed (one on the baseline date replaces an estimated
    baseline fat, as an accepted one does)."""
    if row.date == subject.baseline_date:
        subjects.measured_baseline_fat(subject, row.fat_mass_kg, row.lean_mass_kg)
    was = f" (held: {row.status_reason})" if row.status_reason else ""
    row.status = "confirmed"
    row.status_reason = f"{reason}{was}"[:300]


def decide_measurement(
    session: Session,
    principal: Principal,
    subject: Subject,
    measurement_id: uuid.UUID,
    decision: Literal["confirmed", "rejected"],
) -> MeasurementRead:
    """A clinician's decision on a held measurement: confirmed (it joins the estimates, which
    are re-estimated from its date) or rejected (it stays out), audited, in one write
    transaction. Idempotent: deciding again what was decided (or confirming an accepted one)
    changes nothing; 409 to reverse a decision or reject an accepted one."""
    with write_transaction(session, subject) as plan:
        row = repository.get_measurement(session, subject.id, measurement_id)
        if row is None:
            raise NotFound("No such measurement.")
        unchanged = {"confirmed": ("confirmed", "accepted"), "rejected": ("rejected",)}
        if row.status in unchanged[decision]:
            return MeasurementRead.model_validate(row)
        if row.status != "held":
            verb = "confirmed" if decision == "confirmed" else "rejected"
            raise Conflict(f"The measurement is {row.status}; only a held one can be {verb}.")
        if decision == "confirmed":
            _confirm(subject, row, "confirmed by a clinician")
        else:
            row.status = "rejected"
            row.status_reason = f"rejected by a clinician (held: {row.status_reason})"[:300]
        session.flush()
        action = "measurement.confirm" if decision == "confirmed" else "measurement.reject"
        repository.add_audit(
            session, principal.id, action, subject.id,
            {"id": str(row.id), "date": row.date.isoformat()},
        )  # fmt: skip
        if decision == "confirmed":
            estimation.store(session, estimation.replay(session, subject, plan, row.date))
        alerts.evaluate(session, subject, row.date)
        return MeasurementRead.model_validate(row)


def list_measurements(
    session: Session, subject: Subject, limit: int | None = None, offset: int = 0
) -> Page[MeasurementRead]:
    """One page of the DXA results in date order (every one when ``limit`` is None)."""
    rows, total = repository.page_measurements(session, subject.id, None, None, limit, offset)
    items = [MeasurementRead.model_validate(m) for m in rows]
    return Page[MeasurementRead](
        items=items, total=total, limit=_limit(limit, total), offset=offset
    )


def import_observations(
    session: Session,
    principal: Principal,
    subject: Subject,
    payload: ObservationImport,
    allocator: Allocator | None,
    key: str | None,
    rails: SafetyRails | None = None,
) -> ObservationImportResponse | idempotency.Replay:
    """Days and DXA results together (a FHIR Bundle's), all or nothing, in one write
    transaction: each day merged like a PUT, each DXA result stored once (one already stored
    with the same values is kept), one replay from the earliest date. Errors name
    ``body.days.N`` and ``body.measurements.N``; a retry with the same ``key`` answers the
    stored response."""
    changed: dict[date, Loc] = {}
    for i, item in enumerate(payload.days):
        loc: Loc = ["body", "days", i]
        check_date(subject, item.date, [*loc, "date"])
        if item.date in changed:
            raise ValidationProblem.single([*loc, "date"], "appears more than once in the batch")
        changed[item.date] = loc
    for j, dxa in enumerate(payload.measurements):
        check_date(subject, dxa.date, ["body", "measurements", j, "date"])
    if not changed and not payload.measurements:
        raise ValidationProblem.single(["body"], "nothing to import")
    with write_transaction(session, subject) as plan:
        return idempotency.once(
            session, principal.id, subject.id, key, "observations", payload, 200,
            lambda: _store_import(
                session, principal, subject, plan, payload, changed, allocator, rails
            ),
        )  # fmt: skip


def _store_import(
    session: Session,
    principal: Principal,
    subject: Subject,
    plan: Plan | None,
    payload: ObservationImport,
    changed: dict[date, Loc],
    allocator: Allocator | None,
    rails: SafetyRails | None = None,
) -> ObservationImportResponse:
    stored: list[DayLog] = []
    if changed:
        span = (min(changed) - timedelta(days=1), max(changed) + timedelta(days=1))
        window = repository.day_window_rows(session, subject.id, *span)
        rows = {row.date: repository.attached_day_log(session, subject.id, row) for row in window}
        days = {d: _values(row) for d, row in rows.items()}
        for item in payload.days:
            days[item.date] = _merge(days.get(item.date, _values(None)), item)
        _check_jumps(subject, days, changed)
        stored = [_store(session, subject, rows, d, days[d]) for d in sorted(changed)]
        session.flush()  # the DXA checks below read the weights just stored
        repository.add_audit(
            session, principal.id, "days.put", subject.id,
            {"dates": [d.isoformat() for d in sorted(changed)]},
        )  # fmt: skip
    measurements: list[Measurement] = []
    confirmed: list[date] = []  # the dates measurements re-estimate from
    for j, dxa in enumerate(payload.measurements):
        kept = repository.get_measurement_on(session, subject.id, dxa.date, dxa.method)
        if kept is not None and (kept.fat_mass_kg, kept.lean_mass_kg) == (
            dxa.fat_mass_kg,
            dxa.lean_mass_kg,
        ):
            measurements.append(kept)
            continue
        loc: Loc = ["body", "measurements", j]
        row, since = _insert_measurement(session, principal, subject, dxa, loc)
        measurements.append(row)
        if since is not None:
            confirmed.append(since)
    dates = [*changed, *(m.date for m in payload.measurements), *confirmed]
    replayed = estimation.replay(session, subject, plan, min(dates))
    estimate, recommendation = _extras(session, subject, max(dates), allocator, replayed, rails)
    alerts.evaluate(session, subject, min(dates))
    return ObservationImportResponse(
        days=[_day_read(row, _score(subject, replayed, row.date)) for row in stored],
        measurements=[
            MeasurementRead.model_validate(m) for m in sorted(measurements, key=lambda m: m.date)
        ],
        estimate=estimate,
        recommendation=recommendation,
    )
