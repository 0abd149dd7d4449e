"""Fixtures of the write-slot tests (decisions 0012 and 0013)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db.migrations import upgrade_head
from app.main import create_app
from app.services import auth
from app.settings import Settings


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[TestClient, str, Path]]:
    """The app on a SQLite file (its own get_session, no test override), a clinician's
    token and the database file."""
    db = tmp_path / "phase.db"
    upgrade_head(f"sqlite:///{db}")
    app = create_app(Settings(database_url=f"sqlite:///{db}"))
    with TestClient(app) as client:
        with app.state.sessionmaker(bind=app.state.engine) as session:
            _, token = auth.create_token(session, "clinician", "phase")
        yield client, token, db
