"""Bad input (issue 4, item 4): one catalogue over every route that takes a body or a date.

Each case must answer 422 ``/problems/validation-error`` naming the field in ``errors`` and
store nothing: every table's row count (audit and idempotency keys included) is unchanged.
Bodies over the limit get 413; the subject list caps its page size.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from datetime import date, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app import limits
from app.db import models
from app.db.migrations import upgrade_head
from app.db.session import build_engine, build_sessionmaker
from app.main import create_app
from app.services import auth
from app.settings import Settings
from tests.reliability.bad_inputs import CASES, Bad
from tests.support import PROBLEM_JSON, assert_problem, bearer, error_locs, subject_payload, today

TABLES = (
    models.Principal,
    models.ApiToken,
    models.Subject,
    models.Plan,
    models.DayLog,
    models.Measurement,
    models.Estimate,
    models.Recommendation,
    models.IdempotencyKey,
    models.AuditEntry,
)
ALL_CASES = [pytest.param(c, id=c.name) for c in CASES]
RAW_TOKEN = re.compile(r'"__([A-Za-z0-9.+-]+)__"')  # "__NaN__" in a JSON body -> NaN


def _counts(db_session: Session) -> dict[str, int]:
    return {
        model.__tablename__: db_session.scalar(select(func.count()).select_from(model)) or 0
        for model in TABLES
    }


def _fill(text: str, dates: dict[str, str]) -> str:
    for name, value in dates.items():
        text = text.replace("{" + name + "}", value)
    return text


def _merged_subject(changes: dict[str, Any]) -> dict[str, Any]:
    """A valid subject with ``changes`` merged one level down."""
    payload = subject_payload()
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(payload.get(key), dict):
            payload[key] = {**payload[key], **value}
        else:
            payload[key] = value
    return payload


def _request(case: Bad, subject: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The URL and httpx arguments of ``case`` for ``subject``."""
    baseline = date.fromisoformat(subject["baseline"]["date"])
    dates = {f"d{k}": (baseline + timedelta(days=k)).isoformat() for k in range(3)}
    dates["before"] = (baseline - timedelta(days=1)).isoformat()
    dates["ahead"] = (today() + timedelta(days=2)).isoformat()
    dates["cap"] = (baseline + timedelta(days=limits.MAX_HISTORY_DAYS + 1)).isoformat()
    path = case.path if case.path.startswith("/v1/") else f"/v1/subjects/{subject['id']}{case.path}"
    body = case.body
    if body is None:
        return _fill(path, dates), {}
    if case.path == "/v1/subjects" and isinstance(body, dict):
        body = _merged_subject(body)
    if not isinstance(body, bytes):
        body = RAW_TOKEN.sub(r"\1", json.dumps(body)).encode()
    content = _fill(body.decode("latin-1"), dates).encode("latin-1")
    return _fill(path, dates), {"content": content, "headers": {"Content-Type": "application/json"}}


@pytest.mark.parametrize("case", ALL_CASES)
def test_bad_input_is_422_naming_the_field_and_stores_nothing(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    db_session: Session,
    case: Bad,
) -> None:
    path, kwargs = _request(case, subject)
    before = _counts(db_session)
    headers = {**bearer(clinician_token), **kwargs.pop("headers", {})}
    if case.method == "PATCH":  # a plan change needs the current ETag (else 428, decision 0020)
        headers["If-Match"] = client.get(path, headers=bearer(clinician_token)).headers["etag"]
    response = client.request(case.method, path, headers=headers, **kwargs)
    body = assert_problem(response, 422, "/problems/validation-error")
    locs = [tuple(loc) for loc in error_locs(body)]
    assert any(loc[: len(case.loc)] == case.loc for loc in locs), (case.loc, locs)
    assert "NaN" not in body["detail"]
    assert "Infinity" not in body["detail"]
    assert _counts(db_session) == before


