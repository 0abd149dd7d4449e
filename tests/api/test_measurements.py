"""DXA results: stored once per date, idempotent by key, checked against the body weight."""

from __future__ import annotations

from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select, text
from sqlalchemy.orm import Session

from app.db.models import Measurement, Principal
from app.services.idempotency import _lock_id
from tests.support import assert_problem, bearer, error_locs, today


def _dxa(subject: dict[str, Any], offset: int = 10, **changes: Any) -> dict[str, Any]:
    day = date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)
    return {
        "date": day.isoformat(),
        "method": "dxa",
        "fat_mass_kg": 29.0,
        "lean_mass_kg": 45.5,
        **changes,
    }


def _url(subject: dict[str, Any]) -> str:
    return f"/v1/subjects/{subject['id']}/measurements"


def _rows(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(Measurement)) or 0)


def test_post_stores_and_get_lists(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    created = client.post(_url(subject), json=_dxa(subject), headers=bearer(clinician_token))
    assert created.status_code == 201, created.text
    assert created.headers["location"].endswith(created.json()["id"])
    listed = client.get(_url(subject), headers=bearer(clinician_token)).json()["items"]
    assert [m["id"] for m in listed] == [created.json()["id"]]


def test_device_posts_a_measurement(
    client: TestClient, subject: dict[str, Any], device_token: str
) -> None:
    response = client.post(
        _url(subject), json=_dxa(subject, lean_mass_kg=None), headers=bearer(device_token)
    )
    assert response.status_code == 201, response.text
    assert response.json()["lean_mass_kg"] is None


def test_same_key_same_body_stores_one_row(
    client: TestClient, subject: dict[str, Any], device_token: str, db_session: Session
) -> None:
    headers = {**bearer(device_token), "Idempotency-Key": "dxa-90"}
    first = client.post(_url(subject), json=_dxa(subject), headers=headers)
    again = client.post(_url(subject), json=_dxa(subject), headers=headers)
    assert first.status_code == again.status_code == 201
    assert again.json() == first.json()
    assert _rows(db_session) == 1


def test_same_key_other_body_is_422(
    client: TestClient, subject: dict[str, Any], device_token: str, db_session: Session
) -> None:
    headers = {**bearer(device_token), "Idempotency-Key": "dxa-91"}
    client.post(_url(subject), json=_dxa(subject), headers=headers)
    other = client.post(_url(subject), json=_dxa(subject, fat_mass_kg=28.0), headers=headers)
    assert_problem(other, 422, "/problems/idempotency-key-reused")
    assert _rows(db_session) == 1


def test_keys_are_scoped_to_the_caller(
    client: TestClient, subject: dict[str, Any], device_token: str, clinician_token: str
) -> None:
    key = {"Idempotency-Key": "shared-key"}
    client.post(_url(subject), json=_dxa(subject, 10), headers={**bearer(device_token), **key})
    response = client.post(
        _url(subject), json=_dxa(subject, 11), headers={**bearer(clinician_token), **key}
    )
    assert response.status_code == 201, response.text


def test_second_result_for_a_date_is_409(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    client.post(_url(subject), json=_dxa(subject), headers=bearer(clinician_token))
    again = client.post(
        _url(subject), json=_dxa(subject, fat_mass_kg=28.0), headers=bearer(clinician_token)
    )
    assert_problem(again, 409, "/problems/conflict")
    assert _rows(db_session) == 1


@pytest.mark.parametrize(
    ("change", "loc"),
    [
        ({"fat_mass_kg": 101.0, "lean_mass_kg": None}, ["body", "fat_mass_kg"]),
        ({"fat_mass_kg": 40.0, "lean_mass_kg": 70.0}, ["body", "lean_mass_kg"]),
        ({"fat_mass_kg": "29"}, ["body", "fat_mass_kg"]),
        ({"fat_mass_kg": -1.0}, ["body", "fat_mass_kg"]),
        ({"method": "bia"}, ["body", "method"]),
        ({"date": 12345}, ["body", "date"]),
        ({"ecf_kg": 20.0}, ["body", "ecf_kg"]),
    ],
)
def test_bad_measurement_is_422_and_stores_nothing(
    client: TestClient,
    subject: dict[str, Any],
    clinician_token: str,
    db_session: Session,
    change: dict[str, Any],
    loc: list[str],
) -> None:
    response = client.post(
        _url(subject), json=_dxa(subject, **change), headers=bearer(clinician_token)
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert loc in error_locs(body), body
    assert _rows(db_session) == 0


@pytest.mark.parametrize("offset", [-1, None])
def test_dates_outside_the_window_are_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str, offset: int | None
) -> None:
    payload = _dxa(subject, offset or 0)
    if offset is None:
        payload["date"] = (today() + timedelta(days=2)).isoformat()
    body = assert_problem(
        client.post(_url(subject), json=payload, headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )
    assert ["body", "date"] in error_locs(body)


def test_empty_body_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    assert_problem(
        client.post(_url(subject), headers=bearer(clinician_token)),
        422,
        "/problems/validation-error",
    )


def test_other_clinicians_subject_is_404(
    client: TestClient, subject: dict[str, Any], other_clinician_token: str
) -> None:
    response = client.post(_url(subject), json=_dxa(subject), headers=bearer(other_clinician_token))
    assert_problem(response, 404, "/problems/not-found")


def test_retry_while_in_flight_is_409(
    client: TestClient,
    subject: dict[str, Any],
    clinician_token: str,
    db_session: Session,
    engine: Engine,
) -> None:
    """PostgreSQL: another transaction holding the key's advisory lock means "in flight"."""
    if engine.dialect.name != "postgresql":
        pytest.skip("SQLite serialises writers (BEGIN IMMEDIATE): a retry waits, then replays")
    clinician = db_session.scalars(select(Principal).where(Principal.name == "dr-one")).one()
    key = "dxa-in-flight"
    with engine.connect() as other:
        other.execute(
            text("SELECT pg_advisory_xact_lock(:id)"),
            {"id": _lock_id(clinician.id, _uuid(subject), key)},
        )
        response = client.post(
            _url(subject),
            json=_dxa(subject),
            headers={**bearer(clinician_token), "Idempotency-Key": key},
        )
        other.rollback()
    assert_problem(response, 409, "/problems/request-in-flight")
    assert _rows(db_session) == 0


def _uuid(subject: dict[str, Any]) -> Any:
    import uuid

    return uuid.UUID(subject["id"])
