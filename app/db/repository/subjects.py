"""Subjects and their plans; the subject's write lock."""

from __future__ import annotations

import uuid
from collections.abc import Sequence

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.models import Plan, Subject
from app.db.repository._statements import (
    _CURRENT_PLAN,
    _LIVE_SUBJECT,
    _LOCK_WITH_PLAN,
    _WITH_PLAN,
)


def lock_subject_with_plan(session: Session, subject: Subject) -> Plan | None:
    """Take the subject's write lock (PostgreSQL's row lock) and re-read its row into
    ``subject`` with its current plan, in one statement. Returns the plan (None without
    one); raises LookupError if the row is gone."""
    # PostgreSQL: the row lock in the same statement; SQLite has no row locks, and there the
    # write transaction serialises writers
    postgres = session.get_bind().dialect.name == "postgresql"
    statement = _LOCK_WITH_PLAN if postgres else _WITH_PLAN
    row = session.execute(
        statement, {"sid": subject.id}, execution_options={"populate_existing": True}
    ).first()
    if row is None:
        raise LookupError("no such subject")
    plan: Plan | None = row[1]
    return plan


def get_subject(session: Session, subject_id: uuid.UUID) -> Subject | None:
    """The subject unless soft-deleted (read by every subject route: ``_LIVE_SUBJECT``)."""
    return session.scalars(_LIVE_SUBJECT, {"sid": subject_id}).first()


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


def current_plan(session: Session, subject_id: uuid.UUID) -> Plan | None:
    """The highest plan version of a subject."""
    return session.scalars(_CURRENT_PLAN, {"sid": subject_id}).first()
