"""Typed query functions. They may flush, never commit: the use case commits once."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import date
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from app.db.models import (
    ApiToken,
    AuditEntry,
    DayLog,
    Estimate,
    IdempotencyKey,
    Measurement,
    Plan,
    Principal,
    Recommendation,
    Subject,
)


def lock_subject(session: Session, subject_id: uuid.UUID) -> None:
    """Take the per-subject write lock for the rest of the transaction.

    PostgreSQL: ``SELECT ... FOR UPDATE`` on the subject row. SQLite has no row locks (the
    clause compiles to nothing); there the write transaction's ``BEGIN IMMEDIATE`` already
    serialises writers.
    """
    session.execute(select(Subject.id).where(Subject.id == subject_id).with_for_update())


# principals and tokens


def get_principal(session: Session, principal_id: uuid.UUID) -> Principal | None:
    return session.get(Principal, principal_id)


def find_principal(session: Session, role: str, name: str) -> Principal | None:
    query = (
        select(Principal)
        .where(Principal.role == role, Principal.name == name)
        .order_by(Principal.created_at)
        .limit(1)
    )
    return session.scalars(query).first()


def token_by_hash(session: Session, token_hash: str) -> tuple[ApiToken, Principal] | None:
    query = (
        select(ApiToken, Principal)
        .join(Principal, ApiToken.principal_id == Principal.id)
        .where(ApiToken.token_hash == token_hash)
    )
    row = session.execute(query).first()
    return None if row is None else (row[0], row[1])


def claim_token_row(session: Session, token_id: uuid.UUID) -> bool:
    """Lock the token's row unless another transaction holds it (PostgreSQL ``FOR UPDATE
    SKIP LOCKED``; on SQLite, where writers are serialised, always True)."""
    query = select(ApiToken.id).where(ApiToken.id == token_id).with_for_update(skip_locked=True)
    return session.scalar(query) is not None


def get_token(session: Session, token_id: uuid.UUID) -> tuple[ApiToken, Principal] | None:
    query = (
        select(ApiToken, Principal)
        .join(Principal, ApiToken.principal_id == Principal.id)
        .where(ApiToken.id == token_id)
    )
    row = session.execute(query).first()
    return None if row is None else (row[0], row[1])


# subjects and plans


def get_subject(session: Session, subject_id: uuid.UUID) -> Subject | None:
    """The subject unless soft-deleted."""
    query = select(Subject).where(Subject.id == subject_id, Subject.deleted_at.is_(None))
    return session.scalars(query).first()


def subject_by_external_id(
    session: Session, owner_id: uuid.UUID, external_id: str
) -> Subject | None:
    query = select(Subject).where(
        Subject.owner_id == owner_id,
        Subject.external_id == external_id,
        Subject.deleted_at.is_(None),
    )
    return session.scalars(query).first()


def list_subjects(
    session: Session, owner_id: uuid.UUID, limit: int, offset: int
) -> tuple[Sequence[Subject], int]:
    """One page of an owner's live subjects, oldest first, and the total count."""
    where = (Subject.owner_id == owner_id, Subject.deleted_at.is_(None))
    total = session.scalar(select(func.count()).select_from(Subject).where(*where)) or 0
    query = (
        select(Subject).where(*where).order_by(Subject.created_at, Subject.id).limit(limit)
    ).offset(offset)
    return session.scalars(query).all(), total


def current_plan(session: Session, subject_id: uuid.UUID) -> Plan | None:
    """The highest plan version of a subject."""
    query = select(Plan).where(Plan.subject_id == subject_id).order_by(Plan.version.desc()).limit(1)
    return session.scalars(query).first()


def current_plans(session: Session, subject_ids: Sequence[uuid.UUID]) -> dict[uuid.UUID, Plan]:
    """The current plan of each of several subjects."""
    latest = (
        select(Plan.subject_id, func.max(Plan.version).label("version"))
        .where(Plan.subject_id.in_(subject_ids))
        .group_by(Plan.subject_id)
        .subquery()
    )
    query = select(Plan).join(
        latest, (Plan.subject_id == latest.c.subject_id) & (Plan.version == latest.c.version)
    )
    return {plan.subject_id: plan for plan in session.scalars(query)}


def list_plans(session: Session, subject_id: uuid.UUID) -> Sequence[Plan]:
    query = select(Plan).where(Plan.subject_id == subject_id).order_by(Plan.version)
    return session.scalars(query).all()


# day logs and measurements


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


def get_measurement_on(
    session: Session, subject_id: uuid.UUID, day: date, method: str
) -> Measurement | None:
    query = select(Measurement).where(
        Measurement.subject_id == subject_id, Measurement.date == day, Measurement.method == method
    )
    return session.scalars(query).first()


# derived data: estimates and recommendations


def list_estimates(
    session: Session,
    subject_id: uuid.UUID,
    from_date: date | None = None,
    to_date: date | None = None,
) -> Sequence[Estimate]:
    query = select(Estimate).where(Estimate.subject_id == subject_id)
    if from_date is not None:
        query = query.where(Estimate.date >= from_date)
    if to_date is not None:
        query = query.where(Estimate.date <= to_date)
    return session.scalars(query.order_by(Estimate.date)).all()


