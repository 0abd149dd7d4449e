"""Start-up compiles every kernel a request runs (issue 29, item 1): after the app's lifespan has
started, a day ``PUT`` (the observer's replay, the filter's run) and a subject's forecast (the
filter's spread) add no compiled specialisation to any numba kernel.

In a fresh interpreter, so that what this test process has compiled does not count."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.db.migrations import upgrade_head
from tests.conftest import ENGINES, empty_database

SCRIPT = r"""
import json, sys
from datetime import date, timedelta
from fastapi.testclient import TestClient
from app.core import _filter_kernel, _replay_kernel
from app.main import create_app
from app.services import auth
from app.settings import Settings
from tests.support import bearer, subject_payload

KERNELS = {"run_days": _replay_kernel.run_days, "run_filter": _filter_kernel.run_filter,
           "propagate": _filter_kernel.propagate}

def compiled():
    return {name: [str(s) for s in k.signatures] for name, k in KERNELS.items()}

app = create_app(Settings(database_url=sys.argv[1]))
out = {"before": compiled()}
with TestClient(app) as client:
    out["started"] = compiled()
    session = app.state.sessionmaker()
    token = auth.create_token(session, "clinician", "dr-warm")[1]
    session.commit()
    session.close()
    h = bearer(token)
    subject = client.post("/v1/subjects", json=subject_payload(), headers=h)
    assert subject.status_code == 201, subject.text
    sid, start = subject.json()["id"], date.fromisoformat(subject.json()["baseline"]["date"])
    for offset in (1, 2, 9, 20):
        day = (start + timedelta(days=offset)).isoformat()
        put = client.put(f"/v1/subjects/{sid}/days/{day}",
                         json={"weight_kg": 100.0 - offset / 10, "energy_intake_kcal": 3200.0},
                         headers=h)
        assert put.status_code == 200, put.text
    forecast = client.post(f"/v1/subjects/{sid}/forecast", json={"days": 30}, headers=h)
    assert forecast.status_code == 200, forecast.text
    out["served"] = compiled()
print(json.dumps(out))
"""


@pytest.mark.parametrize("kind", ENGINES)
def test_start_up_compiles_every_kernel_a_request_runs(kind: str, tmp_path: Path) -> None:
    with empty_database(kind, tmp_path) as url:
        upgrade_head(url)
        done = subprocess.run(
            [sys.executable, "-c", SCRIPT, url],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parents[2],
            timeout=300,
        )
    assert done.returncode == 0, done.stderr[-4000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert all(not s for s in out["before"].values()), out["before"]  # nothing at import
    assert all(out["started"].values()), out["started"]  # each kernel warmed by the lifespan
    assert out["served"] == out["started"]  # and no request compiled another specialisation
