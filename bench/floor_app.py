"""The floor: the least an idiomatic FastAPI + SQLAlchemy 2 service does for one authenticated
day write, to measure the product against (``bench/http_load.py``).

    PUT /floor/subjects/{subject_id}/days/{day}   {"weight_kg": ..., ...}   -> {"date", "weight_kg"}

The bearer token is hashed and looked up with its principal, the subject's owner is checked,
the day is upserted and committed, and a small JSON answer goes back. It runs on the product's
database (its tables, and the engine with its SQLite pragmas), with SQLite's writers queued on
one lock in the process and beginning ``BEGIN IMMEDIATE``, under the same worker counts. It
uses nothing else of the product's, so it stays a fixed floor while the product changes. Nothing else of the product: no estimate, no recommendation, no
audit row, no problem documents.

    DATABASE_URL=... uvicorn floor_app:create_app --factory --app-dir bench
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import threading
import uuid
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager, nullcontext
from datetime import UTC, date, datetime
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Header, HTTPException, Request
from pydantic import BaseModel, ConfigDict
from sqlalchemy import select
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import ApiToken, DayLog, Principal, Subject
from app.db.session import IMMEDIATE, build_engine

POOL = 16


class DayIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    weight_kg: float | None = None
    energy_intake_kcal: float | None = None
    activity_delta: float | None = None


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    engine = build_engine(os.environ["DATABASE_URL"], pool_size=POOL, max_overflow=0)
    # sessions open at once, as many as connections: with sync dependencies, a request holding
    # a connection waits for a thread while every thread waits for a connection, and 64
    # clients deadlock the pool (the known remedy: admit sessions in the event loop)
    app.state.slots = asyncio.Semaphore(POOL)
    app.state.sessionmaker = sessionmaker(bind=engine, expire_on_commit=False)
    app.state.writer = threading.Lock() if engine.dialect.name == "sqlite" else nullcontext()
    yield
    engine.dispose()


def create_app() -> FastAPI:
    app = FastAPI(lifespan=lifespan)
    app.put("/floor/subjects/{subject_id}/days/{day}")(put_day)
    return app


async def session_dep(request: Request) -> AsyncIterator[Session]:
    async with request.app.state.slots:
        with request.app.state.sessionmaker() as session:
            yield session


SessionDep = Annotated[Session, Depends(session_dep)]


def principal_dep(session: SessionDep, authorization: Annotated[str, Header()]) -> Principal:
    scheme, _, secret = authorization.partition(" ")
    if scheme.lower() != "bearer" or not secret:
        raise HTTPException(401, "bearer token required")
    digest = hashlib.sha256(secret.encode()).hexdigest()
    row = session.execute(
        select(ApiToken, Principal)
        .join(Principal, ApiToken.principal_id == Principal.id)
        .where(ApiToken.token_hash == digest)
    ).first()
    now = datetime.now(UTC)
    if row is None or row[0].revoked_at is not None:
        raise HTTPException(401, "invalid token")
    if row[0].expires_at is not None and row[0].expires_at <= now:
        raise HTTPException(401, "expired token")
    return row[1]


PrincipalDep = Annotated[Principal, Depends(principal_dep)]


def put_day(
    request: Request,
    subject_id: uuid.UUID,
    day: date,
    body: DayIn,
    session: SessionDep,
    principal: PrincipalDep,
) -> dict[str, Any]:
    subject = session.get(Subject, subject_id)
    if subject is None or subject.owner_id != principal.id or subject.deleted_at is not None:
        raise HTTPException(404, "no such subject")
    values = {
        "subject_id": subject_id,
        "date": day,
        **body.model_dump(),
        "updated_at": datetime.now(UTC),
    }
    session.commit()  # the read transaction
    with request.app.state.writer:
        session.connection(execution_options={IMMEDIATE: True})
        insert = pg_insert if session.get_bind().dialect.name == "postgresql" else sqlite_insert
        stmt = insert(DayLog).values(values)
        changed = {k: stmt.excluded[k] for k in values if k not in ("subject_id", "date")}
        upsert = stmt.on_conflict_do_update(index_elements=["subject_id", "date"], set_=changed)
        session.execute(upsert)
        session.commit()
    return {"date": day.isoformat(), "weight_kg": body.weight_kg}
