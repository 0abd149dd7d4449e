"""Webhook endpoints and the deliveries' outbox (decision 0041)."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import datetime
from typing import Any

from sqlalchemy import func, insert, or_, select, update
from sqlalchemy.orm import Session

from app.db.models import Principal, WebhookDelivery, WebhookEndpoint


def subscribed_endpoints(
    session: Session, owner_id: uuid.UUID
) -> Sequence[tuple[uuid.UUID, list[str]]]:
    """The endpoints that hear a subject owned by ``owner_id`` (every admin's and the owner's),
    with their event types."""
    query = (
        select(WebhookEndpoint.id, WebhookEndpoint.event_types)
        .join(Principal, Principal.id == WebhookEndpoint.owner_id)
        .where(or_(Principal.role == "admin", WebhookEndpoint.owner_id == owner_id))
    )
    return [(row.id, list(row.event_types)) for row in session.execute(query)]


def add_deliveries(session: Session, rows: Sequence[dict[str, Any]]) -> None:
    """Insert outbox rows (one statement)."""
    if rows:
        session.execute(insert(WebhookDelivery), list(rows))


def _owned(query: Any, owner_id: uuid.UUID | None) -> Any:
    return query if owner_id is None else query.where(WebhookEndpoint.owner_id == owner_id)


def list_endpoints(
    session: Session, owner_id: uuid.UUID | None, limit: int, offset: int
) -> tuple[Sequence[WebhookEndpoint], int]:
    """One page of endpoints, oldest first (``owner_id`` None: everyone's), and the total."""
    total = session.scalar(_owned(select(func.count()).select_from(WebhookEndpoint), owner_id))
    query = _owned(select(WebhookEndpoint), owner_id)
    query = query.order_by(WebhookEndpoint.created_at, WebhookEndpoint.id)
    return session.scalars(query.limit(limit).offset(offset)).all(), int(total or 0)


def get_endpoint(session: Session, endpoint_id: uuid.UUID) -> WebhookEndpoint | None:
    return session.get(WebhookEndpoint, endpoint_id)


def list_deliveries(
    session: Session, owner_id: uuid.UUID | None, state: str | None, limit: int, offset: int
) -> tuple[Sequence[WebhookDelivery], int]:
    """One page of deliveries, newest first, of ``owner_id``'s endpoints (None: every one),
    in ``state`` (None: any), and the total."""
    base = select(WebhookDelivery).join(WebhookEndpoint)
    count = select(func.count()).select_from(WebhookDelivery).join(WebhookEndpoint)
    if state is not None:
        base = base.where(WebhookDelivery.state == state)
        count = count.where(WebhookDelivery.state == state)
    total = session.scalar(_owned(count, owner_id))
    query = _owned(base, owner_id).order_by(WebhookDelivery.created_at.desc(), WebhookDelivery.id)
    return session.scalars(query.limit(limit).offset(offset)).all(), int(total or 0)


def get_delivery(
    session: Session, delivery_id: uuid.UUID
) -> tuple[WebhookDelivery, uuid.UUID] | None:
    """A delivery and its endpoint's owner."""
    query = (
        select(WebhookDelivery, WebhookEndpoint.owner_id)
        .join(WebhookEndpoint)
        .where(WebhookDelivery.id == delivery_id)
    )
    row = session.execute(query).first()
    return None if row is None else (row[0], row[1])


def claim_due(
    session: Session, now: datetime, lease_until: datetime, claim: uuid.UUID, limit: int
) -> Sequence[tuple[WebhookDelivery, str, str]]:
    """Claim up to ``limit`` pending deliveries due at ``now``: each gets ``claim`` and is not
    due again before ``lease_until``; its tries are counted. With the endpoint's URL and
    encrypted secret. PostgreSQL skips the rows another transaction is claiming (``FOR UPDATE
    SKIP LOCKED``); SQLite has one writer at a time (the caller's write transaction)."""
    due = (
        select(WebhookDelivery.id)
        .where(WebhookDelivery.state == "pending", WebhookDelivery.next_attempt_at <= now)
        .order_by(WebhookDelivery.next_attempt_at)
        .limit(limit)
        .with_for_update(skip_locked=True)
    )
    ids = list(session.scalars(due))
    if not ids:
        return []
    session.execute(
        update(WebhookDelivery)
        .where(WebhookDelivery.id.in_(ids))
        .values(
            claim=claim,
            next_attempt_at=lease_until,
            attempts=WebhookDelivery.attempts + 1,
        ),
        execution_options={"synchronize_session": False},
    )
    query = (
        select(WebhookDelivery, WebhookEndpoint.url, WebhookEndpoint.secret_encrypted)
        .join(WebhookEndpoint)
        .where(WebhookDelivery.id.in_(ids))
        .order_by(WebhookDelivery.next_attempt_at)
        .execution_options(populate_existing=True)
    )
    return [(row[0], row[1], row[2]) for row in session.execute(query)]


def finish_attempt(
    session: Session, delivery_id: uuid.UUID, claim: uuid.UUID, values: dict[str, Any]
) -> bool:
    """Record a try's outcome on a delivery this worker still holds (the same ``claim``);
    False when another worker has claimed it since (the lease ran out)."""
    result = session.execute(
        update(WebhookDelivery)
        .where(WebhookDelivery.id == delivery_id, WebhookDelivery.claim == claim)
        .values(**values),
        execution_options={"synchronize_session": False},
    )
    return bool(getattr(result, "rowcount", 0))
