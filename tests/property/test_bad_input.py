"""The bad-input catalogue grown from generated strategies (issue 21, item 6): for every route
that takes a JSON body, a valid body with one field replaced by a value its OpenAPI schema
refuses (out of range, of the wrong type, non-finite, too long, not in the enum, not a date,
null where null is not allowed) or with an unknown field added, at any depth. Each must be 422
``/problems/validation-error`` naming that field, and store nothing, on both engines.

The strategies are read from the application's own OpenAPI document, so a new field or a new
limit is covered without a new case; tests/reliability/bad_inputs.py keeps the hand-written
catalogue (cross-field rules, dates relative to the subject, broken JSON).
"""

from __future__ import annotations

import json
import math
import string
from collections.abc import Callable, Iterator
from datetime import date, timedelta
from functools import partial
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given, note
from hypothesis import strategies as st
from sqlalchemy.orm import Session

from tests.reliability.test_bad_input import RAW_TOKEN, _counts
from tests.support import assert_problem, bearer, error_locs, subject_payload

Schema = dict[str, Any]
Path = tuple[str | int, ...]
# (method, path under the subject or absolute, the OpenAPI path, the valid body)
Route = tuple[str, str, str, Callable[[dict[str, Any]], Any]]
NON_FINITE = ["__NaN__", "__Infinity__", "__-Infinity__", "__1e309__"]  # raw JSON tokens
LETTERS = string.ascii_letters


def _day(subject: dict[str, Any], offset: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


def _valid_day() -> dict[str, Any]:
    return {
        "weight_kg": 99.5, "energy_intake_kcal": 3000.0, "carbohydrate_g": 300.0,
        "fat_g": 80.0, "protein_g": 120.0, "activity_delta": 2.0, "note": "ok",
    }  # fmt: skip


def _valid_subject(_: dict[str, Any]) -> dict[str, Any]:
    payload = subject_payload()
    payload["plan"]["bounds"] = {
        "energy_intake_kcal": {"min": 3000.0, "max": 3500.0},
        "activity_delta": {"min": 0.0, "max": 20.0},
    }
    payload["plan"]["initial_slope_kg_per_day"] = -0.05
    return payload


SCHEDULE = [{"from_day": 0, "energy_intake_kcal": 3000.0, "activity_delta": 2.0}]
ROUTES: dict[str, Route] = {
    "put-day": ("PUT", "/days/{d1}", "/v1/subjects/{subject_id}/days/{day}",
                lambda s: _valid_day()),
    "put-day-kcal": ("PUT", "/days/{d1}", "/v1/subjects/{subject_id}/days/{day}",
                     lambda s: {"weight_kg": 99.5, "physical_activity_kcal": 300.0}),
    "batch": ("POST", "/days", "/v1/subjects/{subject_id}/days",
              lambda s: {"days": [{"date": _day(s, 1), **_valid_day()}]}),
    "dxa": ("POST", "/measurements", "/v1/subjects/{subject_id}/measurements",
            lambda s: {"date": _day(s, 1), "method": "dxa", "fat_mass_kg": 29.0,
                       "lean_mass_kg": 45.0}),
    "subject": ("POST", "/v1/subjects", "/v1/subjects", _valid_subject),
    "forecast": ("POST", "/v1/forecast", "/v1/forecast",
                 lambda s: {"baseline": {"weight_kg": 100.0, "fat_mass_kg": 30.0,
                                         "lean_mass_kg": 45.0, "ecf_kg": 25.0,
                                         "energy_intake_kcal": 3500.0, "activity_delta": 1.0},
                            "days": 3, "schedule": SCHEDULE, "model": "paper"}),
    "forecast-hall": ("POST", "/v1/forecast", "/v1/forecast",
                      lambda s: {"baseline": {"weight_kg": 100.0, "fat_mass_kg": 30.0,
                                              "energy_intake_kcal": 3500.0},
                                 "days": 3, "model": "hall",
                                 "person": {"sex": "male", "age_years": 40.0, "height_m": 1.8}}),
    "subject-forecast": ("POST", "/forecast", "/v1/subjects/{subject_id}/forecast",
                         lambda s: {"days": 3, "schedule": SCHEDULE, "model": "paper"}),
    "device-token": ("POST", "/device-tokens", "/v1/subjects/{subject_id}/device-tokens",
                     lambda s: {"name": "phone", "expires_in_days": 30}),
}  # fmt: skip


# the schema, read from the OpenAPI document


def _resolve(doc: Schema, schema: Schema) -> Schema:
    while "$ref" in schema:
        schema = doc["components"]["schemas"][schema["$ref"].rsplit("/", 1)[-1]]
    return schema


def _alternatives(doc: Schema, schema: Schema) -> tuple[list[Schema], bool]:
    """The schema's non-null alternatives, and whether null is allowed."""
    schema = _resolve(doc, schema)
    alternatives = [_resolve(doc, a) for a in schema.get("anyOf", schema.get("oneOf", [schema]))]
    nullable = any(a.get("type") == "null" for a in alternatives)
    return [a for a in alternatives if a.get("type") != "null"], nullable


def _fields(doc: Schema, schema: Schema, body: Any, path: Path = ()) -> Iterator[
    tuple[Path, list[Schema], bool]
]:  # fmt: skip
    """Every field of ``body`` (at any depth, the first item of a list) with its schema."""
    alternatives, nullable = _alternatives(doc, schema)
    if path:
        yield path, alternatives, nullable
    if len(alternatives) != 1:
        return
    only = alternatives[0]
    if only.get("type") == "object" and isinstance(body, dict):
        for key, value in body.items():
            yield from _fields(doc, only["properties"][key], value, (*path, key))
    elif only.get("type") == "array" and isinstance(body, list) and body:
        yield from _fields(doc, only["items"], body[0], (*path, 0))


# values a schema refuses

not_a_number = (
    st.text(max_size=4)
    | st.booleans()
    | st.lists(st.integers(0, 9), max_size=2)
    | st.dictionaries(st.text(LETTERS, max_size=3), st.integers(0, 9), max_size=1)
)
not_a_string = (
    st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=False, allow_infinity=False, width=32)
    | st.booleans()
    | st.lists(st.text(LETTERS, max_size=2), max_size=2)
)
not_a_container = st.integers(0, 9) | st.text(LETTERS, max_size=3) | st.booleans()
not_dates = st.sampled_from(["2026-02-30", "2026-13-01", "20260101", "yesterday", "01/02/2026"])