def test_the_catalogue_covers_every_kind_the_issue_names() -> None:
    names = " ".join(c.name for c in CASES)
    kinds = "NaN Infinity 1e309 string date-number zero negative 19.99 400.01 fat-above-weight"
    kinds += " intake-negative 15000.1 before-baseline two-days-ahead jump unknown empty"
    kinds += " nul surrogate 1899-12-31 9999-12-31 past-the-cap 3651 730.5 731"
    for kind in kinds.split():
        assert kind in names, kind
    assert len(CASES) >= 100


# 413 and page sizes


@pytest.mark.parametrize("where", ["put-day", "batch", "subject"])
def test_a_body_over_the_limit_is_413_and_stores_nothing(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    db_session: Session,
    where: str,
) -> None:
    day = subject["baseline"]["date"]
    sid = subject["id"]
    big = "x" * (1024 * 1024)
    requests = {
        "put-day": ("PUT", f"/v1/subjects/{sid}/days/{day}", {"note": big}),
        "batch": (
            "POST",
            f"/v1/subjects/{sid}/days",
            {"days": [{"date": day, "weight_kg": 99.0, "note": "n" * 400}] * 3000},
        ),
        "subject": ("POST", "/v1/subjects", {**subject_payload(), "external_id": big}),
    }
    method, path, body = requests[where]
    before = _counts(db_session)
    response = client.request(method, path, json=body, headers=bearer(clinician_token))
    assert_problem(response, 413, "/problems/payload-too-large")
    assert response.headers["content-type"].startswith(PROBLEM_JSON)
    assert _counts(db_session) == before


def test_a_body_just_under_the_limit_is_read(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    padding = " " * (1024 * 1024 - 200)
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{subject['baseline']['date']}",
        content=('{"weight_kg": 99.5' + padding + "}").encode(),
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    assert response.status_code == 200, response.text


@pytest.fixture
def small_pages(tmp_path: Path) -> Iterator[tuple[TestClient, str]]:
    """An app whose page size setting (2) is below the route's own cap (100)."""
    url = f"sqlite:///{tmp_path / 'pages.db'}"
    upgrade_head(url)
    engine = build_engine(url)
    with build_sessionmaker(engine)() as session:
        _, token = auth.create_token(session, "clinician", "dr-pages")
    engine.dispose()
    with TestClient(create_app(Settings(database_url=url, page_size_max=2))) as client:
        yield client, token


def test_the_page_size_is_capped_by_the_setting(small_pages: tuple[TestClient, str]) -> None:
    client, token = small_pages
    for _ in range(3):
        created = client.post("/v1/subjects", json=subject_payload(), headers=bearer(token))
        assert created.status_code == 201
    page = client.get("/v1/subjects?limit=50", headers=bearer(token)).json()
    assert page["limit"] == 2
    assert len(page["items"]) == 2
    assert page["total"] == 3
    rest = client.get("/v1/subjects?limit=50&offset=2", headers=bearer(token)).json()
    assert len(rest["items"]) == 1


@pytest.mark.parametrize(
    "query",
    ["limit=101", "limit=0", "limit=-1", "offset=-1", "limit=1.5", "limit=abc", "offset=10000001"],
)
def test_page_parameters_out_of_range_are_422(
    client: TestClient, clinician_token: str, query: str
) -> None:
    response = client.get(f"/v1/subjects?{query}", headers=bearer(clinician_token))
    body = assert_problem(response, 422, "/problems/validation-error")
    assert error_locs(body)[0][0] == "query"


@pytest.mark.parametrize("query", ["from=0", "to=20260101", "from=2026-13-01", "to=yesterday"])
@pytest.mark.parametrize("listing", ["days", "estimates"])
def test_list_filters_take_iso_dates_only(
    client: TestClient, clinician_token: str, subject: dict[str, Any], listing: str, query: str
) -> None:
    response = client.get(
        f"/v1/subjects/{subject['id']}/{listing}?{query}", headers=bearer(clinician_token)
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert error_locs(body)[0][0] == "query"
