"""Responses a person can read: rounded numbers (never -0.0 or 1e-11 noise), 415 for a body
that is not JSON, malformed JSON placed by line and column, messages without pydantic's
prefixes, problem types that resolve to a page, and a root that points to the docs."""

from __future__ import annotations

import json
import re
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app import errors
from app.api.routes.pages import PROBLEM_PAGES
from app.core import errors as core_errors
from app.schemas.estimate import RecommendationRead
from app.schemas.forecast import ForecastResponse
from tests.support import assert_problem, bearer, error_locs

NOISY = {
    "date": "2026-05-03",
    "energy_intake_kcal": 3399.9999999987526,
    "activity_delta": 7.99e-11,
    "physical_activity_kcal": -1e-9,
    "reference_kg": 92.2712345,
    "output_kg": 92.17,
    "controller": "allocation_fl",
    "status": "ok",
    "active_bounds": [],
    "bounds": {
        "energy_intake_kcal": {"min": 2999.99999999, "max": 3444.25},
        "activity_delta": {"min": -0.0, "max": 7.0123456},
    },
    "residual_slope_kg_per_day": 2.2e-16,
    "issued_at": "2026-05-02T07:31:12Z",
}


def test_numbers_are_rounded_by_unit_where_they_are_serialised() -> None:
    body = json.loads(RecommendationRead.model_validate(NOISY).model_dump_json())
    assert body["energy_intake_kcal"] == 3400.0
    assert body["activity_delta"] == 0.0
    assert body["reference_kg"] == 92.271
    assert body["residual_slope_kg_per_day"] == 0.0
    assert body["bounds"]["energy_intake_kcal"] == {"min": 3000.0, "max": 3444.2}
    assert body["bounds"]["activity_delta"] == {"min": 0.0, "max": 7.012}
    text = RecommendationRead.model_validate(NOISY).model_dump_json()
    assert "-0.0" not in text
    assert "e-" not in text


def test_forecast_series_are_rounded() -> None:
    response = ForecastResponse(
        day=[0, 1], weight_kg=[100.0, 99.7891234], fat_mass_kg=[30.0, 29.94449],
        lean_mass_kg=[45.0, 44.99], ecf_kg=[25.0, 24.8600001],
    )  # fmt: skip
    assert response.model_dump(mode="json")["weight_kg"] == [100.0, 99.789]
    assert response.model_dump(mode="json")["ecf_kg"] == [25.0, 24.86]


def test_estimates_served_have_at_most_three_decimals(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    day = (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=1)).isoformat()
    put = client.put(
        f"/v1/subjects/{subject['id']}/days/{day}",
        json={"weight_kg": 99.71, "energy_intake_kcal": 3123.4},
        headers=bearer(clinician_token),
    )
    assert put.status_code == 200
    rec = put.json()["recommendation"]
    assert round(rec["energy_intake_kcal"], 1) == rec["energy_intake_kcal"]
    for e in client.get(
        f"/v1/subjects/{subject['id']}/estimates", headers=bearer(clinician_token)
    ).json()["items"]:
        for name in ("fat_mass_kg", "lean_mass_kg", "ecf_kg", "weight_kg"):
            assert round(e[name], 3) == e[name], (name, e[name])


def _day_url(subject: dict[str, Any]) -> str:
    day = (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=1)).isoformat()
    return f"/v1/subjects/{subject['id']}/days/{day}"


def test_a_form_encoded_body_is_415(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    response = client.put(
        _day_url(subject), data={"weight_kg": "99.0"}, headers=bearer(clinician_token)
    )
    body = assert_problem(response, 415, "/problems/unsupported-media-type")
    assert "application/x-www-form-urlencoded" in body["detail"]


def test_malformed_json_says_where_in_words(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    response = client.put(
        _day_url(subject),
        content='{\n  "weight_kg": 99.0,\n  "note": oops\n}',
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert error_locs(body) == [["body"]]
    assert "line 3, column 11" in body["errors"][0]["msg"]
    assert "JSON decode error" not in body["detail"]


def test_messages_carry_no_pydantic_prefix(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    response = client.put(
        _day_url(subject),
        json={"activity_delta": 2.0, "physical_activity_kcal": 100.0},
        headers=bearer(clinician_token),
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert body["errors"][0]["msg"] == "give activity_delta or physical_activity_kcal, not both"
    assert "Value error" not in body["detail"]


def _problem_types() -> set[str]:
    found: set[str] = set()
    stack: list[type[errors.AppError]] = [errors.AppError]
    while stack:
        cls = stack.pop()
        found.add(cls.type)
        stack.extend(cls.__subclasses__())
    found |= {t for t, _, _ in errors.CORE_PROBLEMS.values()}
    found |= {t for t, _ in errors.HTTP_PROBLEMS.values()}
    found.add("/problems/http-error")
    assert core_errors.CoreError in errors.CORE_PROBLEMS
    return found


def test_every_problem_type_is_a_page(client: TestClient) -> None:
    types = _problem_types()
    assert {t.removeprefix("/problems/") for t in types} <= set(PROBLEM_PAGES)
    for type_ in types:
        page = client.get(type_)
        assert page.status_code == 200, type_
        assert page.headers["content-type"].startswith("text/html")
        assert re.search(r"<h1>[^<]+</h1>", page.text)
    assert_problem(client.get("/problems/no-such-thing"), 404, "/problems/not-found")


@pytest.mark.parametrize("accept", ["application/json", "text/html"])
def test_root_points_to_the_docs_and_the_dashboard(client: TestClient, accept: str) -> None:
    response = client.get("/", headers={"Accept": accept}, follow_redirects=False)
    assert response.status_code == 307
    assert response.headers["location"] == "/docs"
    assert response.json()["dashboard"] == "/dashboard/"
