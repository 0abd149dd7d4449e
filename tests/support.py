"""Helpers shared by the tests: requests to the API, and what importing a package loads."""

from __future__ import annotations

import subprocess
import sys
import uuid
from collections.abc import Sequence
from datetime import UTC, date, datetime, timedelta
from typing import Any

from fastapi.testclient import TestClient

PROBLEM_JSON = "application/problem+json"


def today() -> date:
    return datetime.now(UTC).date()


def subject_payload(**changes: Any) -> dict[str, Any]:
    """A valid subject: the paper's 100 kg body (30/45/25 kg) starting 30 days ago."""
    baseline_date = today() - timedelta(days=30)
    payload: dict[str, Any] = {
        "external_id": f"ext-{uuid.uuid4().hex[:8]}",
        "sex": "male",
        "birth_date": "1980-03-14",
        "height_cm": 180.0,
        "baseline": {
            "date": baseline_date.isoformat(),
            "weight_kg": 100.0,
            "fat_mass_kg": 30.0,
            "lean_mass_kg": 45.0,
            "ecf_kg": 25.0,
            "energy_intake_kcal": 3500.0,
            "activity_delta": 0.0,
        },
        "plan": {
            "output": "body_mass",
            "controller": "allocation_fl",
            "target_kg": 70.0,
            "target_date": (baseline_date + timedelta(days=500)).isoformat(),
        },
    }
    payload.update(changes)
    return payload


def planned_subject(client: TestClient, token: str, **plan: Any) -> dict[str, Any]:
    """A created subject (:func:`subject_payload`, 30 days ago) of 100 kg logging 2300 kcal, on
    a plan to 90 kg inside [1200, 2300] kcal and delta [0, 10]; ``plan``: changes to it."""
    payload = subject_payload()
    payload["baseline"].update(weight_kg=100.0, energy_intake_kcal=2300.0)
    payload["plan"].update(
        target_kg=90.0,
        bounds={"energy_intake_kcal": {"min": 1200.0, "max": 2300.0},
                "activity_delta": {"min": 0.0, "max": 10.0}},
        **plan,
    )  # fmt: skip
    response = client.post("/v1/subjects", json=payload, headers=bearer(token))
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def clinic_subject(client: TestClient, token: str, **plan: Any) -> dict[str, Any]:
    """A created subject of a clinic's kind: 100 kg logging 2300 kcal, 120 days ago, on a plan
    to 92 kg over 180 days inside [1200, 2300] kcal and delta [0, 10]; ``plan``: changes to it.
    Its created record (201)."""
    payload = subject_payload()
    start = today() - timedelta(days=120)
    payload["baseline"].update(date=start.isoformat(), weight_kg=100.0, energy_intake_kcal=2300.0)
    payload["plan"].update(
        target_kg=92.0,
        target_date=(start + timedelta(days=180)).isoformat(),
        bounds={"energy_intake_kcal": {"min": 1200.0, "max": 2300.0},
                "activity_delta": {"min": 0.0, "max": 10.0}},
        **plan,
    )  # fmt: skip
    response = client.post("/v1/subjects", json=payload, headers=bearer(token))
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def mint_device_token(client: TestClient, clinician_token: str, subject_id: str) -> str:
    response = client.post(
        f"/v1/subjects/{subject_id}/device-tokens",
        json={"name": "phone"},
        headers=bearer(clinician_token),
    )
    assert response.status_code == 201, response.text
    token: str = response.json()["token"]
    return token


def assert_problem(response: Any, status: int, type_: str) -> dict[str, Any]:
    """The response is a problem document of ``type_`` with every required member."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM_JSON), response.headers
    body: dict[str, Any] = response.json()
    assert body["type"] == type_, body
    assert body["status"] == status
    for member in ("title", "detail", "instance", "request_id"):
        assert body[member], (member, body)
    assert response.headers["x-request-id"] == body["request_id"]
    return body


def error_locs(body: dict[str, Any]) -> list[list[str | int]]:
    return [error["loc"] for error in body.get("errors", [])]


def modules_loaded_by(package: str, watched: Sequence[str]) -> list[str]:
    """The ``watched`` modules that importing ``package`` and each of its modules loads.

    Imports in a fresh interpreter, so what the test process has loaded does not count.

    Parameters
    ----------
    package : str
        A package's dotted name, e.g. ``app.core``.
    watched : Sequence[str]
        Dotted names of modules it must not load.

    Returns
    -------
    list[str]
        The watched modules found in ``sys.modules`` afterwards, in the order given.
    """
    code = (
        "import sys, pkgutil, importlib\n"
        f"package = importlib.import_module({package!r})\n"
        "for m in pkgutil.iter_modules(package.__path__):\n"
        f"    importlib.import_module({package!r} + '.' + m.name)\n"
        f"print(','.join(m for m in {tuple(watched)!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return [name for name in out.stdout.strip().split(",") if name]
