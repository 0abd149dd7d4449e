"""A client generated from the OpenAPI document (openapi-python-client, issue 20) drives a real
``bodycomp serve`` through its typed functions only: a subject created, a day logged, a DXA
result posted, the recommendation read, a forecast run, and a 422 problem for a bad day.

The document is dumped from the app, the client generated once per module into a temporary
folder (no post hooks: nothing formats or fetches) and imported from there; each engine gets
its own server on a free loopback port, its database migrated and its token made by the
``bodycomp`` command, as in production. What the client is called (its modules and functions)
comes from the operationIds, and the API's enums are generated as enums. The server's /metrics,
read through the client too, counts the replays, solves and recommendations of that work.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from datetime import date, timedelta
from enum import Enum
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from app.main import create_app
from app.settings import Settings
from tests.conftest import ENGINES, empty_database
from tests.reliability.harness import Server, create_token
from tests.support import subject_payload, today

PACKAGE = "bodycomp_client"
# generating the whole client takes about 2 s on the shared 2-core machine
GENERATE_TIMEOUT_S = 120

METRICS_TOKEN = "generated-client-scraper-0123"


def _generator() -> str:
    beside = Path(sys.executable).with_name("openapi-python-client")
    assert beside.exists(), "openapi-python-client is not installed (the dev extra)"
    return str(beside)


@pytest.fixture(scope="module")
def document() -> dict[str, Any]:
    """The OpenAPI document as the app builds it (no database needed)."""
    schema: dict[str, Any] = create_app(Settings(database_url="sqlite://")).openapi()
    return schema


@pytest.fixture(scope="module")
def client_package(
    document: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ModuleType]:
    """The generated client, imported as ``bodycomp_client`` from a temporary folder."""
    folder = tmp_path_factory.mktemp("generated")
    spec = folder / "openapi.json"
    spec.write_text(json.dumps(document))
    config = folder / "config.json"
    config.write_text(json.dumps({"post_hooks": [], "package_name_override": PACKAGE}))
    started = time.perf_counter()
    result = subprocess.run(
        [_generator(), "generate", "--path", str(spec), "--config", str(config),
         "--output-path", str(folder / PACKAGE), "--meta", "none"],
        capture_output=True, text=True, timeout=GENERATE_TIMEOUT_S, check=False,
    )  # fmt: skip
    elapsed = time.perf_counter() - started
    assert result.returncode == 0, result.stdout + result.stderr
    # the generator warns about every schema it cannot express; our document has none
    assert "Warning" not in result.stdout + result.stderr, result.stdout + result.stderr
    assert elapsed < GENERATE_TIMEOUT_S
    sys.path.insert(0, str(folder))
    try:
        yield importlib.import_module(PACKAGE)
    finally:
        sys.path.remove(str(folder))
        for name in [n for n in sys.modules if n == PACKAGE or n.startswith(PACKAGE + ".")]:
            del sys.modules[name]


def _api(package: ModuleType, tag: str, operation: str) -> ModuleType:
    return importlib.import_module(f"{package.__name__}.api.{tag}.{operation}")


def _model(package: ModuleType, name: str) -> Any:
    return getattr(importlib.import_module(f"{package.__name__}.models"), name)


@pytest.fixture(scope="module", params=ENGINES)
def served(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[str, str]]:
    """``bodycomp serve`` on a new database of the engine: (base URL, a clinician's token)."""
    workdir = tmp_path_factory.mktemp(f"served-{request.param}")
    with empty_database(request.param, workdir) as url:  # fails or skips as conftest says
        token = create_token(url, workdir, "clinician", "dr-generated")
        with Server(url, workdir, settings={"APP_METRICS_TOKEN": METRICS_TOKEN}) as server:
            yield server.base_url, token


def test_operation_ids_name_the_generated_functions(
    client_package: ModuleType, document: dict[str, Any]
) -> None:
    generated = {
        module.stem for module in Path(client_package.__file__).parent.glob("api/*/*.py")
    } - {"__init__"}
    operation_ids = {
        operation["operationId"]
        for path in document["paths"].values()
        for method, operation in path.items()
        if method in {"get", "put", "post", "patch", "delete"}
    }
    assert generated == operation_ids
    assert {"create_subject", "put_day", "create_measurement", "get_recommendation",
            "post_subject_forecast"} <= generated  # fmt: skip
    put_day = _api(client_package, "days", "put_day")
    assert callable(put_day.sync)
    assert callable(put_day.sync_detailed)


def test_enums_are_generated_as_enums(client_package: ModuleType) -> None:
    status = _model(client_package, "RecommendationReadStatus")
    assert issubclass(status, Enum)
    assert {member.value for member in status} == {"ok", "saturated", "insufficient_data", "stale"}
    controller = _model(client_package, "PlanInController")
    assert issubclass(controller, Enum)
    assert {m.value for m in controller} == {"allocation_fl", "allocation_smc", "tdc", "switching"}
    mode = _model(client_package, "SubjectForecastResponseMode")
    assert {m.value for m in mode} == {"schedule", "plan"}


def test_the_generated_client_drives_the_served_api(
    client_package: ModuleType, document: dict[str, Any], served: tuple[str, str]
) -> None:
    base_url, token = served
    pkg = client_package
    m = importlib.import_module(f"{pkg.__name__}.models")
    client = pkg.AuthenticatedClient(base_url=base_url, token=token, timeout=httpx.Timeout(60.0))

    # the served document is the one the client was generated from
    served_schema = httpx.get(f"{base_url}/openapi.json", timeout=30).json()
    assert served_schema == json.loads(json.dumps(document))

    payload = subject_payload()
    baseline_date = date.fromisoformat(payload["baseline"]["date"])
    body = m.SubjectCreate(
        sex=m.SubjectCreateSex.MALE,
        baseline=m.BaselineIn.from_dict(payload["baseline"]),
        plan=m.PlanIn(
            output=m.PlanInOutput.BODY_MASS,
            controller=m.PlanInController.ALLOCATION_FL,
            target_kg=70.0,
            target_date=baseline_date + timedelta(days=500),
        ),
        external_id=payload["external_id"],
        birth_date=date(1980, 3, 14),
        height_cm=180.0,
    )
    created = _api(pkg, "subjects", "create_subject").sync_detailed(client=client, body=body)
    assert created.status_code == 201, created.content
    subject = created.parsed
    assert isinstance(subject, m.SubjectRead)
    subject_id = subject.id
    assert subject.plan.controller is m.PlanReadController.ALLOCATION_FL

    put_day = _api(pkg, "days", "put_day")
    day = today() - timedelta(days=1)
    written = put_day.sync(
        subject_id, day, client=client,
        body=m.DayPut(weight_kg=99.6, energy_intake_kcal=3300.0, activity_delta=0.0),
    )  # fmt: skip
    assert isinstance(written, m.DayWriteResponse), written
    assert written.day.date == day
    assert written.day.weight_kg == pytest.approx(99.6)
    assert isinstance(written.estimate, m.EstimateRead)
    assert isinstance(written.recommendation, m.RecommendationRead)

    dxa = _api(pkg, "measurements", "create_measurement").sync(
        subject_id, client=client,
        body=m.MeasurementCreate(date=day, method="dxa", fat_mass_kg=29.5, lean_mass_kg=45.2),
    )  # fmt: skip
    assert isinstance(dxa, m.MeasurementRead), dxa
    assert dxa.fat_mass_kg == pytest.approx(29.5)

    rec = _api(pkg, "recommendations", "get_recommendation").sync(subject_id, client=client)
    assert isinstance(rec, m.RecommendationRead), rec
    assert rec.date == day + timedelta(days=1)
    assert isinstance(rec.status, m.RecommendationReadStatus)
    assert rec.status is m.RecommendationReadStatus.OK
    assert isinstance(rec.controller, m.RecommendationReadController)
    assert rec.energy_intake_kcal > 0

    forecast = _api(pkg, "forecast", "post_subject_forecast").sync(
        subject_id, client=client, body=m.SubjectForecastRequest(days=30)
    )
    assert isinstance(forecast, m.SubjectForecastResponse), forecast
    assert forecast.mode is m.SubjectForecastResponseMode.PLAN
    assert len(forecast.weight_kg) == len(forecast.date) == len(forecast.day) == 31
    assert forecast.weight_kg[-1] < forecast.weight_kg[0]  # the plan steers down

    bad = put_day.sync_detailed(subject_id, day, client=client, body=m.DayPut(weight_kg=-5.0))
    assert bad.status_code == 422
    problem = bad.parsed
    assert isinstance(problem, m.Problem), problem
    assert problem.status == 422
    assert problem.type_ == "/problems/validation-error"
    assert problem.request_id == bad.headers["x-request-id"]
    assert isinstance(problem.errors, list)
    assert [e.loc for e in problem.errors] == [["body", "weight_kg"]]

    # the server's own figures of that work (its process served only this test): the day and
    # the DXA result replayed once each and issued a recommendation each; their advice and
    # the 30 forecast days solved once each
    scraper = pkg.AuthenticatedClient(base_url=base_url, token=METRICS_TOKEN)
    text = _api(pkg, "health", "metrics").sync(client=scraper)
    assert isinstance(text, str)
    figures = {
        (s.name, s.labels.get("status")): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }
    assert figures["bodycomp_observer_replay_duration_seconds_count", None] == 2
    assert figures["bodycomp_allocator_solve_duration_seconds_count", None] == 2 + 30
    issued = {status: figures["bodycomp_recommendations_issued_total", status]
              for status in ("ok", "saturated", "insufficient_data")}  # fmt: skip
    assert issued == {"ok": 2, "saturated": 0, "insufficient_data": 0}