def delete_estimates_from(session: Session, subject_id: uuid.UUID, from_date: date) -> None:
    """Drop the derived estimates from ``from_date`` on (before a replay rewrites them)."""
    session.execute(
        delete(Estimate).where(Estimate.subject_id == subject_id, Estimate.date >= from_date)
    )


def latest_recommendation(
    session: Session, subject_id: uuid.UUID, day: date | None = None
) -> Recommendation | None:
    """The newest version issued for ``day`` (or for the latest date when ``day`` is None)."""
    query = select(Recommendation).where(Recommendation.subject_id == subject_id)
    if day is not None:
        query = query.where(Recommendation.date == day)
    query = query.order_by(Recommendation.date.desc(), Recommendation.version.desc()).limit(1)
    return session.scalars(query).first()


def list_recommendations(session: Session, subject_id: uuid.UUID) -> Sequence[Recommendation]:
    query = select(Recommendation).where(Recommendation.subject_id == subject_id)
    return session.scalars(query.order_by(Recommendation.date, Recommendation.version)).all()


# idempotency and audit


def get_idempotency_key(
    session: Session, principal_id: uuid.UUID, subject_id: uuid.UUID | None, key: str
) -> IdempotencyKey | None:
    subject_match = (
        IdempotencyKey.subject_id.is_(None)
        if subject_id is None
        else IdempotencyKey.subject_id == subject_id
    )
    query = select(IdempotencyKey).where(
        IdempotencyKey.principal_id == principal_id, subject_match, IdempotencyKey.key == key
    )
    return session.scalars(query).first()


def add_audit(
    session: Session,
    principal_id: uuid.UUID | None,
    action: str,
    subject_id: uuid.UUID | None = None,
    detail: dict[str, Any] | None = None,
) -> None:
    """Record a write; ``detail`` must hold ids and dates only, never health values."""
    session.add(
        AuditEntry(
            principal_id=principal_id, action=action, subject_id=subject_id, detail=detail or {}
        )
    )


# column reads for the observer's replay: plain rows, no ORM entities (a year of history loads
# in a few milliseconds instead of tens)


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


def issued_input_rows(
    session: Session, subject_id: uuid.UUID, from_date: date | None = None
) -> Sequence[Any]:
    """(date, energy_intake_kcal, activity_delta) of every issued version, oldest first."""
    query = select(
        Recommendation.date, Recommendation.energy_intake_kcal, Recommendation.activity_delta
    ).where(Recommendation.subject_id == subject_id)
    if from_date is not None:
        query = query.where(Recommendation.date >= from_date)
    return session.execute(query.order_by(Recommendation.date, Recommendation.version)).all()


def estimate_rows(
    session: Session,
    subject_id: uuid.UUID,
    from_date: date | None = None,
    to_date: date | None = None,
) -> Sequence[Any]:
    """The stored estimates as rows of their columns, in date order."""
    query = select(
        Estimate.date,
        Estimate.fat_mass_kg,
        Estimate.lean_mass_kg,
        Estimate.ecf_kg,
        Estimate.measured_weight_kg,
        Estimate.q,
        Estimate.days_since_dxa,
        Estimate.inputs_assumed,
        Estimate.weight_residual_kg,
    ).where(Estimate.subject_id == subject_id)
    if from_date is not None:
        query = query.where(Estimate.date >= from_date)
    if to_date is not None:
        query = query.where(Estimate.date <= to_date)
    return session.execute(query.order_by(Estimate.date)).all()


def estimate_memory_rows(
    session: Session, subject_id: uuid.UUID, days: Sequence[date]
) -> Sequence[Any]:
    """The stored estimates on the given dates, with the controller memory, as column rows."""
    query = select(
        Estimate.date,
        Estimate.fat_mass_kg,
        Estimate.lean_mass_kg,
        Estimate.ecf_kg,
        Estimate.measured_weight_kg,
        Estimate.q,
        Estimate.days_since_dxa,
        Estimate.inputs_assumed,
        Estimate.weight_residual_kg,
        Estimate.controller_memory,
    ).where(Estimate.subject_id == subject_id, Estimate.date.in_(days))
    return session.execute(query.order_by(Estimate.date)).all()


def last_weighed_date(session: Session, subject_id: uuid.UUID, day: date) -> date | None:
    """The latest date on or before ``day`` with a logged weight."""
    query = select(func.max(DayLog.date)).where(
        DayLog.subject_id == subject_id, DayLog.date <= day, DayLog.weight_kg.is_not(None)
    )
    return session.scalar(query)


def last_logged_date(session: Session, subject_id: uuid.UUID) -> date | None:
    """The latest date with a day log or a measurement."""
    day = session.scalar(select(func.max(DayLog.date)).where(DayLog.subject_id == subject_id))
    dxa = session.scalar(
        select(func.max(Measurement.date)).where(Measurement.subject_id == subject_id)
    )
    found = [d for d in (day, dxa) if d is not None]
    return max(found) if found else None
