"""The next day's recommendation and every issued version."""

from __future__ import annotations

from datetime import date
from typing import Annotated

from fastapi import APIRouter, Depends, Query
from fastapi.responses import Response

from app.api.listing import CSV_RESPONSE, HistoryDep, csv_response, page_of
from app.api.units import UnitsDep, units_response
from app.deps import AllocatorDep, PrincipalDep, RailsDep, SessionDep, SubjectDep, get_principal
from app.schemas.common import Page
from app.schemas.estimate import RecommendationRead, ReferencePoint
from app.schemas.problem import AUTH, problems
from app.services import exports, recommending

router = APIRouter(
    prefix="/v1/subjects/{subject_id}",
    tags=["recommendations"],
    dependencies=[Depends(get_principal)],
)


@router.get(
    "/recommendation",
    summary="The recommendation for a day: by default the day after the latest log",
    response_model=RecommendationRead,
    responses=problems(*AUTH, 404, 422),
)
def get_recommendation(
    subject: SubjectDep,
    session: SessionDep,
    allocator: AllocatorDep,
    rails: RailsDep,
    units: UnitsDep,
    on: Annotated[
        date | None,
        Query(
            alias="date",
            description="The day the advice is for: the client's today (at most tomorrow, server "
            "UTC). Default: the day after the latest log. Earlier than that is a 422; later, the "
            "days between count as "
            "unlogged, and more than the gap limit (APP_STALE_LOG_DAYS, 7) after the latest "
            "log the advice holds what was last told, with status `stale`.",
        ),
    ] = None,
) -> Response:
    """The first read for a date issues and stores the record; later reads return it until a
    new log changes its inputs, which issues a new version. Issued records never change. A
    phone asks with its own date, so advice after a break is dated the day it is for."""
    advice = recommending.current(session, subject, allocator, on, rails)
    return units_response(advice, units.for_subject(subject))


@router.get(
    "/recommendations",
    summary="Every issued recommendation, all versions",
    response_model=Page[RecommendationRead],
    responses={**CSV_RESPONSE, **problems(*AUTH, 404, 422)},
)
def list_recommendations(
    subject: SubjectDep,
    principal: PrincipalDep,
    session: SessionDep,
    query: HistoryDep,
    units: UnitsDep,
) -> Response:
    """In date and version order; one page, or every record in [from, to] as CSV (an export,
    audited as ``export.csv``)."""
    if query.csv:
        every = recommending.list_recommendations(session, subject, query.from_date, query.to_date)
        exports.record_export(
            session, principal, subject, "export.csv", query.from_date, query.to_date,
            list="recommendations",
        )  # fmt: skip
        return csv_response(
            every.items, RecommendationRead, "recommendations.csv", units.for_subject(subject)
        )
    page = recommending.list_recommendations(
        session, subject, query.from_date, query.to_date, query.limit, query.offset
    )
    return units_response(page, units.for_subject(subject))


@router.get(
    "/reference",
    summary="The plan's reference trajectory per day",
    response_model=Page[ReferencePoint],
    responses={**CSV_RESPONSE, **problems(*AUTH, 404, 422)},
)
def list_reference(
    subject: SubjectDep, session: SessionDep, query: HistoryDep, units: UnitsDep
) -> Response:
    """The cubic reference of the current plan version (held at the target after its date),
    by default from the plan's start to its target date; ``day`` counts from the baseline.
    One page, or every point as CSV."""
    points = recommending.reference(session, subject, query.from_date, query.to_date)
    if query.csv:
        return csv_response(points, ReferencePoint, "reference.csv", units.for_subject(subject))
    return units_response(page_of(points, query.limit, query.offset), units.for_subject(subject))
