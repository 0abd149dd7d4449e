"""The next day's recommendation and every issued version."""

from __future__ import annotations

from collections.abc import Sequence

from fastapi import APIRouter, Depends

from app.deps import AllocatorDep, SessionDep, SubjectDep, get_principal, writes
from app.schemas.estimate import RecommendationRead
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
@writes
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
