"""Day logs and measurements, and the rows a day write's replay starts from."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import date
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session, make_transient_to_detached

from app.db.base import utcnow
from app.db.models import DayLog, Estimate, Measurement
from app.db.repository._statements import (
    _COUNTED,
    _DAY_COLUMNS,
    _DAY_KIND,
    _DAY_LOGGED,
    _DAY_WINDOW_SORTED,
    _DAY_WINDOW_START_SORTED,
    _ESTIMATE_KIND,
    _LAST_KIND,
    _LAST_WEIGHED,
    _MEASUREMENT_KIND,
    _MEASUREMENT_ROWS,
    _UPSERT_DAY,
    _WINDOW_START_SORTED,
)


def get_day(session: Session, subject_id: uuid.UUID, day: date) -> DayLog | None:
    return session.get(DayLog, (subject_id, day))


def list_days(
    session: Session,
    subject_id: uuid.UUID,
    from_date: date | None = None,
    to_date: date | None = None,
) -> Sequence[DayLog]:
    """A subject's day logs in date order, optionally within [from_date, to_date]."""
    query = select(DayLog).where(DayLog.subject_id == subject_id)
    if from_date is not None:
        query = query.where(DayLog.date >= from_date)
    if to_date is not None:
        query = query.where(DayLog.date <= to_date)
    return session.scalars(query.order_by(DayLog.date)).all()


def weights_on(session: Session, subject_id: uuid.UUID, days: Sequence[date]) -> dict[date, float]:
    """The logged weights on the given dates (dates without a weight are absent)."""
    query = select(DayLog.date, DayLog.weight_kg).where(
        DayLog.subject_id == subject_id,
        DayLog.date.in_(days),
        DayLog.weight_kg.is_not(None),
    )
    return {row.date: row.weight_kg for row in session.execute(query) if row.weight_kg is not None}


def latest_weight_on_or_before(session: Session, subject_id: uuid.UUID, day: date) -> float | None:
    query = (
        select(DayLog.weight_kg)
        .where(DayLog.subject_id == subject_id, DayLog.date <= day, DayLog.weight_kg.is_not(None))
        .order_by(DayLog.date.desc())
        .limit(1)
    )
    return session.scalar(query)


def list_measurements(session: Session, subject_id: uuid.UUID) -> Sequence[Measurement]:
    query = select(Measurement).where(Measurement.subject_id == subject_id)
    return session.scalars(query.order_by(Measurement.date, Measurement.created_at)).all()


def get_measurement(
    session: Session, subject_id: uuid.UUID, measurement_id: uuid.UUID
) -> Measurement | None:
    """One of the subject's measurements by id (None if it is another subject's)."""
    found = session.get(Measurement, measurement_id)
    return found if found is not None and found.subject_id == subject_id else None


def held_measurements(session: Session, subject_id: uuid.UUID) -> Sequence[Measurement]:
    """The subject's held measurements in date order."""
    query = select(Measurement).where(
        Measurement.subject_id == subject_id, Measurement.status == "held"
    )
    return session.scalars(query.order_by(Measurement.date, Measurement.created_at)).all()


def fat_estimate_on_or_before(session: Session, subject_id: uuid.UUID, day: date) -> Any | None:
    """(date, fat_mass_kg, fat_mass_low_kg, fat_mass_high_kg) of the latest stored estimate on
    or before ``day`` (the served one, with its 90% interval), None without one."""
    query = (
        select(Estimate.date, Estimate.fat_mass_kg, Estimate.fat_mass_low_kg,
               Estimate.fat_mass_high_kg)
        .where(Estimate.subject_id == subject_id, Estimate.date <= day)
        .order_by(Estimate.date.desc())
        .limit(1)
    )  # fmt: skip
    return session.execute(query).first()


def get_measurement_on(
    session: Session, subject_id: uuid.UUID, day: date, method: str
) -> Measurement | None:
    query = select(Measurement).where(
        Measurement.subject_id == subject_id, Measurement.date == day, Measurement.method == method
    )
    return session.scalars(query).first()


def day_input_rows(
    session: Session, subject_id: uuid.UUID, from_date: date | None = None
) -> Sequence[Any]:
    """(date, weight_kg, energy_intake_kcal, activity_delta, physical_activity_kcal) per day."""
    query = select(
        DayLog.date,
        DayLog.weight_kg,
        DayLog.energy_intake_kcal,
        DayLog.activity_delta,
        DayLog.physical_activity_kcal,
    ).where(DayLog.subject_id == subject_id)
    if from_date is not None:
        query = query.where(DayLog.date >= from_date)
    return session.execute(query.order_by(DayLog.date)).all()


