"""Dependencies as ``Annotated`` aliases: session, settings, allocator, caller, subject."""

from __future__ import annotations

import functools
import inspect
import uuid
from collections.abc import AsyncIterator, Callable
from contextlib import nullcontext
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Header, Path, Request
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from sqlalchemy import Engine
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.core.allocation import Allocator
from app.db import repository
from app.db.models import Principal, Subject
from app.db.repository import PlanAsRead
from app.db.session import (
    connection_slot,
    defer_write,
    write_deferred,
    write_gate,
    write_phase,
)
from app.errors import Forbidden, NotFound, Unauthorized
from app.services import auth
from app.services.idempotency import Replay
from app.settings import Settings

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
bearer_scheme = HTTPBearer(
    auto_error=False,
    description="`Authorization: Bearer <token>`; tokens come from `bodycomp create-token` "
    "or the token routes.",
)


F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")


def writes(endpoint: F) -> F:
    """Mark a GET endpoint that may write (say, issue a recommendation on first read).

    Its session opens a write transaction up front like a POST's: on SQLite a read that
    later writes could otherwise fail at once with "database is locked". Put it below the
    route decorator.
    """
    endpoint.opens_write_transaction = True  # type: ignore[attr-defined]
    return endpoint


def writes_after_reading(endpoint: F) -> F:
    """Mark a write endpoint whose use case reads before it writes and, on SQLite, takes the
    write slot itself (``app.db.session.start_writing``; decision 0013): its session reads
    until then, and a request that fails before it never waits for the slot."""
    endpoint.takes_write_slot_itself = True  # type: ignore[attr-defined]
    return endpoint


def reads_current_plan(endpoint: F) -> F:
    """Mark an endpoint whose use case needs the subject's current plan: where the session
    reads before it writes (SQLite, a :func:`writes_after_reading` endpoint), the subject
    dependency reads the plan with the subject, in one statement, for :data:`PlanAsReadDep`
    (decision 0014)."""
    endpoint.reads_current_plan = True  # type: ignore[attr-defined]
    return endpoint


def _marked(request: Request, mark: str) -> bool:
    """Whether the request's endpoint carries ``mark`` (set by one of the markers above)."""
    endpoint = getattr(request.scope.get("route"), "endpoint", None)
    return bool(getattr(endpoint, mark, False))


def _wants_plan(request: Request, session: Session) -> bool:
    return _marked(request, "reads_current_plan") and write_deferred(session)


def is_write(request: Request) -> bool:
    """Whether the request's session opens a write transaction."""
    return request.method not in SAFE_METHODS or _marked(request, "opens_write_transaction")


async def get_session(request: Request) -> AsyncIterator[Session]:
    """One session per request. It first waits, in the event loop, for a connection slot; a
    write (see ``is_write``) is bound to the engine's write variant, so its first statement
    opens a write transaction.

    On SQLite a write also needs the write slot. Under a :class:`SessionRoute` its session
    reads the caller and the subject first, bound to the read engine, and takes the slot only
    when the endpoint starts (``defer_write``; decision 0012): the slot, which every write of
    the database waits for, is not held while the dependencies run. Elsewhere it waits for the
    slot first, before taking a connection slot.

    The use case commits; this only closes (rolling back anything uncommitted). Nothing here
    touches the database: the first statement runs where the first dependency that needs the
    database runs its reads (``_read``), and a session that committed holds no connection any
    more.
    """
    writing = is_write(request)
    state = request.app.state
    sqlite = state.engine.dialect.name == "sqlite"
    deferred = writing and sqlite and isinstance(request.scope.get("route"), SessionRoute)
    session: Session = state.sessionmaker(
        bind=state.write_engine if writing and not deferred else state.engine
    )
    if deferred:
        defer_write(session, state.write_engine)
    # an undeferred write waits for the write slot first: queued behind another writer, it
    # holds no connection slot
    gate = write_gate(session) if writing and not deferred else nullcontext()
    async with gate, connection_slot(session):
        try:
            yield session
        finally:
            if session.in_transaction():  # not committed: the rollback is a database call
                # inside the gate if it waited for one: it ends the transaction (a deferred
                # write's is a read here: ``_write`` ended its write transaction in the slot)
                await run_in_threadpool(session.close)
            else:
                session.close()


def _in_thread(endpoint: Callable[..., Any]) -> Callable[..., Any]:
    """``endpoint`` (a plain def) as the coroutine FastAPI awaits: run in a worker thread, as
    FastAPI runs it, and for a session whose write slot ``get_session`` deferred, after taking
    that slot in the event loop, or, for an endpoint marked :func:`writes_after_reading`, with
    the slot left to its use case."""
    late = bool(getattr(endpoint, "takes_write_slot_itself", False))

    @functools.wraps(endpoint)
    async def run(**values: Any) -> Any:
        session = next((v for v in values.values() if isinstance(v, Session)), None)
        if session is None or not write_deferred(session):
            return await run_in_threadpool(functools.partial(endpoint, **values))
        async with write_phase(session, now=not late) as begin:
            first = None if late else begin
            return await run_in_threadpool(_write, session, first, endpoint, values)

    return run


def _write(
    session: Session, begin: Callable[[], None] | None, endpoint: Callable[..., Any], values: Any
) -> Any:
    if begin is not None:
        begin()
    try:
        return endpoint(**values)
    finally:
        # failed, or answered without committing (an idempotent replay): end the transaction
        # inside the write slot, so that the next writer finds the database free
        if session.in_transaction():
            session.rollback()


