"""Who waits for whom: endpoints that store nothing never take a write lock, and a long
forecast does not hold up another subject's write (decision 0018)."""

from __future__ import annotations

import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db import repository
from app.db.session import write_transaction
from tests.support import bearer, today

FORECASTS = 4  # in flight at once, each two years under the plan's controller
READS = [
    ("GET", ""),
    ("GET", "/days"),
    ("GET", "/estimates"),
    ("GET", "/measurements"),
    ("GET", "/recommendations"),
    ("GET", "/reference"),
    ("POST", "/forecast"),
]


def test_reads_and_forecasts_answer_while_a_write_holds_the_subject(
    app: FastAPI, client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    """A write transaction on the subject is open (on SQLite it holds the process's turn to
    write); every read and the forecast still answer at once."""
    headers = bearer(clinician_token)
    base = f"/v1/subjects/{subject['id']}"
    with app.state.sessionmaker() as holder:
        row = repository.get_subject(holder, uuid.UUID(subject["id"]))
        assert row is not None
        with write_transaction(holder, row):
            for method, path in READS:
                body = {"days": 30} if method == "POST" else None
                started = time.monotonic()
                response = client.request(method, base + path, json=body, headers=headers)
                assert response.status_code == 200, (path, response.text)
                assert time.monotonic() - started < 2.0, path


def test_a_long_forecast_does_not_hold_up_another_subjects_write(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    make_subject: Any,
) -> None:
    headers = bearer(clinician_token)
    other = make_subject(clinician_token)
    url = f"/v1/subjects/{subject['id']}/forecast"

    def forecast() -> float:
        response = client.post(url, json={"days": 730}, headers=headers)
        assert response.status_code == 200, response.text
        return time.monotonic()

    with ThreadPoolExecutor(FORECASTS) as pool:
        started = time.monotonic()
        running = [pool.submit(forecast) for _ in range(FORECASTS)]
        time.sleep(0.2)  # the forecasts are under way
        put_started = time.monotonic()
        response = client.put(
            f"/v1/subjects/{other['id']}/days/{today().isoformat()}",
            json={"weight_kg": 99.5},
            headers=headers,
        )
        answered = time.monotonic()
        ended = max(f.result() for f in running)
    assert response.status_code == 200, response.text
    assert answered - put_started < 1.0, f"the write took {answered - put_started:.2f} s"
    # the write answered while forecasts were still in flight (else nothing was shown)
    assert ended > answered, f"the forecasts took only {ended - started:.2f} s"