def _out_of_range(schema: Schema, integer: bool) -> list[st.SearchStrategy[Any]]:
    """Numbers just beyond (and far beyond) each bound of ``schema``."""
    low, high = schema.get("minimum"), schema.get("maximum")
    above, below = schema.get("exclusiveMinimum"), schema.get("exclusiveMaximum")
    far = 10**6
    found: list[st.SearchStrategy[Any]] = []
    if integer:
        if low is not None:
            found.append(st.integers(low - far, math.ceil(low) - 1))
        if above is not None:
            found.append(st.integers(above - far, math.floor(above)))
        if high is not None:
            found.append(st.integers(math.floor(high) + 1, high + far))
        if below is not None:
            found.append(st.integers(math.ceil(below), below + far))
        return found
    floats = partial(st.floats, allow_nan=False, allow_infinity=False)
    if low is not None:
        found.append(floats(low - far, low, exclude_max=True))
    if above is not None:
        found.append(floats(above - far, above))
    if high is not None:
        found.append(floats(high, high + far, exclude_min=True))
    if below is not None:
        found.append(floats(below, below + far))
    return found


def bad_values(alternatives: list[Schema], nullable: bool) -> st.SearchStrategy[Any] | None:
    """Values every alternative of a field refuses (None if none can be told apart)."""
    options: list[st.SearchStrategy[Any]] = [] if nullable else [st.none()]
    if len(alternatives) == 1:
        schema = alternatives[0]
        kind = schema.get("type")
        if kind == "number":
            options += [not_a_number, st.sampled_from(NON_FINITE), *_out_of_range(schema, False)]
        elif kind == "integer":
            low, high = schema.get("minimum", -(10**6)), schema.get("maximum", 10**6)
            fractions = st.floats(low, high, allow_nan=False).filter(lambda x: x != int(x))
            options += [not_a_number, fractions, *_out_of_range(schema, True)]
        elif kind == "string":
            options.append(not_a_string)
            if "enum" in schema:
                options.append(st.text(LETTERS, min_size=1, max_size=8).filter(
                    lambda s, e=schema["enum"]: s not in e))  # fmt: skip
            if "maxLength" in schema:
                n = schema["maxLength"]
                options.append(st.text(LETTERS, min_size=n + 1, max_size=n + 20))
            if schema.get("minLength", 0) >= 1:
                options.append(st.sampled_from(["", "   "]))  # blanks are stripped
            if schema.get("format") == "date":
                options += [not_dates, st.text(LETTERS, min_size=1, max_size=10)]
        elif kind in ("object", "array"):
            options.append(not_a_container)
            if kind == "array" and schema.get("minItems", 0) >= 1:
                options.append(st.just([]))
    return st.one_of(options) if options else None


