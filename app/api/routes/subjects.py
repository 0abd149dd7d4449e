"""Subjects: baseline, plan (versioned), descriptive fields. Clinicians only, own subjects."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Header, Query, Response, status
from fastapi.responses import JSONResponse

from app.api.responses import replay_response
from app.deps import (
    ClinicianDep,
    IdempotencyKey,
    OwnedSubjectDep,
    SessionDep,
    SettingsDep,
    get_principal,
)
from app.schemas.common import Page
from app.schemas.problem import AUTH, BODY, problems
from app.schemas.subject import SubjectCreate, SubjectRead, SubjectUpdate
from app.services import subjects
from app.services.idempotency import Replay

router = APIRouter(
    prefix="/v1/subjects",
    tags=["subjects"],
    dependencies=[Depends(get_principal)],
)
IfMatch = Annotated[
    str | None,
    Header(alias="If-Match", max_length=200, description="The ETag from a GET of the subject"),
]
PAGE_SIZE_LIMIT = 100


@router.post(
    "",
    summary="Create a subject with its baseline and plan",
    status_code=status.HTTP_201_CREATED,
    response_model=SubjectRead,
    responses=problems(*AUTH, 409, *BODY),
)
def create_subject(
    payload: SubjectCreate,
    session: SessionDep,
    clinician: ClinicianDep,
    response: Response,
    idempotency_key: IdempotencyKey = None,
) -> SubjectRead | JSONResponse:
    """Missing lean mass / ECF are derived from the weight and marked as derived."""
    answer = subjects.create_subject(session, clinician, payload, idempotency_key)
    if isinstance(answer, Replay):
        return replay_response(answer)
    created, tag = answer
    response.headers["Location"] = f"/v1/subjects/{created.id}"
    response.headers["ETag"] = tag
    return created


@router.get(
    "",
    summary="List the caller's subjects",
    response_model=Page[SubjectRead],
    responses=problems(*AUTH, 422),
)
def list_subjects(
    session: SessionDep,
    clinician: ClinicianDep,
    settings: SettingsDep,
    limit: Annotated[
        int, Query(ge=1, le=PAGE_SIZE_LIMIT, description="Subjects per page (at most 100)")
    ] = 50,
    offset: Annotated[
        int, Query(ge=0, le=10_000_000, description="Subjects to skip before the page's first")
    ] = 0,
) -> Page[SubjectRead]:
    """Oldest first; ``limit`` is capped at 100."""
    return subjects.list_subjects(session, clinician, min(limit, settings.page_size_max), offset)


@router.get(
    "/{subject_id}",
    summary="Read a subject and its current plan",
    response_model=SubjectRead,
    responses=problems(*AUTH, 404, 422),
)
def read_subject(subject: OwnedSubjectDep, session: SessionDep, response: Response) -> SubjectRead:
    """The ETag header is what a later PATCH sends back in If-Match."""
    view, tag = subjects.read_subject(session, subject)
    response.headers["ETag"] = tag
    return view


@router.patch(
    "/{subject_id}",
    summary="Change a subject; a plan makes a new plan version",
    response_model=SubjectRead,
    responses=problems(*AUTH, 404, 409, 412, *BODY),
)
def update_subject(
    payload: SubjectUpdate,
    subject: OwnedSubjectDep,
    clinician: ClinicianDep,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> SubjectRead:
    """Send If-Match with the ETag you read; a stale one is 412. Plan history is kept."""
    view, tag = subjects.update_subject(session, clinician, subject, payload, if_match)
    response.headers["ETag"] = tag
    return view


@router.delete(
    "/{subject_id}",
    summary="Delete a subject (its health records are kept)",
    status_code=status.HTTP_204_NO_CONTENT,
    responses=problems(*AUTH, 404, 422),
)
def delete_subject(
    subject: OwnedSubjectDep, clinician: ClinicianDep, session: SessionDep
) -> Response:
    """The subject disappears from every route; the stored records stay for audit."""
    subjects.delete_subject(session, clinician, subject)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
