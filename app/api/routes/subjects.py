"""Subjects: baseline, plan (versioned), descriptive fields. Clinicians only, own subjects."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Header, Query, Response, status

from app.api.listing import PageDep
from app.api.units import UnitsDep, units_replay, units_response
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
from app.schemas.subject import ExternalId, SubjectCreate, SubjectRead, SubjectUpdate
from app.schemas.token import AuditEntryRead
from app.services import auth, subjects
from app.services.idempotency import Replay

router = APIRouter(
    prefix="/v1/subjects",
    tags=["subjects"],
    dependencies=[Depends(get_principal)],
)
IfMatch = Annotated[
    str | None,
    Header(
        alias="If-Match",
        max_length=200,
        description="The ETag from a GET of the subject (compared strongly: a `W/` tag never "
        "matches); required when the body has `plan` (428 without it), 412 when stale",
        examples=['"1-1767254400000000"'],
    ),
]
IfNoneMatch = Annotated[
    str | None,
    Header(
        alias="If-None-Match",
        max_length=200,
        description="ETags already held (compared weakly): 304 without a body when one is current",
        examples=['"1-1767254400000000"'],
    ),
]
PAGE_SIZE_LIMIT = 100
NOT_MODIFIED = {"description": "Not modified: If-None-Match holds the current ETag (no body)"}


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
    units: UnitsDep,
    idempotency_key: IdempotencyKey = None,
) -> Response:
    """Missing lean mass / ECF are derived from the weight and marked as derived. The answer
    is in the new subject's preferred units unless ``units`` names others."""
    answer = subjects.create_subject(session, clinician, payload, idempotency_key, _created)
    if isinstance(answer, Replay):
        preferred = answer.body.get("preferred_units") if isinstance(answer.body, dict) else None
        return units_replay(answer, units.resolve(**(preferred or {})))
    created, tag = answer
    chosen = units.resolve(created.preferred_units.mass, created.preferred_units.energy)
    return units_response(created, chosen, 201, _created(created, tag))


def _created(view: SubjectRead, tag: str) -> dict[str, str]:
    """The headers of a 201 (a replay repeats them)."""
    return {"Location": f"/v1/subjects/{view.id}", "ETag": tag}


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
    units: UnitsDep,
    limit: Annotated[
        int, Query(ge=1, le=PAGE_SIZE_LIMIT, description="Subjects per page (at most 100)")
    ] = 50,
    offset: Annotated[
        int, Query(ge=0, le=10_000_000, description="Subjects to skip before the page's first")
    ] = 0,
    external_id: Annotated[
        ExternalId | None, Query(description="Only the subject with this external id")
    ] = None,
) -> Response:
    """Oldest first; ``limit`` is capped at 100; ``external_id`` finds the one subject a
    clinic's own record number names (an empty page when none has it). One page is in one
    set of units: ``units``, else kg and kcal (each subject's ``preferred_units`` is shown)."""
    page_size = min(limit, settings.page_size_max)
    page = subjects.list_subjects(session, clinician, page_size, offset, external_id)
    return units_response(page, units.resolve())


@router.get(
    "/{subject_id}/audit",
    summary="The subject's audit trail",
    response_model=Page[AuditEntryRead],
    responses=problems(*AUTH, 404, 422),
)
def list_audit(
    subject: OwnedSubjectDep, session: SessionDep, page: PageDep
) -> Page[AuditEntryRead]:
    """Every write of the subject, oldest first: who, what and when (ids and dates, never
    health values); one page."""
    return auth.audit_trail(session, subject, page.limit, page.offset)


@router.get(
    "/{subject_id}",
    summary="Read a subject and its current plan",
    response_model=SubjectRead,
    responses={**problems(*AUTH, 404, 422), 304: NOT_MODIFIED},
)
def read_subject(
    subject: OwnedSubjectDep,
    session: SessionDep,
    units: UnitsDep,
    if_none_match: IfNoneMatch = None,
) -> Response:
    """The ETag header is what a later PATCH sends back in If-Match (whatever ``units``)."""
    view, tag = subjects.read_subject(session, subject)
    if subjects.not_modified(if_none_match, tag):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers={"ETag": tag})
    return units_response(view, units.for_subject(subject), headers={"ETag": tag})


@router.patch(
    "/{subject_id}",
    summary="Change a subject; a plan makes a new plan version",
    response_model=SubjectRead,
    responses=problems(*AUTH, 404, 409, 412, 428, *BODY),
)
def update_subject(
    payload: SubjectUpdate,
    subject: OwnedSubjectDep,
    clinician: ClinicianDep,
    session: SessionDep,
    units: UnitsDep,
    if_match: IfMatch = None,
) -> Response:
    """Send If-Match with the ETag you read (required with a plan: 428 without it); a stale
    one is 412. Plan history is kept. The answer is in the subject's (new) preferred units
    unless ``units`` names others."""
    view, tag = subjects.update_subject(session, clinician, subject, payload, if_match)
    return units_response(view, units.for_subject(subject), headers={"ETag": tag})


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
