"""Daily logs: upsert one day, upload many (offline sync), list them."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path
from fastapi.responses import Response

from app.api.listing import CSV_RESPONSE, HistoryDep, csv_response
from app.api.units import UnitsDep, units_replay, units_response
from app.deps import (
    AllocatorDep,
    IdempotencyKey,
    OwnedSubjectDep,
    PrincipalDep,
    RailsDep,
    SessionDep,
    SubjectDep,
    get_principal,
)
from app.schemas.common import IsoDate, Page
from app.schemas.day import (
    DAY_DATE_RULE,
    DayBatch,
    DayBatchResponse,
    DayPut,
    DayRead,
    DayWriteResponse,
)
from app.schemas.problem import AUTH, BODY, problems
from app.services import exports, logs
from app.services.idempotency import Replay

router = APIRouter(
    prefix="/v1/subjects/{subject_id}/days",
    tags=["days"],
    dependencies=[Depends(get_principal)],
)
DayPath = Annotated[IsoDate, Path(description=f"The calendar day (YYYY-MM-DD), {DAY_DATE_RULE}")]


@router.put(
    "/{day}",
    summary="Log one day (upsert)",
    response_model=DayWriteResponse,
    responses=problems(*AUTH, 404, *BODY),
)
def put_day(
    day: DayPath,
    payload: DayPut,
    subject: SubjectDep,
    principal: PrincipalDep,
    session: SessionDep,
    allocator: AllocatorDep,
    rails: RailsDep,
    units: UnitsDep,
) -> Response:
    """Sent fields overwrite the stored day, absent ones are kept, so a retry is harmless.
    Re-estimates from that day; answers the day, its estimate and the next recommendation.
    A figure may be sent in other units under its other name (``weight_lb``)."""
    answer = logs.put_day(session, principal, subject, day, payload, allocator, rails)
    return units_response(answer, units.for_subject(subject))


@router.post(
    "",
    summary="Log many days at once (all or nothing)",
    response_model=DayBatchResponse,
    responses=problems(*AUTH, 404, 409, *BODY),
)
def put_days(
    payload: DayBatch,
    subject: SubjectDep,
    principal: PrincipalDep,
    session: SessionDep,
    allocator: AllocatorDep,
    rails: RailsDep,
    units: UnitsDep,
    idempotency_key: IdempotencyKey = None,
) -> Response:
    """Each day is merged like a PUT; one invalid day rejects the whole batch."""
    answer = logs.put_days(session, principal, subject, payload, allocator, idempotency_key, rails)
    if isinstance(answer, Replay):
        return units_replay(answer, units.for_subject(subject), DayBatchResponse)
    return units_response(answer, units.for_subject(subject))


@router.get(
    "",
    summary="List logged days",
    response_model=Page[DayRead],
    responses={**CSV_RESPONSE, **problems(*AUTH, 404, 422)},
)
def list_days(
    subject: OwnedSubjectDep,
    principal: PrincipalDep,
    session: SessionDep,
    query: HistoryDep,
    units: UnitsDep,
) -> Response:
    """In date order, optionally within [from, to]; one page, or every day as CSV (an export,
    audited as ``export.csv``)."""
    if query.csv:
        every = logs.list_days(session, subject, query.from_date, query.to_date)
        exports.record_export(
            session, principal, subject, "export.csv", query.from_date, query.to_date,
            list="days",
        )  # fmt: skip
        return csv_response(every.items, DayRead, "days.csv", units.for_subject(subject))
    page = logs.list_days(
        session, subject, query.from_date, query.to_date, query.limit, query.offset
    )
    return units_response(page, units.for_subject(subject))
