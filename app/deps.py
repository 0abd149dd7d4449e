"""Dependencies as ``Annotated`` aliases: session, settings, allocator, caller, subject, and
the turns a request waits for in the event loop (app.turns): a database session, and for a
CPU-heavy request a compute slot.

A request holds a database session (``SessionDep``; a ``LeaseDep`` when the route gives it
back early) only while it reads or writes. A route that computes for long after its reads
takes a :class:`Lease` and calls ``lease.give_back()`` once it has read everything, and lists
``COMPUTE_TURN`` first in its dependencies (so it waits for the compute slot holding no
session); a streamed response computing page by page uses :func:`compute_turn` per page.
Neither knows which engine or lock is underneath."""

from __future__ import annotations

import logging
import uuid
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import Depends, Header, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.core.advisor import SafetyRails
from app.core.allocation import Allocator
from app.db import repository
from app.db.models import Principal, Subject
from app.db.session import DatabaseBusy
from app.errors import Forbidden, NotFound, NotReady, Unauthorized
from app.services import auth, estimation
from app.settings import Settings
from app.turns import NoTurn

logger = logging.getLogger("bodycomp.session")
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
bearer_scheme = HTTPBearer(
    auto_error=False,
    description="`Authorization: Bearer <token>`; tokens come from `bodycomp create-token` "
    "or the token routes.",
)


class Lease:
    """The request's session and its connection slot. ``give_back`` ends both before the request
    does (called from the route's thread, before it computes or streams); the session cannot be
    used afterwards. Otherwise both end once the route has returned, before the response is
    sent (``scope="function"``: a slow reader never holds a slot)."""

    def __init__(self, session: Session, give_slot: Callable[[], None]) -> None:
        self.session = session
        self._give_slot = give_slot
        self.given = False

    def give_back(self) -> None:
        """Close the session (a rollback of its reads) and give its slot back; once."""
        if self.given:
            return
        self.given = True
        try:
            _close(self.session)
        finally:
            self.session.bind = None  # a later use fails at once instead of taking a connection
            self._give_slot()


async def get_lease(request: Request) -> AsyncIterator[Lease]:
    """One session per request, once the process has a connection slot for it (waited for in
    the event loop; app.turns). The use case commits; this only closes."""
    state = request.app.state
    try:
        give_slot = await state.database_turns.take()
    except NoTurn as exc:
        raise DatabaseBusy(str(exc)) from None
    lease = Lease(state.sessionmaker(), give_slot)
    try:
        yield lease
    finally:
        if not lease.given:
            lease.given = True
            try:
                if lease.session.in_transaction():  # a rollback is a database call: a thread
                    await run_in_threadpool(_close, lease.session)
                else:
                    lease.session.close()
            finally:
                give_slot()


LeaseDep = Annotated[Lease, Depends(get_lease, scope="function")]


async def get_session(lease: LeaseDep) -> Session:
    """The request's session (its :class:`Lease`'s)."""
    return lease.session


COMPUTE_RETRY_AFTER_S = 2


@asynccontextmanager
async def compute_turn(request: Request) -> AsyncIterator[None]:
    """Hold one of the process's compute slots (``APP_COMPUTE_SLOTS``) for the block; 503 with
    ``Retry-After`` when none comes within ``APP_COMPUTE_WAIT_S``. For a streamed response
    that computes page by page (an export): ``async with compute_turn(request):`` around each
    page's computing, holding no database session (``Lease.give_back`` first)."""
    try:
        give_back = await request.app.state.compute_turns.take()
    except NoTurn:
        raise NotReady(
            "Every compute slot of the server is busy with long requests (forecasts); "
            "retry shortly.",
            headers={"Retry-After": str(COMPUTE_RETRY_AFTER_S)},
        ) from None
    try:
        yield
    finally:
        give_back()


async def take_compute_turn(request: Request) -> AsyncIterator[None]:
    """A compute slot for a CPU-heavy request, held until the route returns (before the
    response is sent): the process computes at most ``APP_COMPUTE_SLOTS`` of them at once, so
    writes keep their share of the CPU and of the connections. Listed before the caller's
    dependency (``dependencies=[COMPUTE_TURN, ...]``), it is waited for before the request
    takes a database session."""
    async with compute_turn(request):
        yield


COMPUTE_TURN = Depends(take_compute_turn, scope="function")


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


async def get_rails(settings: Annotated[Settings, Depends(get_settings)]) -> SafetyRails:
    """The safety limits of this app's settings (every advising route passes them on)."""
    return estimation.rails_from(settings)


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
AllocatorDep = Annotated[Allocator, Depends(get_allocator)]
RailsDep = Annotated[SafetyRails, Depends(get_rails)]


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


async def get_staff(principal: PrincipalDep) -> Principal:
    """An admin or a clinician (not a device)."""
    if principal.role not in ("admin", "clinician"):
        raise Forbidden("Only an admin or a clinician may do this.")
    return principal


AdminDep = Annotated[Principal, Depends(get_admin)]
StaffDep = Annotated[Principal, Depends(get_staff)]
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
