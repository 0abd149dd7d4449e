"""Liveness and readiness probes (no authentication)."""

from __future__ import annotations

from typing import Literal

import anyio
from fastapi import APIRouter, Request
from pydantic import BaseModel, Field

from app.errors import NotReady
from app.schemas.problem import problems
from app.services import readiness

router = APIRouter(tags=["health"])
READY_TIMEOUT_S = 2.5


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Ready(Health):
    checks: dict[str, str] = Field(
        description="Each check (database, migrations, write) and its outcome",
        examples=[{"database": "ok", "migrations": "ok", "write": "ok"}],
    )


@router.get("/healthz", summary="The process is up", responses=problems())
def healthz() -> Health:
    """Answers as long as the process serves requests."""
    return Health()


@router.get(
    "/readyz",
    summary="The database is reachable, migrated and takes a write",
    responses=problems(503),
)
async def readyz(request: Request) -> Ready:
    """503 unless the database answers, its schema is at the latest migration and a write
    commits, all within 2.5 s; the problem's ``checks`` say which check failed."""
    state = request.app.state
    checks: dict[str, str] = {}
    with anyio.move_on_after(READY_TIMEOUT_S):
        # abandoned on timeout: a thread stuck on a silent database must not hold the answer
        await anyio.to_thread.run_sync(
            readiness.check,
            state.sessionmaker,
            state.migration_heads,
            checks,
            abandon_on_cancel=True,
        )
    checks = dict(checks)  # what the check got through; the first missing one is the hung one
    if checks.get(readiness.CHECKS[-1]) is None and all(v == "ok" for v in checks.values()):
        pending = next(name for name in readiness.CHECKS if name not in checks)
        checks[pending] = f"no answer within {READY_TIMEOUT_S:g} s"
    failed = [name for name, outcome in checks.items() if outcome != "ok"]
    if failed:
        raise NotReady(f"Check {failed[0]!r} failed: {checks[failed[0]]}.", checks=checks)
    return Ready(checks=checks)
