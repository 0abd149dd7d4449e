"""Derived data: estimates and issued recommendations."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import date
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from app.db.models import Estimate, Recommendation
from app.db.repository._statements import (
    _ESTIMATES_ON_SORTED,
    _ISSUE,
    _ISSUE_STORING,
    _STATE_COLUMNS,
    _UPSERT_ESTIMATES,
    MAX_ESTIMATES_WITH_ISSUE,
)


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


def latest_recommendation_before(
    session: Session, subject_id: uuid.UUID, day: date
) -> Recommendation | None:
    """The newest version issued for the latest date before ``day``."""
    query = select(Recommendation).where(
        Recommendation.subject_id == subject_id, Recommendation.date < day
    )
    query = query.order_by(Recommendation.date.desc(), Recommendation.version.desc()).limit(1)
    return session.scalars(query).first()


def list_recommendations(session: Session, subject_id: uuid.UUID) -> Sequence[Recommendation]:
    query = select(Recommendation).where(Recommendation.subject_id == subject_id)
    return session.scalars(query.order_by(Recommendation.date, Recommendation.version)).all()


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
    """The stored estimates as rows of their columns (``_STATE_COLUMNS``), in date order."""
    query = select(*_STATE_COLUMNS).where(Estimate.subject_id == subject_id)
    if from_date is not None:
        query = query.where(Estimate.date >= from_date)
    if to_date is not None:
        query = query.where(Estimate.date <= to_date)
    return session.execute(query.order_by(Estimate.date)).all()


def estimate_memory_rows(
    session: Session, subject_id: uuid.UUID, days: Sequence[date]
) -> Sequence[Any]:
    """The stored estimates on the given dates, with the controller memory, as column rows in
    date order."""
    return (
        session.connection()
        .execute(_ESTIMATES_ON_SORTED, {"sid": subject_id, "days": list(days)})
        .all()
    )


def weight_scores(
    session: Session, subject_id: uuid.UUID, first: date, last: date
) -> dict[date, float | None]:
    """The stored weigh-in score (sd) of each estimate in [first, last], by date."""
    query = select(Estimate.date, Estimate.weight_score_sd).where(
        Estimate.subject_id == subject_id, Estimate.date >= first, Estimate.date <= last
    )
    return {row.date: row.weight_score_sd for row in session.execute(query)}


def _versioned(rows: Sequence[dict[str, Any]]) -> Sequence[dict[str, Any]]:
    """``rows`` with ``model_version`` NULL (not known) where a row does not say it."""
    if all("model_version" in row for row in rows):
        return rows
    return [row if "model_version" in row else {**row, "model_version": None} for row in rows]


def upsert_estimates(session: Session, rows: Sequence[dict[str, Any]]) -> None:
    """Insert estimate rows, replacing stored ones of the same subject and date (``INSERT ...
    ON CONFLICT DO UPDATE`` on both engines, the rows sent as one batch). A row without
    ``model_version`` is stored with it NULL."""
    if rows:
        connection = session.connection()
        _UPSERT_ESTIMATES[connection.dialect.name].execute_many(connection, _versioned(rows))


def issue_recommendation(
    session: Session, values: dict[str, Any], estimates: Sequence[dict[str, Any]] = ()
) -> int | None:
    """Store a recommendation as the next version for its subject and date, unless the newest
    version has the same ``inputs_fingerprint``. Returns the new version, or None when the
    newest record already stands for these inputs. One statement (``INSERT ... SELECT ...
    RETURNING``); records are never updated.

    ``estimates``, rows for :func:`upsert_estimates`, are stored either way: on PostgreSQL in
    the same statement (up to ``MAX_ESTIMATES_WITH_ISSUE`` rows), otherwise just before.
    ``values`` without ``reasons`` stores the record without them."""
    connection = session.connection()
    params = {
        "reasons": None,  # a record without reasons (as before migration 0017)
        **values, "sid": values["subject_id"], "day": values["date"], "version": None,
    }  # fmt: skip
    dialect = connection.dialect.name
    if estimates and dialect == "postgresql" and len(estimates) <= MAX_ESTIMATES_WITH_ISSUE:
        for i, row in enumerate(_versioned(estimates)):
            params.update({f"e{i}_{name}": value for name, value in row.items()})
        stored: int | None = _ISSUE_STORING[len(estimates)].scalar(connection, params)
        return stored
    upsert_estimates(session, estimates)
    version: int | None = _ISSUE[dialect].scalar(connection, params)
    return version


def estimate_dates(session: Session, subject_id: uuid.UUID) -> tuple[date | None, date | None]:
    """The first and the latest morning with a stored estimate (None, None without one)."""
    query = select(func.min(Estimate.date), func.max(Estimate.date)).where(
        Estimate.subject_id == subject_id
    )
    first, latest = session.execute(query).one()
    return first, latest


def estimates_on(
    session: Session, subject_id: uuid.UUID, days: Sequence[date]
) -> dict[date, Estimate]:
    """The stored estimates of the given mornings, by date (a morning without one is absent)."""
    query = select(Estimate).where(Estimate.subject_id == subject_id, Estimate.date.in_(days))
    return {row.date: row for row in session.scalars(query)}
