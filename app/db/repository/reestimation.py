"""What re-estimating every subject reads: which subjects' stored estimates are stale, and the
stored figures a re-estimation is compared with (``app.services.reestimation``)."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import date, datetime

from sqlalchemy import ColumnElement, exists, func, or_, select
from sqlalchemy.orm import Session

from app.db.models import DayLog, Estimate, Measurement, Subject


def _not_of(version: str) -> ColumnElement[bool]:
    """An estimate row that the model ``version`` did not make (NULL: not known)."""
    return or_(Estimate.model_version.is_(None), Estimate.model_version != version)


def subjects_to_reestimate(
    session: Session, version: str, *, since: datetime | None = None, stale_only: bool = True
) -> list[uuid.UUID]:
    """The live subjects with stored estimates, by id: with ``stale_only`` those with a row the
    model ``version`` did not make; with ``since``, those with a day log written or a
    measurement added at or after it."""
    query = select(Subject.id).where(
        Subject.deleted_at.is_(None),
        exists().where(Estimate.subject_id == Subject.id),
    )
    if stale_only:
        query = query.where(exists().where(Estimate.subject_id == Subject.id, _not_of(version)))
    if since is not None:
        query = query.where(
            or_(
                exists().where(DayLog.subject_id == Subject.id, DayLog.updated_at >= since),
                exists().where(
                    Measurement.subject_id == Subject.id, Measurement.created_at >= since
                ),
            )
        )
    return list(session.scalars(query.order_by(Subject.id)))


@dataclass(frozen=True, slots=True)
class StoredEstimates:
    """A subject's stored estimates in brief: how many, how many the model ``version`` did not
    make, the versions that made them (None: not known) and the latest morning's fat."""

    rows: int
    stale: int
    versions: list[str | None]
    latest_date: date | None
    latest_fat_kg: float | None


def stored_estimates(session: Session, subject_id: uuid.UUID, version: str) -> StoredEstimates:
    """:class:`StoredEstimates` of ``subject_id`` under the model ``version`` (two queries)."""
    counts = session.execute(
        select(Estimate.model_version, func.count())
        .where(Estimate.subject_id == subject_id)
        .group_by(Estimate.model_version)
    ).all()
    latest = session.execute(
        select(Estimate.date, Estimate.fat_mass_kg)
        .where(Estimate.subject_id == subject_id)
        .order_by(Estimate.date.desc())
        .limit(1)
    ).first()
    versions: list[str | None] = sorted((v for v, _ in counts), key=lambda v: (v is None, v or ""))
    return StoredEstimates(
        rows=sum(n for _, n in counts),
        stale=sum(n for v, n in counts if v != version),
        versions=versions,
        latest_date=None if latest is None else latest.date,
        latest_fat_kg=None if latest is None else latest.fat_mass_kg,
    )


def live_subjects_among(session: Session, ids: Sequence[uuid.UUID]) -> list[uuid.UUID]:
    """Those of ``ids`` that name a live subject, by id."""
    if not ids:
        return []
    query = select(Subject.id).where(Subject.id.in_(list(ids)), Subject.deleted_at.is_(None))
    return list(session.scalars(query.order_by(Subject.id)))