def last_logged_date(session: Session, subject_id: uuid.UUID) -> date | None:
    """The latest date with a day log or a measurement the estimates use (not a held or
    rejected one)."""
    day = session.scalar(select(func.max(DayLog.date)).where(DayLog.subject_id == subject_id))
    dxa = session.scalar(
        select(func.max(Measurement.date)).where(Measurement.subject_id == subject_id, _COUNTED)
    )
    found = [d for d in (day, dxa) if d is not None]
    return max(found) if found else None


def store_day_log(
    session: Session, subject_id: uuid.UUID, day: date, values: dict[str, Any]
) -> Any:
    """Store a day's log with ``values`` (every logged field, merged by the caller), replacing
    the stored one, in one statement that returns the stored row (a column row; no
    ORM object). For a use case that merged the day itself (``logs.put_day``)."""
    if set(values) != set(_DAY_LOGGED):
        raise ValueError(f"a day log is stored with every field: {sorted(_DAY_LOGGED)}")
    params = dict(values)
    params.update(subject_id=subject_id, date=day, updated_at=utcnow())
    stored = _UPSERT_DAY[session.connection().dialect.name].rows(session.connection(), params)
    return stored[0]


def window_start_rows(
    session: Session, subject_id: uuid.UUID, days: Sequence[date]
) -> tuple[list[Any], Any | None, list[Any]]:
    """In one statement: the stored estimates on ``days`` (one or two dates; as
    :func:`estimate_memory_rows`), the latest stored estimate (None without any) and every
    measurement the estimates use (as :func:`measurement_rows`)."""
    values = _start_values(subject_id, days)
    return _start_parts(_WINDOW_START_SORTED.rows(session.connection(), values))


def _start_values(subject_id: uuid.UUID, days: Sequence[date]) -> dict[str, Any]:
    """The parameters of a replay's start rows: the subject and one or two dates."""
    if not 1 <= len(days) <= 2:
        raise ValueError(f"one or two dates, not {len(days)}")
    return {"sid": subject_id, "day0": days[0], "day1": days[-1]}


def _start_parts(rows: Sequence[Any]) -> tuple[list[Any], Any | None, list[Any]]:
    """A replay's start rows told apart by kind: on the dates, the latest, the measurements."""
    on = [r for r in rows if r.kind == _ESTIMATE_KIND]
    last = next((r for r in rows if r.kind == _LAST_KIND), None)
    measurements = [r for r in rows if r.kind == _MEASUREMENT_KIND]
    return on, last, measurements


def day_window_rows(session: Session, subject_id: uuid.UUID, first: date, last: date) -> list[Any]:
    """The day logs of [first, last] in date order, as :func:`list_days` but through a prepared
    statement (a day write's read), as column rows: nothing is attached to the session
    (:func:`attached_day_log` makes one a persistent object)."""
    values = {"sid": subject_id, "first": first, "last": last}
    return list(_DAY_WINDOW_SORTED.rows(session.connection(), values))


def day_window_rows_and_start(
    session: Session, subject_id: uuid.UUID, first: date, last: date, days: Sequence[date]
) -> tuple[list[Any], tuple[list[Any], Any | None, list[Any]]]:
    """In one statement: :func:`day_window_rows` of [first, last] and
    :func:`window_start_rows` for ``days``."""
    values = {**_start_values(subject_id, days), "first": first, "last": last}
    rows = _DAY_WINDOW_START_SORTED.rows(session.connection(), values)
    return [r for r in rows if r.kind == _DAY_KIND], _start_parts(rows)


def attached_day_log(session: Session, subject_id: uuid.UUID, row: Any) -> DayLog:
    """The day log of a column row as a persistent object of ``session`` (no second query):
    the session's own copy if it has one, else a new one attached as if loaded."""
    key = Session.identity_key(DayLog, (subject_id, row.date))
    found = session.identity_map.get(key)
    if isinstance(found, DayLog):
        return found
    log = DayLog(subject_id=subject_id, date=row.date)
    for column in _DAY_COLUMNS:
        setattr(log, column.key, getattr(row, column.key))
    make_transient_to_detached(log)
    session.add(log)
    return log


def measurement_rows(session: Session, subject_id: uuid.UUID) -> Sequence[Any]:
    """(date, fat_mass_kg, lean_mass_kg) of every measurement the estimates use (accepted or
    confirmed, not held or rejected), as column rows in date order."""
    return session.connection().execute(_MEASUREMENT_ROWS, {"sid": subject_id}).all()


def last_weighed_date(session: Session, subject_id: uuid.UUID, day: date) -> date | None:
    """The latest date on or before ``day`` with a logged weight."""
    found: date | None = session.scalar(_LAST_WEIGHED, {"sid": subject_id, "day": day})
    return found
