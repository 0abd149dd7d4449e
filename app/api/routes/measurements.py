"""Body-composition measurements (DXA)."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Response, status

from app.api.listing import FromDate, PageDep, ToDate
from app.api.units import UnitsDep, units_replay, units_response
from app.core import change
from app.deps import (
    AllocatorDep,
    ClinicianDep,
    IdempotencyKey,
    OwnedSubjectDep,
    PrincipalDep,
    SessionDep,
    SettingsDep,
    SubjectDep,
    get_principal,
)
from app.schemas.change import MeasurementChangeRead
from app.schemas.common import Page
from app.schemas.measurement import MeasurementCreate, MeasurementRead
from app.schemas.problem import AUTH, BODY, problems
from app.services import changes, logs
from app.services.idempotency import Replay

router = APIRouter(
    prefix="/v1/subjects/{subject_id}/measurements",
    tags=["measurements"],
    dependencies=[Depends(get_principal)],
)


@router.post(
    "",
    summary="Record a DXA result",
    status_code=status.HTTP_201_CREATED,
    response_model=MeasurementRead,
    responses=problems(*AUTH, 404, 409, *BODY),
)
def create_measurement(
    payload: MeasurementCreate,
    subject: SubjectDep,
    principal: PrincipalDep,
    session: SessionDep,
    allocator: AllocatorDep,
    units: UnitsDep,
    idempotency_key: IdempotencyKey = None,
) -> Response:
    """One result per date; send an Idempotency-Key so a retry cannot store it twice.
    Re-estimates from the measurement's date."""

    def created_headers(created: MeasurementRead) -> dict[str, str]:
        return {"Location": f"/v1/subjects/{subject.id}/measurements/{created.id}"}

    created = logs.add_measurement(
        session, principal, subject, payload, allocator, idempotency_key, created_headers
    )
    if isinstance(created, Replay):
        return units_replay(created, units.for_subject(subject))
    return units_response(
        created, units.for_subject(subject), status.HTTP_201_CREATED, created_headers(created)
    )


@router.get(
    "",
    summary="List DXA results",
    response_model=Page[MeasurementRead],
    responses=problems(*AUTH, 404, 422),
)
def list_measurements(
    subject: OwnedSubjectDep, session: SessionDep, page: PageDep, units: UnitsDep
) -> Response:
    """In date order, one page."""
    listed = logs.list_measurements(session, subject, page.limit, page.offset)
    return units_response(listed, units.for_subject(subject))


PrecisionKg = Annotated[
    float | None,
    Query(
        gt=0,
        le=5,
        description="This request's DXA precision error (RMS-SD, kg); default the "
        "deployment's (APP_DXA_FAT_PRECISION_KG, APP_DXA_LEAN_PRECISION_KG)",
    ),
]


@router.get(
    "/change",
    summary="Change in fat and lean between two DXA results, and since baseline",
    response_model=MeasurementChangeRead,
    responses=problems(*AUTH, 404, 422),
)
def measurement_change(
    subject: OwnedSubjectDep,
    session: SessionDep,
    settings: SettingsDep,
    units: UnitsDep,
    from_: FromDate = None,
    to: ToDate = None,
    fat_precision_kg: PrecisionKg = None,
    lean_precision_kg: PrecisionKg = None,
) -> Response:
    """Between the DXA results (accepted or confirmed) on or nearest `from` and `to` (default:
    the first and the latest), and from the baseline to the later one: each compartment's
    change with its 90% interval, the least significant change (2.77 x the precision error)
    and a verdict, `not_yet_detectable` when the change is smaller than it."""
    precision = change.Precision(
        settings.dxa_fat_precision_kg if fat_precision_kg is None else fat_precision_kg,
        settings.dxa_lean_precision_kg if lean_precision_kg is None else lean_precision_kg,
    )
    given = fat_precision_kg is not None or lean_precision_kg is not None
    answer = changes.measurement_change(
        session, subject, from_, to, precision, "request" if given else "deployment"
    )
    return units_response(answer, units.for_subject(subject))


MeasurementId = Annotated[uuid.UUID, Path(description="The measurement's id")]


@router.post(
    "/{measurement_id}/confirm",
    summary="Confirm a held DXA result (its clinician)",
    response_model=MeasurementRead,
    responses=problems(*AUTH, 404, 409, 422),
)
def confirm_measurement(
    measurement_id: MeasurementId,
    subject: OwnedSubjectDep,
    clinician: ClinicianDep,
    session: SessionDep,
    units: UnitsDep,
) -> Response:
    """A held result (far from what the estimator expected) becomes confirmed: the estimates
    use it from then on, re-estimated from its date. Confirming again (or an accepted result)
    changes nothing; a rejected one is 409."""
    decided = logs.decide_measurement(session, clinician, subject, measurement_id, "confirmed")
    return units_response(decided, units.for_subject(subject))


@router.post(
    "/{measurement_id}/reject",
    summary="Reject a held DXA result (its clinician)",
    response_model=MeasurementRead,
    responses=problems(*AUTH, 404, 409, 422),
)
def reject_measurement(
    measurement_id: MeasurementId,
    subject: OwnedSubjectDep,
    clinician: ClinicianDep,
    session: SessionDep,
    units: UnitsDep,
) -> Response:
    """A held result becomes rejected: it stays stored and listed, and out of the estimates.
    Rejecting again changes nothing; an accepted or confirmed one is 409."""
    decided = logs.decide_measurement(session, clinician, subject, measurement_id, "rejected")
    return units_response(decided, units.for_subject(subject))
