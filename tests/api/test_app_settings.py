"""An app advises with the settings it was built with (``create_app(settings)``), not the
process environment's: two apps in one process on one database, two clinical floors."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from app.main import create_app
from tests.support import bearer, subject_payload, today

HIGH_FLOOR = 2200.0


@pytest.fixture
def high_floor_client(app: FastAPI, db_session: Session) -> Iterator[TestClient]:
    settings = app.state.settings.model_copy(update={"clinical_floor_kcal": HIGH_FLOOR})
    with TestClient(create_app(settings)) as client:
        client.event_hooks = {"request": [lambda _: db_session.commit()]}
        yield client


def test_two_apps_advise_with_their_own_clinical_floor(
    client: TestClient, high_floor_client: TestClient, clinician_token: str
) -> None:
    payload = subject_payload()
    base = today() - timedelta(days=10)
    payload["baseline"].update(date=base.isoformat(), weight_kg=100.0, energy_intake_kcal=2300.0)
    payload["plan"].update(
        target_kg=92.0,
        bounds={"energy_intake_kcal": {"min": 1000.0, "max": 2300.0},
                "activity_delta": {"min": 0.0, "max": 10.0}},
    )  # fmt: skip
    sid = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token)).json()["id"]
    day = {"weight_kg": 100.0, "energy_intake_kcal": 2300.0, "activity_delta": 0.0}
    url = f"/v1/subjects/{sid}/days/{(base + timedelta(days=1)).isoformat()}"
    low = client.put(url, json=day, headers=bearer(clinician_token)).json()["recommendation"]
    high = high_floor_client.put(url, json=day, headers=bearer(clinician_token))
    assert high.status_code == 200, high.text
    rec = high.json()["recommendation"]
    # the same inputs, two floors: the low floor's day rail reaches below 2200, the other not
    assert low["bounds"]["energy_intake_kcal"]["min"] < HIGH_FLOOR
    assert rec["bounds"]["energy_intake_kcal"]["min"] >= HIGH_FLOOR
    assert rec["energy_intake_kcal"] >= HIGH_FLOOR
    got = high_floor_client.get(f"/v1/subjects/{sid}/recommendation",
                                headers=bearer(clinician_token)).json()  # fmt: skip
    assert got["energy_intake_kcal"] >= HIGH_FLOOR
