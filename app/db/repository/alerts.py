"""Alerts and a subject's alert-rule overrides; the reads an evaluation of the rules needs."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import date
from typing import Any

from sqlalchemy import BindParameter, ColumnElement, bindparam, case, func, select
from sqlalchemy.orm import Session

from app.db.models import (
    Alert,
    AlertRuleOverride,
    DayLog,
    Estimate,
    Measurement,
    Recommendation,
    Subject,
)

_SID: BindParameter[uuid.UUID] = bindparam("sid")
_FIRST: BindParameter[date] = bindparam("first")
_LAST: BindParameter[date] = bindparam("last")
# built once with bound parameters, as the other statements of the write path
_LOGS = (
    select(DayLog.date, DayLog.weight_kg.is_not(None), DayLog.energy_intake_kcal.is_not(None))
    .where(DayLog.subject_id == _SID, DayLog.date >= _FIRST, DayLog.date <= _LAST)
    .order_by(DayLog.date)
)
_ESTIMATES = (
    select(Estimate.date, Estimate.weight_score_sd, Estimate.ecf_kg, Estimate.adherence)
    .where(Estimate.subject_id == _SID, Estimate.date >= _FIRST, Estimate.date <= _LAST)
    .order_by(Estimate.date)
)
_RECOMMENDATIONS = (
    select(
        Recommendation.date, Recommendation.version, Recommendation.status,
        Recommendation.output_kg, Recommendation.reference_kg, Recommendation.active_bounds,
    )
    .where(
        Recommendation.subject_id == _SID, Recommendation.date >= _FIRST,
        Recommendation.date <= _LAST,
    )
    .order_by(Recommendation.date, Recommendation.version)
)  # fmt: skip
_LOGGED_BEFORE = select(
    func.max(case((DayLog.weight_kg.is_not(None), DayLog.date))),
    func.max(case((DayLog.energy_intake_kcal.is_not(None), DayLog.date))),
).where(DayLog.subject_id == _SID, DayLog.date < _FIRST)
_HELD = (
    select(Measurement.id, Measurement.date, Measurement.fat_mass_kg, Measurement.status_reason)
    .where(Measurement.subject_id == _SID, Measurement.status == "held")
    .order_by(Measurement.date)
)
_TO_RECONCILE = (
    select(Alert)
    .where(
        Alert.subject_id == _SID,
        (Alert.state != "resolved")
        | (Alert.last_seen_on >= _FIRST)
        | (Alert.rule == "held_measurement"),
    )
    .order_by(Alert.rule, Alert.started_on)
)
_OVERRIDES = select(AlertRuleOverride.rules).where(AlertRuleOverride.subject_id == _SID)


def day_facts_rows(
    session: Session, subject_id: uuid.UUID, first: date, last: date
) -> tuple[Sequence[Any], Sequence[Any], Sequence[Any]]:
    """The rows of [first, last] the rules judge: the day logs (date, weighed, intake
    logged), the estimates (date, weight_score_sd, ecf_kg, adherence) and the
    recommendations (date, version, status, output_kg, reference_kg, active_bounds), oldest
    first."""
    values = {"sid": subject_id, "first": first, "last": last}
    return (
        session.execute(_LOGS, values).all(),
        session.execute(_ESTIMATES, values).all(),
        session.execute(_RECOMMENDATIONS, values).all(),
    )


def logged_before(
    session: Session, subject_id: uuid.UUID, first: date
) -> tuple[date | None, date | None]:
    """The latest weighed date and the latest date with an intake log before ``first``."""
    row = session.execute(_LOGGED_BEFORE, {"sid": subject_id, "first": first}).one()
    return row[0], row[1]


def held_rows(session: Session, subject_id: uuid.UUID) -> Sequence[Any]:
    """(id, date, fat_mass_kg, status_reason) of the held measurements in date order."""
    return session.execute(_HELD, {"sid": subject_id}).all()


def alerts_to_reconcile(session: Session, subject_id: uuid.UUID, first: date) -> Sequence[Alert]:
    """The subject's alerts an evaluation from ``first`` or later may match or resolve: those
    not resolved, those seen on or after ``first``, and those of held measurements (one per
    measurement, however old)."""
    return session.scalars(_TO_RECONCILE, {"sid": subject_id, "first": first}).all()


def override_rules(session: Session, subject_id: uuid.UUID) -> dict[str, Any] | None:
    """A subject's stored overrides (None: none)."""
    found: dict[str, Any] | None = session.scalar(_OVERRIDES, {"sid": subject_id})
    return found


def get_alert(session: Session, alert_id: uuid.UUID) -> tuple[Alert, Subject] | None:
    """An alert and its (live) subject."""
    query = (
        select(Alert, Subject)
        .join(Subject, Subject.id == Alert.subject_id)
        .where(Alert.id == alert_id, Subject.deleted_at.is_(None))
    )
    row = session.execute(query).first()
    return None if row is None else (row[0], row[1])


def page_alerts(
    session: Session,
    owner_id: uuid.UUID | None,
    states: Sequence[str],
    rules: Sequence[str],
    subject_id: uuid.UUID | None,
    limit: int,
    offset: int,
) -> tuple[Sequence[Alert], int]:
    """One page of alerts of live subjects (those of ``owner_id``; None: every one), newest
    raised first, and the total count."""
    where: list[ColumnElement[bool]] = [Subject.deleted_at.is_(None)]
    if owner_id is not None:
        where.append(Subject.owner_id == owner_id)
    if states:
        where.append(Alert.state.in_(states))
    if rules:
        where.append(Alert.rule.in_(rules))
    if subject_id is not None:
        where.append(Alert.subject_id == subject_id)
    base = select(Alert).join(Subject, Subject.id == Alert.subject_id).where(*where)
    total = session.scalar(select(func.count()).select_from(base.subquery())) or 0
    query = base.order_by(Alert.raised_at.desc(), Alert.id).limit(limit).offset(offset)
    return session.scalars(query).all(), total


def live_subject_ids(session: Session, after: uuid.UUID | None, limit: int) -> Sequence[uuid.UUID]:
    """Live subjects' ids in id order after ``after`` (a sweep's pages)."""
    query = select(Subject.id).where(Subject.deleted_at.is_(None))
    if after is not None:
        query = query.where(Subject.id > after)
    return session.scalars(query.order_by(Subject.id).limit(limit)).all()