class SessionRoute(APIRoute):
    """The routes of this service: a plain-def endpoint runs as :func:`_in_thread` makes it
    (decision 0012); a coroutine endpoint as given."""

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        if not inspect.iscoroutinefunction(endpoint):
            endpoint = _in_thread(endpoint)
        super().__init__(path, endpoint, **kwargs)


# async: they only read the app's state, and FastAPI runs a plain def in a worker thread
async def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_allocator(request: Request) -> Allocator:
    allocator: Allocator = request.app.state.allocator
    return allocator


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
AllocatorDep = Annotated[Allocator, Depends(get_allocator)]


async def _read(request: Request, session: Session, read: Callable[..., T], *args: Any) -> T:
    """Run a dependency's reads: in the event loop when ``session`` reads SQLite (a read or a
    deferred write, ``get_session``), in a worker thread otherwise (decision 0012).

    An SQLite read in WAL mode never waits for a lock and has no network to wait on; it costs
    less CPU than the hand-off to a worker thread and back, which under load is most of what a
    dependency costs. A session bound to the write engine (its first statement takes the write
    lock) or to PostgreSQL (a network round trip, a pool that may reconnect) stays in a thread.
    """
    engine: Engine = request.app.state.engine
    if session.bind is engine and engine.dialect.name == "sqlite":
        return read(*args)
    return await run_in_threadpool(read, *args)


def _principal(request: Request, session: Session, secret: str) -> Principal:
    """The caller and, on a route under ``/subjects/{subject_id}``, that subject (read in the
    same hand-off, for the subject dependencies: ``_path_subject``)."""
    principal = auth.authenticate(session, secret, touch=is_write(request))
    request.state.principal_id = str(principal.id)
    raw = request.path_params.get("subject_id")
    if raw is not None and principal.role != "admin":
        try:
            subject_id = uuid.UUID(str(raw))
        except ValueError:
            return principal  # the path parameter's validation answers 422
        if _wants_plan(request, session):
            subject, plan = repository.get_subject_with_plan(session, subject_id)
            request.state.path_plan = (subject_id, plan)
        else:
            subject = repository.get_subject(session, subject_id)
        request.state.path_subject = (subject_id, subject)
    return principal


async def _path_subject(
    request: Request, session: Session, subject_id: uuid.UUID
) -> Subject | None:
    """The live subject ``subject_id``: as ``_principal`` read it, or read now."""
    found = getattr(request.state, "path_subject", None)
    if found is not None and found[0] == subject_id:
        subject: Subject | None = found[1]
        return subject
    return await _read(request, session, repository.get_subject, session, subject_id)


async def get_principal(
    request: Request,
    session: SessionDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> Principal:
    """The caller; 401 when the token is missing, unknown, expired or revoked."""
    if credentials is None:
        raise Unauthorized("A bearer token is required.", error=None)
    return await _read(request, session, _principal, request, session, credentials.credentials)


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


async def get_owned_subject(
    request: Request, subject_id: SubjectId, session: SessionDep, clinician: ClinicianDep
) -> Subject:
    """A live subject of the calling clinician; anything else is 404 (never 403)."""
    subject = await _path_subject(request, session, subject_id)
    if subject is None or subject.owner_id != clinician.id:
        raise NotFound("No such subject.")
    return subject


async def get_accessible_subject(
    request: Request, subject_id: SubjectId, session: SessionDep, principal: PrincipalDep
) -> Subject:
    """A live subject the caller may log for and read: its clinician's, or its own device's."""
    if principal.role == "admin":
        raise Forbidden("Admins manage principals and tokens, not subjects.")
    subject = await _path_subject(request, session, subject_id)
    allowed = subject is not None and (
        (principal.role == "clinician" and subject.owner_id == principal.id)
        or (principal.role == "device" and principal.subject_id == subject.id)
    )
    if subject is None or not allowed:
        raise NotFound("No such subject.")
    return subject


OwnedSubjectDep = Annotated[Subject, Depends(get_owned_subject)]
SubjectDep = Annotated[Subject, Depends(get_accessible_subject)]


async def get_plan_as_read(request: Request, subject: SubjectDep) -> PlanAsRead | None:
    """The subject's current plan as the subject dependency read it with the subject (an
    endpoint marked :func:`reads_current_plan`); None when it was not read so."""
    found = getattr(request.state, "path_plan", None)
    if found is not None and found[0] == subject.id:
        plan: PlanAsRead | None = found[1]
        return plan
    return None


PlanAsReadDep = Annotated[PlanAsRead | None, Depends(get_plan_as_read)]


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


def model_response(model: BaseModel, status_code: int = 200) -> Response:
    """``model`` as its JSON response, serialised once, here. A route that returns the model
    instead has FastAPI validate it against the response model again, in a worker thread for a
    plain ``def``, before serialising it; the route keeps ``response_model`` for the docs."""
    return Response(model.model_dump_json(), status_code=status_code, media_type="application/json")


def replay_response(replay: Replay) -> JSONResponse:
    """The stored response of an earlier request with the same Idempotency-Key."""
    return JSONResponse(
        replay.body, status_code=replay.status_code, headers={"Idempotent-Replayed": "true"}
    )
