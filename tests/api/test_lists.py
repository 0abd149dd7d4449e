"""Every list is one page ({items, total, limit, offset}, at most 1000 items); days, estimates,
recommendations and the reference also come as CSV, every item in [from, to]."""

from __future__ import annotations

import csv
import io
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api.listing import HISTORY_PAGE_MAX
from tests.support import assert_problem, bearer, error_locs

LISTS = ["days", "measurements", "estimates", "recommendations", "reference"]
CSV_LISTS = ["days", "estimates", "recommendations", "reference"]


def _day(subject: dict[str, Any], offset: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


@pytest.fixture
def logged(client: TestClient, subject: dict[str, Any], clinician_token: str) -> dict[str, Any]:
    """The subject with five logged days (one with a note), a DXA result and a recommendation."""
    days = [
        {"date": _day(subject, k), "weight_kg": 100 - 0.1 * k, "energy_intake_kcal": 3300.0}
        for k in range(1, 6)
    ]
    days[2]["note"] = 'scale "B", new batteries'
    url = f"/v1/subjects/{subject['id']}"
    assert client.post(
        f"{url}/days", json={"days": days}, headers=bearer(clinician_token)
    ).is_success
    dxa = {"date": _day(subject, 3), "method": "dxa", "fat_mass_kg": 29.6}
    assert client.post(f"{url}/measurements", json=dxa, headers=bearer(clinician_token)).is_success
    assert client.get(f"{url}/recommendation", headers=bearer(clinician_token)).is_success
    return subject


@pytest.mark.parametrize("name", LISTS)
def test_every_list_is_a_page(
    client: TestClient, logged: dict[str, Any], clinician_token: str, name: str
) -> None:
    url = f"/v1/subjects/{logged['id']}/{name}"
    whole = client.get(url, params={"limit": HISTORY_PAGE_MAX}, headers=bearer(clinician_token))
    assert whole.status_code == 200, whole.text
    body = whole.json()
    assert set(body) == {"items", "total", "limit", "offset"}
    assert body["total"] == len(body["items"]) >= 1
    page = client.get(url, params={"limit": 1, "offset": 1}, headers=bearer(clinician_token))
    assert page.json()["items"] == body["items"][1:2]
    assert page.json()["total"] == body["total"]
    too_big = client.get(
        url, params={"limit": HISTORY_PAGE_MAX + 1}, headers=bearer(clinician_token)
    )
    assert error_locs(assert_problem(too_big, 422, "/problems/validation-error")) == [
        ["query", "limit"]
    ]


def test_estimates_are_paged_in_date_order(
    client: TestClient, logged: dict[str, Any], clinician_token: str
) -> None:
    url = f"/v1/subjects/{logged['id']}/estimates"
    first = client.get(url, params={"limit": 4}, headers=bearer(clinician_token)).json()
    rest = client.get(url, params={"limit": 4, "offset": 4}, headers=bearer(clinician_token))
    dates = [e["date"] for e in first["items"] + rest.json()["items"]]
    assert dates == [_day(logged, k) for k in range(first["total"])]
    assert first["limit"] == 4


@pytest.mark.parametrize("name", CSV_LISTS)
def test_csv_holds_every_item_with_a_header(
    client: TestClient, logged: dict[str, Any], clinician_token: str, name: str
) -> None:
    url = f"/v1/subjects/{logged['id']}/{name}"
    as_json = client.get(
        url, params={"limit": HISTORY_PAGE_MAX}, headers=bearer(clinician_token)
    ).json()
    for response in (
        client.get(url, params={"format": "csv", "limit": 1}, headers=bearer(clinician_token)),
        client.get(url, headers={**bearer(clinician_token), "Accept": "text/csv"}),
    ):
        assert response.status_code == 200, response.text
        assert response.headers["content-type"].startswith("text/csv")
        assert f'filename="{name}.csv"' in response.headers["content-disposition"]
        rows = list(csv.DictReader(io.StringIO(response.text)))
        assert len(rows) == as_json["total"]  # not paged
        first = as_json["items"][0]
        assert rows[0]["date"] == first["date"]


def test_csv_flattens_nested_fields_and_quotes_text(
    client: TestClient, logged: dict[str, Any], clinician_token: str
) -> None:
    base = f"/v1/subjects/{logged['id']}"
    recs = client.get(f"{base}/recommendations?format=csv", headers=bearer(clinician_token))
    row = next(csv.DictReader(io.StringIO(recs.text)))
    assert float(row["bounds_activity_delta_min"]) >= 0
    assert row["status"] in ("ok", "saturated", "insufficient_data")
    days = client.get(f"{base}/days?format=csv", headers=bearer(clinician_token))
    notes = [r["note"] for r in csv.DictReader(io.StringIO(days.text))]
    assert notes == ["", "", 'scale "B", new batteries', "", ""]
    assert float(next(csv.DictReader(io.StringIO(days.text)))["weight_kg"]) == 99.9


def test_format_json_wins_over_accept(
    client: TestClient, logged: dict[str, Any], clinician_token: str
) -> None:
    response = client.get(
        f"/v1/subjects/{logged['id']}/days?format=json",
        headers={**bearer(clinician_token), "Accept": "text/csv"},
    )
    assert response.headers["content-type"].startswith("application/json")
    assert response.json()["total"] == 5
