"""Dependencies as ``Annotated`` aliases: session, settings, allocator, caller, subject."""

from __future__ import annotations

import logging
import uuid
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, Header, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.core.allocation import Allocator
from app.db import repository
from app.db.models import Principal, Subject
from app.db.session import connection_slot
from app.errors import Forbidden, NotFound, Unauthorized
from app.services import auth
from app.settings import Settings

logger = logging.getLogger("bodycomp.session")
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
bearer_scheme = HTTPBearer(
    auto_error=False,
    description="`Authorization: Bearer <token>`; tokens come from `bodycomp create-token` "
    "or the token routes.",
)


async def get_session(request: Request) -> AsyncIterator[Session]:
    """One session per request, once the process has a connection for it (waited for in the
    event loop). The use case commits; this only closes."""
    state = request.app.state
    async with connection_slot(state.engine):
        session: Session = state.sessionmaker()
        try:
            yield session
        finally:
            if session.in_transaction():  # the rollback is a database call: not in the loop
                await run_in_threadpool(_close, session)
            else:
                session.close()


def _close(session: Session) -> None:
    """Close ``session``; a rollback that fails (the connection is gone) is logged, never
    raised: the response may already be sent, and the pool drops the connection."""
    try:
        session.close()
    except SQLAlchemyError:
        logger.warning("closing a session failed; its connection is discarded", exc_info=True)


async def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_allocator(request: Request) -> Allocator:
    allocator: Allocator = request.app.state.allocator
    return allocator


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
AllocatorDep = Annotated[Allocator, Depends(get_allocator)]


def get_principal(
    request: Request,
    session: SessionDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> Principal:
    """The caller; 401 when the token is missing, unknown, expired or revoked."""
    if credentials is None:
        raise Unauthorized("A bearer token is required.", error=None)
    touch = request.method not in SAFE_METHODS
    principal = auth.authenticate(session, credentials.credentials, touch=touch)
    request.state.principal_id = str(principal.id)  # for the access log line
    return principal


PrincipalDep = Annotated[Principal, Depends(get_principal)]


async def get_admin(principal: PrincipalDep) -> Principal:
    if principal.role != "admin":
        raise Forbidden("Only an admin may do this.")
    return principal


async def get_clinician(principal: PrincipalDep) -> Principal:
    if principal.role != "clinician":
        raise Forbidden("Only a clinician may do this.")
    return principal


AdminDep = Annotated[Principal, Depends(get_admin)]
ClinicianDep = Annotated[Principal, Depends(get_clinician)]
SubjectId = Annotated[uuid.UUID, Path(description="The subject's id")]


def get_owned_subject(
    subject_id: SubjectId, session: SessionDep, clinician: ClinicianDep
) -> Subject:
    """A live subject of the calling clinician; anything else is 404 (never 403)."""
    subject = repository.get_subject(session, subject_id)
    if subject is None or subject.owner_id != clinician.id:
        raise NotFound("No such subject.")
    return subject


def get_accessible_subject(
    subject_id: SubjectId, session: SessionDep, principal: PrincipalDep
) -> Subject:
    """A live subject the caller may log for and read: its clinician's, or its own device's."""
    if principal.role == "admin":
        raise Forbidden("Admins manage principals and tokens, not subjects.")
    subject = repository.get_subject(session, subject_id)
    allowed = subject is not None and (
        (principal.role == "clinician" and subject.owner_id == principal.id)
        or (principal.role == "device" and principal.subject_id == subject.id)
    )
    if subject is None or not allowed:
        raise NotFound("No such subject.")
    return subject


OwnedSubjectDep = Annotated[Subject, Depends(get_owned_subject)]
SubjectDep = Annotated[Subject, Depends(get_accessible_subject)]


IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=255,
        pattern=r"^[\x21-\x7e]+$",
        description="Retry-safe POST: the same key and body replay the stored response",
    ),
]
