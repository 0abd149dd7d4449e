"""Daily logs: upsert with merge semantics, the batch (all or nothing), and every bad input
refused with a 422 naming the field and nothing stored."""

from __future__ import annotations

import json
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.models import DayLog, IdempotencyKey
from tests.support import assert_problem, bearer, error_locs, today


def _day(subject: dict[str, Any], offset: int = 0) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


def _url(subject: dict[str, Any], offset: int = 0) -> str:
    return f"/v1/subjects/{subject['id']}/days/{_day(subject, offset)}"


def _stored(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(DayLog)) or 0)


def test_put_stores_the_day_and_answers_estimate_and_recommendation(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    response = client.put(
        _url(subject, 1),
        json={"weight_kg": 99.6, "energy_intake_kcal": 3200.0, "activity_delta": 2.0},
        headers=bearer(clinician_token),
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert set(body) == {"day", "estimate", "recommendation"}
    assert body["day"]["date"] == _day(subject, 1)
    assert body["day"]["weight_kg"] == 99.6
    assert body["day"]["activity_delta"] == 2.0


def test_put_merges_fields_and_null_clears(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    h = bearer(clinician_token)
    client.put(_url(subject, 1), json={"weight_kg": 99.6}, headers=h)
    client.put(_url(subject, 1), json={"energy_intake_kcal": 3100.0}, headers=h)
    day = client.put(_url(subject, 1), json={"note": "after party"}, headers=h).json()["day"]
    assert (day["weight_kg"], day["energy_intake_kcal"], day["note"]) == (
        99.6,
        3100.0,
        "after party",
    )
    cleared = client.put(_url(subject, 1), json={"note": None}, headers=h).json()["day"]
    assert cleared["note"] is None
    assert cleared["weight_kg"] == 99.6


def test_put_is_idempotent(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    h = bearer(clinician_token)
    first = client.put(_url(subject, 2), json={"weight_kg": 99.0}, headers=h).json()
    again = client.put(_url(subject, 2), json={"weight_kg": 99.0}, headers=h).json()
    assert _stored(db_session) == 1
    assert again["estimate"] == first["estimate"]


def test_one_activity_kind_replaces_the_other(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    h = bearer(clinician_token)
    client.put(_url(subject, 1), json={"activity_delta": 3.0}, headers=h)
    day = client.put(_url(subject, 1), json={"physical_activity_kcal": 250.0}, headers=h).json()[
        "day"
    ]
    assert day["activity_delta"] is None
    assert day["physical_activity_kcal"] == 250.0


BAD_DAYS: list[tuple[Any, list[str]]] = [
    ({"weight_kg": "80"}, ["body", "weight_kg"]),
    ({"weight_kg": True}, ["body", "weight_kg"]),
    ({"weight_kg": 0}, ["body", "weight_kg"]),
    ({"weight_kg": -70.0}, ["body", "weight_kg"]),
    ({"weight_kg": 19.9}, ["body", "weight_kg"]),
    ({"weight_kg": 400.1}, ["body", "weight_kg"]),
    ({"energy_intake_kcal": -1.0}, ["body", "energy_intake_kcal"]),
    ({"energy_intake_kcal": 15000.5}, ["body", "energy_intake_kcal"]),
    ({"energy_intake_kcal": "2000"}, ["body", "energy_intake_kcal"]),
    ({"carbohydrate_g": -5.0}, ["body", "carbohydrate_g"]),
    ({"activity_delta": 2.0, "physical_activity_kcal": 100.0}, ["body", "physical_activity_kcal"]),
    ({"weight_kg": 80.0, "user_id": "x"}, ["body", "user_id"]),
    ({}, ["body"]),
    ([], ["body"]),
    ({"note": ""}, ["body", "note"]),
]


@pytest.mark.parametrize(("payload", "loc"), BAD_DAYS)
def test_bad_day_is_422_naming_the_field_and_stores_nothing(
    client: TestClient,
    subject: dict[str, Any],
    clinician_token: str,
    db_session: Session,
    payload: Any,
    loc: list[str],
) -> None:
    response = client.put(_url(subject, 1), json=payload, headers=bearer(clinician_token))
    body = assert_problem(response, 422, "/problems/validation-error")
    assert loc in error_locs(body), body
    assert _stored(db_session) == 0


def test_missing_body_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    response = client.put(_url(subject, 1), headers=bearer(clinician_token))
    assert_problem(response, 422, "/problems/validation-error")
    assert _stored(db_session) == 0


@pytest.mark.parametrize("bad", ["2026-13-01", "20260101", "yesterday", "1700000000"])
def test_bad_date_in_path_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str, bad: str
) -> None:
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{bad}",
        json={"weight_kg": 99.0},
        headers=bearer(clinician_token),
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["path", "day"] in error_locs(body)


def test_date_before_baseline_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    response = client.put(
        _url(subject, -1), json={"weight_kg": 99.0}, headers=bearer(clinician_token)
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["path", "day"] in error_locs(body)
    assert _stored(db_session) == 0


def test_date_two_days_ahead_is_422_and_tomorrow_is_fine(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    url = f"/v1/subjects/{subject['id']}/days/"
    ahead = client.put(
        url + (today() + timedelta(days=2)).isoformat(),
        json={"weight_kg": 99.0},
        headers=bearer(clinician_token),
    )
    assert_problem(ahead, 422, "/problems/validation-error")
    assert _stored(db_session) == 0
    tomorrow = client.put(
        url + (today() + timedelta(days=1)).isoformat(),
        json={"energy_intake_kcal": 3000.0},
        headers=bearer(clinician_token),
    )
    assert tomorrow.status_code == 200, tomorrow.text


def test_weight_jump_over_5_kg_is_422_without_a_note(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    h = bearer(clinician_token)
    client.put(_url(subject, 1), json={"weight_kg": 99.0}, headers=h)
    response = client.put(_url(subject, 2), json={"weight_kg": 92.5}, headers=h)
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["body", "weight_kg"] in error_locs(body)
    assert _stored(db_session) == 1


def test_weight_jump_from_the_baseline_counts(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    response = client.put(
        _url(subject, 1), json={"weight_kg": 106.0}, headers=bearer(clinician_token)
    )
    assert_problem(response, 422, "/problems/validation-error")


def test_weight_jump_with_a_note_is_accepted(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    h = bearer(clinician_token)
    client.put(_url(subject, 1), json={"weight_kg": 99.0}, headers=h)
    response = client.put(
        _url(subject, 2), json={"weight_kg": 92.5, "note": "new scale"}, headers=h
    )
    assert response.status_code == 200, response.text


def test_weight_jump_to_the_next_day_counts(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    h = bearer(clinician_token)
    client.put(_url(subject, 3), json={"weight_kg": 99.0}, headers=h)
    response = client.put(
        _url(subject, 2), json={"weight_kg": 92.0, "note": "excuses day 2 only"}, headers=h
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert "day after" in body["errors"][0]["msg"]


def test_unknown_subject_is_404(client: TestClient, clinician_token: str) -> None:
    response = client.put(
        f"/v1/subjects/00000000-0000-4000-8000-000000000000/days/{today().isoformat()}",
        json={"weight_kg": 80.0},
        headers=bearer(clinician_token),
    )
    assert_problem(response, 404, "/problems/not-found")


def test_no_token_is_401(client: TestClient, subject: dict[str, Any]) -> None:
    assert_problem(
        client.put(_url(subject, 1), json={"weight_kg": 99.0}), 401, "/problems/unauthorized"
    )


# batch


def _batch(subject: dict[str, Any], *days: tuple[int, dict[str, Any]]) -> dict[str, Any]:
    return {"days": [{"date": _day(subject, offset), **fields} for offset, fields in days]}


def test_batch_stores_every_day(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    payload = _batch(
        subject,
        (3, {"weight_kg": 99.0}),
        (1, {"weight_kg": 99.6}),
        (2, {"energy_intake_kcal": 3000.0}),
    )
    response = client.post(
        f"/v1/subjects/{subject['id']}/days", json=payload, headers=bearer(clinician_token)
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert [d["date"] for d in body["days"]] == [_day(subject, i) for i in (1, 2, 3)]
    assert _stored(db_session) == 3


@pytest.mark.parametrize(
    ("bad", "loc"),
    [
        ({"weight_kg": 500.0}, ["body", "days", 1, "weight_kg"]),
        ({"weight_kg": float("nan")}, ["body", "days", 1, "weight_kg"]),
        ({"date": 20260101}, ["body", "days", 1, "date"]),
        ({"date": "2000-01-01"}, ["body", "days", 1, "date"]),
        ({"weight_kg": 90.0}, ["body", "days", 1, "weight_kg"]),  # 9 kg below the day before
        ({"bogus": 1}, ["body", "days", 1, "bogus"]),
    ],
)
def test_batch_is_all_or_nothing(
    client: TestClient,
    subject: dict[str, Any],
    clinician_token: str,
    db_session: Session,
    bad: dict[str, Any],
    loc: list[Any],
) -> None:
    good = {"date": _day(subject, 1), "weight_kg": 99.0}
    other = {"date": _day(subject, 2), "weight_kg": 99.0, **bad}
    # json.dumps writes NaN as the bare token NaN, as a careless client would
    response = client.post(
        f"/v1/subjects/{subject['id']}/days",
        content=json.dumps({"days": [good, other]}),
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert loc in error_locs(body), body
    assert _stored(db_session) == 0


def test_batch_with_a_duplicate_date_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    payload = _batch(subject, (1, {"weight_kg": 99.0}), (1, {"weight_kg": 98.0}))
    response = client.post(
        f"/v1/subjects/{subject['id']}/days", json=payload, headers=bearer(clinician_token)
    )
    body = assert_problem(response, 422, "/problems/validation-error")
    assert ["body", "days", 1, "date"] in error_locs(body)


@pytest.mark.parametrize("payload", [{"days": []}, {}, {"days": "x"}])
def test_empty_batch_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str, payload: Any
) -> None:
    response = client.post(
        f"/v1/subjects/{subject['id']}/days", json=payload, headers=bearer(clinician_token)
    )
    assert_problem(response, 422, "/problems/validation-error")


def test_batch_replays_with_the_same_idempotency_key(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    headers = {**bearer(clinician_token), "Idempotency-Key": "sync-7"}
    payload = _batch(subject, (1, {"weight_kg": 99.0}))
    first = client.post(f"/v1/subjects/{subject['id']}/days", json=payload, headers=headers)
    again = client.post(f"/v1/subjects/{subject['id']}/days", json=payload, headers=headers)
    assert first.status_code == again.status_code == 200
    assert again.json() == first.json()
    assert db_session.scalar(select(func.count()).select_from(IdempotencyKey)) == 1


def test_batch_key_with_another_body_is_422(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    headers = {**bearer(clinician_token), "Idempotency-Key": "sync-8"}
    url = f"/v1/subjects/{subject['id']}/days"
    client.post(url, json=_batch(subject, (1, {"weight_kg": 99.0})), headers=headers)
    other = client.post(url, json=_batch(subject, (1, {"weight_kg": 98.0})), headers=headers)
    assert_problem(other, 422, "/problems/idempotency-key-reused")
    assert client.get(url, headers=bearer(clinician_token)).json()["items"][0]["weight_kg"] == 99.0


def test_list_days_in_a_range(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    url = f"/v1/subjects/{subject['id']}/days"
    client.post(
        url,
        json=_batch(
            subject, (1, {"weight_kg": 99.5}), (2, {"weight_kg": 99.0}), (3, {"weight_kg": 98.5})
        ),
        headers=bearer(clinician_token),
    )
    listed = client.get(
        f"{url}?from={_day(subject, 2)}&to={_day(subject, 3)}", headers=bearer(clinician_token)
    )
    assert [d["date"] for d in listed.json()["items"]] == [_day(subject, 2), _day(subject, 3)]
