"""The audit trail and stored idempotent responses."""

from __future__ import annotations

import uuid
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.base import utcnow
from app.db.models import IdempotencyKey
from app.db.repository._statements import _INSERT_AUDIT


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
    """Record a write; ``detail`` must hold ids and dates only, never health values. One
    ``INSERT`` now, in the write transaction (after flushing what the session holds, which the
    entry may refer to), not an ORM object for the commit's flush."""
    session.flush()
    values = {
        "id": uuid.uuid4(),
        "principal_id": principal_id,
        "action": action,
        "subject_id": subject_id,
        "at": utcnow(),
        "detail": detail or {},
    }
    _INSERT_AUDIT.execute(session.connection(), values)
