"""Idempotency-Key handling for POST routes, stored in the same transaction as the write.

A claim is scoped to the caller and the subject. Same key and same request: the stored
response (status, body and headers) is replayed. Same key, other request: 422. A key is claimed
as in flight for the rest of the write transaction (``repository.claim_key_in_flight``): a
concurrent retry gets 409 at once, or, where the engine's writers queue anyway, waits and then
gets the replay.

"Same request" is the body as sent (decision 0020): the fields the client sent, explicit nulls
kept, absent fields absent, in any key order. For a day ``null`` clears a field and absence
keeps it, so the two are different requests.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from pydantic import BaseModel
from sqlalchemy.orm import Session

from app.db import repository
from app.db.models import IdempotencyKey
from app.errors import IdempotencyKeyReused, RequestInFlight


@dataclass(frozen=True, slots=True)
class Replay:
    status_code: int
    body: Any
    headers: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Claim:
    principal_id: uuid.UUID
    subject_id: uuid.UUID | None
    key: str
    request_hash: str
    replay: Replay | None


def request_fingerprint(scope: str, payload: BaseModel | None) -> str:
    """SHA-256 of the canonical JSON of the route's scope and the body as sent: the fields the
    client set, nested models too (explicit nulls kept, absent fields left out), keys sorted.
    Values are the validated ones, so 99 and 99.0 are one request."""
    body = None if payload is None else payload.model_dump(mode="json", exclude_unset=True)
    canonical = json.dumps({"scope": scope, "body": body}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def _lock_id(principal_id: uuid.UUID, subject_id: uuid.UUID | None, key: str) -> int:
    digest = hashlib.sha256(f"{principal_id}|{subject_id}|{key}".encode()).digest()
    return int.from_bytes(digest[:8], "big", signed=True)


def claim(
    session: Session,
    principal_id: uuid.UUID,
    subject_id: uuid.UUID | None,
    key: str | None,
    scope: str,
    payload: BaseModel | None,
) -> Claim | None:
    """Check ``key`` before a write; None when the request carries no key."""
    if key is None:
        return None
    request_hash = request_fingerprint(scope, payload)
    if not repository.claim_key_in_flight(session, _lock_id(principal_id, subject_id, key)):
        raise RequestInFlight("A request with this Idempotency-Key is still in flight; retry.")
    stored = repository.get_idempotency_key(session, principal_id, subject_id, key)
    replay = None
    if stored is not None:
        if stored.request_hash != request_hash:
            raise IdempotencyKeyReused(
                "This Idempotency-Key was used for a different request; use a new key."
            )
        replay = Replay(stored.status_code, stored.response_body, stored.response_headers or {})
    return Claim(principal_id, subject_id, key, request_hash, replay)


def record(
    session: Session,
    claim_: Claim | None,
    status_code: int,
    body: Any,
    headers: Mapping[str, str] | None = None,
) -> None:
    """Store the response (status, body and the headers a replay repeats, such as
    ``Location`` and ``ETag``) under the claimed key, before the write's commit."""
    if claim_ is None:
        return
    if isinstance(body, BaseModel):
        body = body.model_dump(mode="json")
    session.add(
        IdempotencyKey(
            principal_id=claim_.principal_id,
            subject_id=claim_.subject_id,
            key=claim_.key,
            request_hash=claim_.request_hash,
            status_code=status_code,
            response_body=body,
            response_headers=dict(headers or {}),
        )
    )


R = TypeVar("R", bound=BaseModel)


def once(
    session: Session,
    principal_id: uuid.UUID,
    subject_id: uuid.UUID | None,
    key: str | None,
    scope: str,
    payload: BaseModel,
    status_code: int,
    write: Callable[[], R],
    headers: Callable[[R], Mapping[str, str]] | None = None,
) -> R | Replay:
    """In the caller's write transaction: the stored response when ``key`` was seen with this
    request, else ``write()``'s result, recorded under ``key`` (if any) with ``headers`` of
    it."""
    claimed = claim(session, principal_id, subject_id, key, scope, payload)
    if claimed is not None and claimed.replay is not None:
        return claimed.replay
    result = write()
    record(session, claimed, status_code, result, None if headers is None else headers(result))
    return result
