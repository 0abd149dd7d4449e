"""The next day's recommendation and every issued version."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

from fastapi import APIRouter, Depends, Query

from app.deps import AllocatorDep, SessionDep, SubjectDep, get_principal
from app.schemas.common import IsoDate
from app.schemas.estimate import RecommendationRead, ReferencePoint
from app.schemas.problem import AUTH, problems
from app.services import recommending

router = APIRouter(
    prefix="/v1/subjects/{subject_id}",
    tags=["recommendations"],
    dependencies=[Depends(get_principal)],
)


@router.get(
    "/recommendation",
    summary="The recommendation for the day after the latest log",
    response_model=RecommendationRead,
    responses=problems(*AUTH, 404, 422),
)
def get_recommendation(
    subject: SubjectDep, session: SessionDep, allocator: AllocatorDep
) -> RecommendationRead:
    """The first read for a date issues and stores the record; later reads return it until a
    new log changes its inputs, which issues a new version. Issued records never change."""
    return recommending.current(session, subject, allocator)


@router.get(
    "/recommendations",
    summary="Every issued recommendation, all versions",
    response_model=list[RecommendationRead],
    responses=problems(*AUTH, 404, 422),
)
def list_recommendations(subject: SubjectDep, session: SessionDep) -> Sequence[RecommendationRead]:
    """In date and version order."""
    return recommending.list_recommendations(session, subject)


@router.get(
    "/reference",
    summary="The plan's reference trajectory per day",
    response_model=list[ReferencePoint],
    responses=problems(*AUTH, 404, 422),
)
def list_reference(
    subject: SubjectDep,
    session: SessionDep,
    from_: Annotated[IsoDate | None, Query(alias="from", description="First date")] = None,
    to: Annotated[IsoDate | None, Query(description="Last date")] = None,
) -> Sequence[ReferencePoint]:
    """The cubic reference of the current plan version (held at the target after its date),
    by default from the plan's start to its target date; ``day`` counts from the baseline."""
    return recommending.reference(session, subject, from_, to)
