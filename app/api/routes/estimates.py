"""Derived data per subject: the observer's daily estimates."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import Response

from app.api.listing import CSV_RESPONSE, FromDate, HistoryDep, ToDate, csv_response
from app.api.units import UnitsDep, units_response
from app.deps import PrincipalDep, SessionDep, SubjectDep, get_principal
from app.schemas.change import EstimateChangeRead
from app.schemas.common import Page
from app.schemas.estimate import EstimateRead
from app.schemas.problem import AUTH, problems
from app.services import changes, exports, recommending

router = APIRouter(
    prefix="/v1/subjects/{subject_id}/estimates",
    tags=["estimates"],
    dependencies=[Depends(get_principal)],
)


@router.get(
    "",
    summary="List the daily estimates of fat, lean and ECF",
    response_model=Page[EstimateRead],
    responses={**CSV_RESPONSE, **problems(*AUTH, 404, 422)},
)
def list_estimates(
    subject: SubjectDep,
    principal: PrincipalDep,
    session: SessionDep,
    query: HistoryDep,
    units: UnitsDep,
) -> Response:
    """One estimate per morning from the baseline to the day after the latest log, in date
    order; ``inputs_assumed`` marks mornings reached with inputs that were not logged. One
    page, or every estimate in [from, to] as CSV (an export, audited as ``export.csv``)."""
    if query.csv:
        every = recommending.list_estimates(session, subject, query.from_date, query.to_date)
        exports.record_export(
            session, principal, subject, "export.csv", query.from_date, query.to_date,
            list="estimates",
        )  # fmt: skip
        return csv_response(every.items, EstimateRead, "estimates.csv", units.for_subject(subject))
    page = recommending.list_estimates(
        session, subject, query.from_date, query.to_date, query.limit, query.offset
    )
    return units_response(page, units.for_subject(subject))


@router.get(
    "/change",
    summary="Estimated change in fat and lean between two mornings, and since baseline",
    response_model=EstimateChangeRead,
    responses=problems(*AUTH, 404, 409, 422),
)
def estimate_change(
    subject: SubjectDep,
    session: SessionDep,
    units: UnitsDep,
    from_: FromDate = None,
    to: ToDate = None,
) -> Response:
    """Between the served estimates of the mornings `from` and `to` (default: the baseline's
    and the latest), and from the baseline morning to `to`: each compartment's change with its
    90% interval (the two mornings' errors taken as independent: conservative), the least
    significant change (1.96 x the change's sd) and a verdict, `not_yet_detectable` below it."""
    answer = changes.estimate_change(session, subject, from_, to)
    return units_response(answer, units.for_subject(subject))
