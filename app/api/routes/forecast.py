"""Forecasts: stateless from a baseline, or from a stored subject's latest estimate."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import Response

from app.api.units import UnitsDep, units_response
from app.deps import COMPUTE_TURN, AllocatorDep, LeaseDep, OwnedSubjectDep, RailsDep, get_principal
from app.schemas.forecast import (
    ForecastRequest,
    ForecastResponse,
    SubjectForecastRequest,
    SubjectForecastResponse,
)
from app.schemas.problem import AUTH, BODY, problems
from app.services import forecasting, recommending

# the compute turn first: a forecast waits for it before it takes a database session, and it
# gives the session back before it computes (every one is CPU-bound for up to seconds)
router = APIRouter(tags=["forecast"], dependencies=[COMPUTE_TURN, Depends(get_principal)])


@router.post(
    "/v1/forecast",
    summary="Forecast a body under an intake/activity schedule (nothing stored)",
    response_model=ForecastResponse,
    responses=problems(401, *BODY, 503),
)
def post_forecast(payload: ForecastRequest, lease: LeaseDep, units: UnitsDep) -> Response:
    """Simulates the three-compartment model (or, with ``model: "hall"``, Hall's adult model)
    from the baseline for ``days`` days; the response has ``days + 1`` entries per series (day 0
    is the baseline). 503 with ``Retry-After`` when the server's compute slots stay busy past
    a short wait (forecasts are computed a few at a time per process)."""
    lease.give_back()  # the caller is known: nothing more to read
    return units_response(forecasting.forecast(payload), units.resolve())


@router.post(
    "/v1/subjects/{subject_id}/forecast",
    summary="Forecast a subject from its latest estimate",
    response_model=SubjectForecastResponse,
    responses=problems(*AUTH, 404, *BODY, 503),
)
def post_subject_forecast(
    payload: SubjectForecastRequest,
    subject: OwnedSubjectDep,
    lease: LeaseDep,
    allocator: AllocatorDep,
    rails: RailsDep,
    units: UnitsDep,
) -> Response:
    """Under ``schedule`` when given, else under the plan's controller (the subject assumed to
    follow every recommendation), on the paper's model or, with ``model: "hall"``, on Hall's
    adult model built from the subject's sex, birth date and height. Nothing is stored. 503
    with ``Retry-After`` when the server's compute slots stay busy past a short wait."""
    inputs = recommending.read_forecast(lease.session, subject, payload)
    shown = units.for_subject(subject)
    lease.give_back()
    return units_response(recommending.compute_forecast(inputs, allocator, rails), shown)
