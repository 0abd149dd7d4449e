"""`bodycomp demo`'s data: a clinician whose token works and a subject with simulated days."""

from __future__ import annotations

import uuid

from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from app.core.allocation import Allocator
from app.db import repository
from app.services.demo import create_demo
from tests.support import bearer


def test_demo_creates_a_subject_with_daily_logs_and_recommendations(
    client: TestClient, db_session: Session
) -> None:
    token, subject_id = create_demo(db_session, Allocator(), days=20)
    sid = uuid.UUID(subject_id)
    assert len(repository.list_days(db_session, sid)) == 20
    assert len(repository.list_estimates(db_session, sid)) == 21  # baseline to the advised day
    assert len(repository.list_measurements(db_session, sid)) == 1  # day 0 (day 90 is later)
    issued = {r.date for r in repository.list_recommendations(db_session, sid)}
    assert len(issued) == 20  # one per posted day, for the day after it
    listed = client.get("/v1/subjects", headers=bearer(token)).json()
    assert [s["id"] for s in listed["items"]] == [subject_id]
