"""Which requests open a write transaction (BEGIN IMMEDIATE on SQLite): every non-GET, and
GET endpoints marked ``@writes``; plain reads stay deferred so they never block writers."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from app.db.migrations import upgrade_head
from app.db.session import IMMEDIATE
from app.deps import SessionDep, writes
from app.main import create_app
from app.settings import Settings


@pytest.fixture(scope="module")
def probe_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    url = f"sqlite:///{tmp_path_factory.mktemp('tx') / 'tx.db'}"
    upgrade_head(url)
    app = create_app(Settings(database_url=url))

    def mode(session: SessionDep) -> dict[str, bool]:
        options = session.connection().get_execution_options()
        return {"immediate": bool(options.get(IMMEDIATE, False))}

    @writes
    def marked(session: SessionDep) -> dict[str, bool]:
        return mode(session)

    app.get("/probe/read")(mode)
    app.get("/probe/marked")(marked)
    app.post("/probe/write")(mode)
    with TestClient(app) as client:
        yield client


@pytest.mark.parametrize(
    ("method", "path", "immediate"),
    [("GET", "/probe/read", False), ("GET", "/probe/marked", True), ("POST", "/probe/write", True)],
)
def test_write_transactions(
    probe_client: TestClient, method: str, path: str, immediate: bool
) -> None:
    response = probe_client.request(method, path)
    assert response.status_code == 200, response.text
    assert response.json() == {"immediate": immediate}
