"""Webhooks (issue 31 item 3, decision 0041): endpoints registered by a principal, and
the transactional outbox that the events of the service write to.

An admin's endpoint hears every subject's events, a clinician's those of the subjects it owns
(an organisation will take the principal's place). ``enqueue`` is what an event's producer
calls, inside its own write transaction: it inserts one delivery row per endpoint that hears
the event, and never makes an HTTP call (the delivery worker, app.services.delivery, sends).
The signing secret is Standard Webhooks' (``whsec_`` + base64 of 32 random bytes), shown once
and stored encrypted with ``APP_WEBHOOK_KEY`` (Fernet), since signing needs it back.
"""

from __future__ import annotations

import base64
import secrets
import uuid
from typing import Any

from cryptography.fernet import Fernet, InvalidToken, MultiFernet
from pydantic import SecretStr
from sqlalchemy.orm import Session

from app.db import repository
from app.db.base import utcnow
from app.db.models import Principal, Subject, WebhookEndpoint
from app.db.repository import webhooks as outbox
from app.db.session import write_transaction
from app.errors import Conflict, NotFound, WebhooksOff
from app.schemas.common import Page
from app.schemas.webhook import (
    EVENT_TYPES,
    DeliveryRead,
    EndpointCreate,
    EndpointCreated,
    EndpointRead,
)

SECRET_PREFIX = "whsec_"
SECRET_BYTES = 32
EVENT_ID_PREFIX = "msg_"


def cipher(key: SecretStr | None) -> MultiFernet | None:
    """The secrets' cipher from ``APP_WEBHOOK_KEY`` (comma-separated keys, the first
    encrypting); None when it is unset."""
    if key is None:
        return None
    keys = [k.strip() for k in key.get_secret_value().split(",") if k.strip()]
    return MultiFernet([Fernet(k) for k in keys])


def reveal(crypt: MultiFernet, stored: str) -> str | None:
    """An endpoint's signing secret, or None when no configured key decrypts it."""
    try:
        return crypt.decrypt(stored.encode("ascii")).decode("ascii")
    except InvalidToken:
        return None


def enqueue(
    session: Session, subject: Subject, event_type: str, data: dict[str, Any]
) -> str | None:
    """Write ``event_type`` about ``subject`` to the outbox: one pending delivery per endpoint
    that hears it, in the caller's transaction (the caller commits). ``data`` (JSON values;
    ids and dates, no health values) joins ``subject_id`` in the event's ``data``. The event's
    id (the ``webhook-id`` of every delivery and retry), or None when no endpoint hears it."""
    if event_type not in EVENT_TYPES:
        raise ValueError(f"unknown event type {event_type!r}; known: {', '.join(EVENT_TYPES)}")
    endpoints = [
        endpoint_id
        for endpoint_id, types in outbox.subscribed_endpoints(session, subject.owner_id)
        if event_type in types
    ]
    if not endpoints:
        return None
    event_id = EVENT_ID_PREFIX + uuid.uuid4().hex
    now = utcnow()
    payload = {
        "type": event_type,
        "timestamp": now.isoformat().replace("+00:00", "Z"),
        "data": {"subject_id": str(subject.id), **data},
    }
    outbox.add_deliveries(
        session,
        [
            {
                "id": uuid.uuid4(), "event_id": event_id, "endpoint_id": endpoint_id,
                "subject_id": subject.id, "event_type": event_type, "payload": payload,
                "state": "pending", "attempts": 0, "next_attempt_at": now, "created_at": now,
            }
            for endpoint_id in endpoints
        ],
    )  # fmt: skip
    return event_id


def _endpoint_read(row: WebhookEndpoint) -> EndpointRead:
    return EndpointRead.model_validate(row)


def register(
    session: Session, principal: Principal, payload: EndpointCreate, key: SecretStr | None
) -> EndpointCreated:
    """A new endpoint of ``principal`` with a new secret (in the answer only); commits. 503
    without ``APP_WEBHOOK_KEY``."""
    crypt = cipher(key)
    if crypt is None:
        raise WebhooksOff(
            "Set APP_WEBHOOK_KEY (a Fernet key) to register webhook endpoints: their signing "
            "secrets are stored encrypted with it."
        )
    secret = SECRET_PREFIX + base64.b64encode(secrets.token_bytes(SECRET_BYTES)).decode("ascii")
    with write_transaction(session):
        row = WebhookEndpoint(
            owner_id=principal.id,
            url=str(payload.url),
            event_types=list(payload.event_types),
            secret_encrypted=crypt.encrypt(secret.encode("ascii")).decode("ascii"),
            created_at=utcnow(),
        )
        session.add(row)
        session.flush()
        detail = {"id": str(row.id), "event_types": row.event_types}
        repository.add_audit(session, principal.id, "webhook.endpoint.create", None, detail)
    return EndpointCreated(**_endpoint_read(row).model_dump(), secret=secret)


def _scope(principal: Principal) -> uuid.UUID | None:
    """Whose endpoints ``principal`` sees: an admin every one (None), others their own."""
    return None if principal.role == "admin" else principal.id


def list_endpoints(
    session: Session, principal: Principal, limit: int, offset: int
) -> Page[EndpointRead]:
    rows, total = outbox.list_endpoints(session, _scope(principal), limit, offset)
    return Page(items=[_endpoint_read(r) for r in rows], total=total, limit=limit, offset=offset)


def delete_endpoint(session: Session, principal: Principal, endpoint_id: uuid.UUID) -> None:
    """Delete an endpoint (an admin any, others their own) with its deliveries; commits."""
    with write_transaction(session):
        row = outbox.get_endpoint(session, endpoint_id)
        if row is None or (principal.role != "admin" and row.owner_id != principal.id):
            raise NotFound("No such webhook endpoint.")
        session.delete(row)
        detail = {"id": str(endpoint_id)}
        repository.add_audit(session, principal.id, "webhook.endpoint.delete", None, detail)


def list_deliveries(
    session: Session, principal: Principal, state: str | None, limit: int, offset: int
) -> Page[DeliveryRead]:
    rows, total = outbox.list_deliveries(session, _scope(principal), state, limit, offset)
    items = [DeliveryRead.model_validate(r) for r in rows]
    return Page(items=items, total=total, limit=limit, offset=offset)


def replay(session: Session, principal: Principal, delivery_id: uuid.UUID) -> DeliveryRead:
    """A dead delivery is due again now, with its tries counted afresh and its event id kept
    (a receiver that did get it deduplicates); commits. 409 unless it is dead."""
    with write_transaction(session):
        found = outbox.get_delivery(session, delivery_id)
        if found is None or (principal.role != "admin" and found[1] != principal.id):
            raise NotFound("No such webhook delivery.")
        row = found[0]
        if row.state != "dead":
            raise Conflict(f"The delivery is {row.state}; only a dead one can be replayed.")
        row.state = "pending"
        row.attempts = 0
        row.next_attempt_at = utcnow()
        row.claim = None
        detail = {"id": str(row.id), "event_id": row.event_id}
        repository.add_audit(session, principal.id, "webhook.delivery.replay", None, detail)
    return DeliveryRead.model_validate(row)
