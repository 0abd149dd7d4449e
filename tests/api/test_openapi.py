"""The OpenAPI document generates good clients: named operations, enums for closed sets,
documented response headers, a description on every field and an example on every schema."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.routing import APIRoute

from app.api.routes import (
    alerts,
    days,
    estimates,
    fhir,
    forecast,
    health,
    measurements,
    metrics,
    recommendations,
    subjects,
    tokens,
    webhooks,
)
from app.main import create_app
from app.settings import Settings

ROUTE_MODULES = (
    alerts, days, estimates, fhir, forecast, health, measurements, metrics, recommendations,
    subjects, tokens, webhooks,
)  # fmt: skip


@pytest.fixture(scope="module")
def document() -> dict[str, Any]:
    return create_app(Settings(database_url="sqlite://")).openapi()


def _operations(doc: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, operations in doc["paths"].items():
        for method, operation in operations.items():
            yield path, method, operation


def test_operation_ids_are_the_route_functions_names(document: dict[str, Any]) -> None:
    names = {
        route.name
        for module in ROUTE_MODULES
        for route in module.router.routes
        if isinstance(route, APIRoute)
    }
    ids = []
    for _, _, operation in _operations(document):
        ids.append(operation["operationId"])
        assert operation["operationId"] in names
        assert re.fullmatch(r"[a-z]+(_[a-z]+)*", operation["operationId"]), operation
        assert "v1" not in operation["operationId"]  # not FastAPI's name_path_method
    assert len(ids) == len(set(ids))
    assert {"put_day", "create_subject", "list_estimates", "import_fhir"} <= set(ids)


def test_every_property_has_a_description_and_every_schema_an_example(
    document: dict[str, Any],
) -> None:
    schemas = document["components"]["schemas"]
    undescribed = [
        f"{name}.{prop}"
        for name, schema in schemas.items()
        for prop, body in schema.get("properties", {}).items()
        if not body.get("description")
    ]
    assert undescribed == []
    assert [name for name, schema in schemas.items() if not schema.get("examples")] == []


def test_every_parameter_operation_and_tag_is_described(document: dict[str, Any]) -> None:
    for _, _, operation in _operations(document):
        assert operation.get("description"), operation["operationId"]
        for parameter in operation.get("parameters", []):
            text = parameter.get("description") or parameter["schema"].get("description")
            assert text, (operation["operationId"], parameter["name"])
    used = {t for _, _, op in _operations(document) for t in op.get("tags", [])}
    described = {t["name"] for t in document["tags"] if t.get("description")}
    assert used <= described


def test_closed_sets_are_enums(document: dict[str, Any]) -> None:
    rec = document["components"]["schemas"]["RecommendationRead"]["properties"]
    assert rec["status"]["enum"] == ["ok", "saturated", "insufficient_data", "stale"]
    assert set(rec["active_bounds"]["items"]["enum"]) == {
        "ei_min", "ei_max", "delta_min", "delta_max",
        "clinical_floor", "max_weekly_loss", "max_lean_fraction_of_loss",
    }  # fmt: skip
    assert "enum" in rec["controller"]
    mode = document["components"]["schemas"]["SubjectForecastResponse"]["properties"]["mode"]
    assert mode["enum"] == ["schedule", "plan"]


def test_response_headers_are_documented(document: dict[str, Any]) -> None:
    for _, _, operation in _operations(document):
        for status, response in operation["responses"].items():
            assert "X-Request-ID" in response["headers"], (operation["operationId"], status)
    by_id = {op["operationId"]: op for _, _, op in _operations(document)}
    assert {"Location", "ETag"} <= set(by_id["create_subject"]["responses"]["201"]["headers"])
    assert "ETag" in by_id["read_subject"]["responses"]["200"]["headers"]
    assert "Location" in by_id["create_measurement"]["responses"]["201"]["headers"]


def test_csv_and_fhir_media_types_are_documented(document: dict[str, Any]) -> None:
    by_id = {op["operationId"]: op for _, _, op in _operations(document)}
    for name in ("list_days", "list_estimates", "list_recommendations", "list_reference"):
        content = by_id[name]["responses"]["200"]["content"]
        assert {"application/json", "text/csv"} <= set(content), name
    assert "application/fhir+json" in by_id["export_fhir"]["responses"]["200"]["content"]
    assert "application/fhir+json" in by_id["import_fhir"]["requestBody"]["content"]
    limit = next(p for p in by_id["list_estimates"]["parameters"] if p["name"] == "limit")
    assert limit["schema"]["maximum"] == 1000


def test_links_are_declared_and_name_real_operations(document: dict[str, Any]) -> None:
    operations = {
        op["operationId"]: op for ops in document["paths"].values() for op in ops.values()
    }
    links = operations["create_subject"]["responses"]["201"]["links"]
    assert links["PutDay"] == {
        "operationId": "put_day",
        "parameters": {"subject_id": "$response.body#/id"},
    }
    for op in operations.values():
        for response in op["responses"].values():
            for link in response.get("links", {}).values():
                target = operations[link["operationId"]]
                path_params = {p["name"] for p in target.get("parameters", []) if p["in"] == "path"}
                assert set(link["parameters"]) <= path_params, link
