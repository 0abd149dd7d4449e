"""Derived data per subject: the observer's daily estimates."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

from fastapi import APIRouter, Depends, Query

from app.deps import SessionDep, SubjectDep, get_principal
from app.schemas.common import IsoDate
from app.schemas.estimate import EstimateRead
from app.schemas.problem import AUTH, problems
from app.services import recommending

router = APIRouter(
    prefix="/v1/subjects/{subject_id}/estimates",
    tags=["estimates"],
    dependencies=[Depends(get_principal)],
)


@router.get(
    "",
    summary="List the daily estimates of fat, lean and ECF",
    response_model=list[EstimateRead],
    responses=problems(*AUTH, 404, 422),
)
def list_estimates(
    subject: SubjectDep,
    session: SessionDep,
    from_: Annotated[IsoDate | None, Query(alias="from", description="First date")] = None,
    to: Annotated[IsoDate | None, Query(description="Last date")] = None,
) -> Sequence[EstimateRead]:
    """One estimate per morning from the baseline to the day after the latest log, in date
    order; ``inputs_assumed`` marks mornings reached with inputs that were not logged."""
    return recommending.list_estimates(session, subject, from_, to)
