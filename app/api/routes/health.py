"""Liveness and readiness probes (no authentication)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel
from sqlalchemy.exc import SQLAlchemyError

from app.db import migrations
from app.deps import SessionDep, SessionRoute
from app.errors import NotReady
from app.schemas.problem import problems

router = APIRouter(route_class=SessionRoute, tags=["health"])


class Health(BaseModel):
    status: Literal["ok"] = "ok"


@router.get("/healthz", summary="The process is up", responses=problems())
def healthz() -> Health:
    """Answers as long as the process serves requests."""
    return Health()


@router.get("/readyz", summary="The database is reachable and migrated", responses=problems(503))
def readyz(request: Request, session: SessionDep) -> Health:
    """503 unless the database answers and its schema is at the latest migration."""
    try:
        current = migrations.current_revisions(session.connection())
    except SQLAlchemyError as exc:
        raise NotReady("The database is unreachable.") from exc
    if current != request.app.state.migration_heads:
        raise NotReady("The database schema is not at the latest migration.")
    return Health()
