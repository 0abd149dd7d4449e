"""Probes and the OpenAPI document."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from app.db.migrations import upgrade_head
from app.main import create_app
from app.settings import Settings
from tests.support import PROBLEM_JSON, assert_problem


def test_healthz(client: TestClient) -> None:
    response = client.get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok"}


def test_readyz_when_migrated(client: TestClient) -> None:
    response = client.get("/readyz")
    assert response.status_code == 200, response.text


def test_every_operation_documents_summary_tags_and_problems(client: TestClient) -> None:
    spec: dict[str, Any] = client.get("/openapi.json").json()
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            where = f"{method.upper()} {path}"
            assert operation.get("summary"), where
            assert operation.get("tags"), where
            assert "500" in operation["responses"], where
            for status, response in operation["responses"].items():
                if status.startswith(("4", "5")):
                    assert list(response["content"]) == [PROBLEM_JSON], where


def test_docs_work_offline(client: TestClient) -> None:
    page = client.get("/docs")
    assert page.status_code == 200
    assert "cdn." not in page.text
    assert client.get("/static-offline-docs/swagger-ui-bundle.js").status_code == 200


def test_readyz_reports_every_check(client: TestClient) -> None:
    body = client.get("/readyz").json()
    assert body["checks"] == {"database": "ok", "migrations": "ok", "write": "ok"}


def test_readyz_is_503_when_a_write_cannot_commit(tmp_path: Path) -> None:
    """Another process holds SQLite's write lock: the database answers, but no write can
    succeed, so the service is not ready, and the problem names the write check."""
    url = f"sqlite:///{tmp_path / 'ready.db'}"
    upgrade_head(url)
    app = create_app(Settings(database_url=url))
    with TestClient(app) as client:
        assert client.get("/readyz").status_code == 200  # the first connection: WAL
        other = sqlite3.connect(tmp_path / "ready.db", isolation_level=None)
        other.execute("BEGIN IMMEDIATE")
        try:
            started = time.monotonic()
            response = client.get("/readyz")
            elapsed = time.monotonic() - started
        finally:
            other.execute("ROLLBACK")
            other.close()
    body = assert_problem(response, 503, "/problems/not-ready")
    assert elapsed < 3.0
    assert body["checks"]["database"] == "ok"
    assert body["checks"]["write"] != "ok"


def test_readyz_is_503_when_the_schema_is_behind(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'behind.db'}"
    upgrade_head(url)
    with sqlite3.connect(tmp_path / "behind.db") as db:
        db.execute("UPDATE alembic_version SET version_num = 'older'")
    app = create_app(Settings(database_url=url))
    with TestClient(app) as client:
        body = assert_problem(client.get("/readyz"), 503, "/problems/not-ready")
    assert body["checks"]["migrations"] != "ok"
    assert "write" not in body["checks"]