def _cases(doc: Schema, route: Route, subject: dict[str, Any]) -> st.SearchStrategy[
    tuple[Path, Any, Path]
]:  # fmt: skip
    """(where, the value put there, the error location expected) for ``route``."""
    method, _, openapi_path, body_of = route
    operation = doc["paths"][openapi_path][method.lower()]
    schema = operation["requestBody"]["content"]["application/json"]["schema"]
    body = body_of(subject)
    strategies = []
    for path, alternatives, nullable in _fields(doc, schema, body):
        values = bad_values(alternatives, nullable)
        if values is not None:
            strategies.append(st.tuples(st.just(path), values, st.just(("body", *path))))
    objects = [((), _alternatives(doc, schema)[0])] + [
        (path, alternatives)
        for path, alternatives, _ in _fields(doc, schema, body)
        if len(alternatives) == 1 and alternatives[0].get("type") == "object"
    ]
    for path, (object_schema, *_) in objects:
        known = set(object_schema.get("properties", {}))
        names = (
            st.text(string.ascii_lowercase + "_", max_size=12)
            .map(lambda tail: f"x{tail}")  # never a __TOKEN__ of RAW_TOKEN
            .filter(lambda name, known=known: name not in known)
        )
        strategies.append(
            names.map(lambda name, path=path: ((*path, name), 1, ("body", *path, name)))
        )
    return st.one_of(strategies)


def _put(body: Any, path: Path, value: Any) -> Any:
    body = json.loads(json.dumps(body))
    target = body
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = value
    return body


@pytest.fixture(scope="session")
def openapi(app: FastAPI) -> Schema:
    return app.openapi()


@pytest.mark.parametrize("name", sorted(ROUTES))
def test_the_valid_bodies_are_valid(
    client: TestClient, clinician_token: str, subject: dict[str, Any], name: str
) -> None:
    # the generated cases change these bodies in one place each: they must be valid as they are
    method, path, _, body_of = ROUTES[name]
    url = path if path.startswith("/v1/") else f"/v1/subjects/{subject['id']}{path}"
    response = client.request(
        method, url.replace("{d1}", _day(subject, 1)), json=body_of(subject),
        headers=bearer(clinician_token),
    )  # fmt: skip
    assert response.status_code in (200, 201), response.text


@pytest.mark.parametrize("name", sorted(ROUTES))
@given(data=st.data())
def test_a_generated_bad_field_is_422_naming_it_and_stores_nothing(
    client: TestClient,
    clinician_token: str,
    subject: dict[str, Any],
    db_session: Session,
    openapi: Schema,
    name: str,
    data: st.DataObject,
) -> None:
    route = ROUTES[name]
    method, path, _, body_of = route
    where, value, loc = data.draw(_cases(openapi, route, subject), label="case")
    body = _put(body_of(subject), where, value)
    content = RAW_TOKEN.sub(r"\1", json.dumps(body)).encode()
    note(content.decode())
    url = path if path.startswith("/v1/") else f"/v1/subjects/{subject['id']}{path}"
    before = _counts(db_session)
    response = client.request(
        method,
        url.replace("{d1}", _day(subject, 1)),
        content=content,
        headers={**bearer(clinician_token), "Content-Type": "application/json"},
    )
    problem = assert_problem(response, 422, "/problems/validation-error")
    locs = [tuple(loc) for loc in error_locs(problem)]
    assert any(found[: len(loc)] == loc for found in locs), (loc, locs)
    assert _counts(db_session) == before
