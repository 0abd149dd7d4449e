"""Units at the edge: every figure of every JSON response, CSV and FHIR export read in kg and
kcal and again in lb and kJ (``?units=lb,kJ``, or the subject's preferred units) names its unit
and converts back to the SI figure; requests may send figures in lb and kJ under those names;
errors name the field and the unit the client used, and change nothing.

The oracle is written here, apart from app.core.units: the two definitions (1 lb = 0.45359237 kg,
1 kcal = 4.184 kJ) and the decimals each unit keeps, checked within the rounding both figures
carry. A walk over the OpenAPI document's response schemas lists every field named with a unit,
so a field added later is in the round trip or fails it."""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator
from datetime import date, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import BaseModel

from app.core.units import Units
from app.schemas.common import ReadModel, units_context
from tests.support import assert_problem, bearer, subject_payload

KG_PER_LB = 0.45359237
KJ_PER_KCAL = 4.184
BOTH = {"units": "lb,kJ"}
VALIDATION = "/problems/validation-error"
# SI suffix -> (other suffix, SI units per other unit, decimals: SI, other)
SUFFIXES = {
    "_kg_per_day": ("_lb_per_day", KG_PER_LB, 4, 3),
    "_kg": ("_lb", KG_PER_LB, 3, 2),
    "_kcal": ("_kj", 1 / KJ_PER_KCAL, 1, 0),
}


def _si_suffix(name: str) -> str | None:
    return next((s for s in SUFFIXES if name.endswith(s)), None)


def _other_name(name: str) -> str:
    suffix = _si_suffix(name)
    assert suffix is not None
    return name[: -len(suffix)] + SUFFIXES[suffix][0]


def explained_in_units(si: str, other: str, where: str) -> None:
    """A recommendation's sentences are made in the response's units: every mass and energy
    the SI text tells is told in lb and kJ, the words around them the same."""
    assert isinstance(other, str), where
    assert ("kg" in si) == ("lb" in other), (where, si, other)
    assert ("kcal" in si) == ("kJ" in other), (where, si, other)
    assert " kg" not in other, (where, other)
    assert "kcal" not in other, (where, other)
    words = re.compile(r"[\d,.]+ (kg|lb|kcal|kJ)")
    assert words.sub("#", si) == words.sub("#", other), (where, si, other)


class Walk:
    """The SI names met in the responses walked, and how many figures were compared."""

    def __init__(self) -> None:
        self.names: set[str] = set()
        self.figures = 0
        self.volatile: set[str] = set()  # members two answers may differ in (a write's time)

    def pair(self, si: Any, other: Any, where: str = "", suffix: str | None = None) -> None:
        """``other`` is ``si`` in lb and kJ: the same tree, every SI-named member renamed and
        converted, an unnamed member under one (``min``) converted with it, the rest equal."""
        if isinstance(si, dict):
            assert isinstance(other, dict), where
            expected = set()
            for key, value in si.items():
                own = _si_suffix(key)
                name = key if own is None else _other_name(key)
                expected.add(name)
                assert name in other, f"{where}.{key}: {name} missing in {sorted(other)}"
                if own is not None:
                    self.names.add(key)
                if key not in self.volatile:
                    self.pair(value, other[name], f"{where}.{name}", own or _kept(key, suffix))
            assert set(other) == expected, f"{where}: {sorted(set(other) ^ expected)}"
        elif isinstance(si, list):
            assert isinstance(other, list), where
            assert len(other) == len(si), where
            for i, (a, b) in enumerate(zip(si, other, strict=True)):
                self.pair(a, b, f"{where}[{i}]", suffix)
        elif isinstance(si, int | float) and not isinstance(si, bool) and suffix is not None:
            self.figure(float(si), other, suffix, where)
        elif where.endswith(".explanation"):
            explained_in_units(si, other, where)
        else:
            assert other == si, f"{where}: {other!r} != {si!r}"

    def figure(self, si: float, other: Any, suffix: str, where: str) -> None:
        _, per, si_places, places = SUFFIXES[suffix]
        assert isinstance(other, int | float), where
        assert not isinstance(other, bool), where
        assert round(other, places) == other, f"{where}: {other} has more than {places} decimals"
        # both figures are rounded: the SI one to its decimals, the other to its own
        slack = 0.5 * 10**-si_places / per + 0.5 * 10**-places + 1e-9
        assert abs(other - si / per) <= slack, f"{where}: {other} is not {si / per}"
        assert abs(other * per - si) <= slack * per, where
        self.figures += 1


def _kept(key: str, suffix: str | None) -> str | None:
    """An unnamed member (``min``) takes its parent's unit; a named one without a unit none."""
    return suffix if re.fullmatch(r"[a-z]+", key) and key in ("min", "max") else None


def _schema_names(document: dict[str, Any]) -> set[str]:
    """Every SI-named property of every JSON response schema (refs followed)."""
    components = document["components"]["schemas"]
    seen: set[str] = set()
    names: set[str] = set()

    def visit(schema: Any) -> None:
        if isinstance(schema, dict):
            ref = schema.get("$ref")
            if isinstance(ref, str):
                target = ref.rsplit("/", 1)[-1]
                if target not in seen:
                    seen.add(target)
                    visit(components[target])
                return
            for name, prop in schema.get("properties", {}).items():
                if _si_suffix(name):
                    names.add(name)
                visit(prop)
            for key in ("items", "anyOf", "allOf", "oneOf", "additionalProperties"):
                inner = schema.get(key)
                for part in inner if isinstance(inner, list) else [inner]:
                    visit(part)

    for operations in document["paths"].values():
        for operation in operations.values():
            for status, response in operation.get("responses", {}).items():
                if status.startswith("2"):
                    visit(response.get("content", {}).get("application/json", {}).get("schema"))
    return names


# a subject with a history: days in kg and kcal, a DXA result, a recommendation


def _day(subject: dict[str, Any], offset: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


@pytest.fixture
def history(client: TestClient, clinician_token: str, subject: dict[str, Any]) -> dict[str, Any]:
    auth = bearer(clinician_token)
    base = f"/v1/subjects/{subject['id']}"
    days = [
        {"date": _day(subject, i), "weight_kg": 100.0 - 0.15 * i,
         "energy_intake_kcal": 3100.0 + 7 * i, "activity_delta": 2.0 + 0.1 * i}
        for i in range(1, 15)
    ]  # fmt: skip
    days[3]["physical_activity_kcal"] = days[3].pop("activity_delta") * 100
    batch = client.post(
        f"{base}/days", json={"days": days}, headers={**auth, "Idempotency-Key": "batch-1"}
    )
    assert batch.status_code == 200, batch.text
    dxa = {"date": _day(subject, 10), "method": "dxa", "fat_mass_kg": 29.1, "lean_mass_kg": 44.9}
    scan = client.post(
        f"{base}/measurements", json=dxa, headers={**auth, "Idempotency-Key": "dxa-1"}
    )
    assert scan.status_code == 201, scan.text
    return {"auth": auth, "base": base, "days": days, "dxa": dxa, "subject": subject}


def _get(client: TestClient, url: str, auth: dict[str, str], **params: str) -> Any:
    response = client.get(url, headers=auth, params=params)
    assert response.status_code == 200, response.text
    return response.json()


def test_every_json_figure_round_trips_through_lb_and_kj(
    client: TestClient, history: dict[str, Any]
) -> None:
    auth, base = history["auth"], history["base"]
    walk = Walk()
    reads = [
        base, "/v1/subjects", f"{base}/days", f"{base}/estimates", f"{base}/measurements",
        f"{base}/recommendation", f"{base}/recommendations", f"{base}/reference",
        f"{base}/estimates/change", f"{base}/measurements/change",
    ]  # fmt: skip
    for url in reads:
        walk.pair(_get(client, url, auth), _get(client, url, auth, **BOTH), url)
    # writes: a replay of the same Idempotency-Key in other units is the stored answer converted
    replays = [
        (f"{base}/days", {"days": history["days"]}, "batch-1", 200),
        (f"{base}/measurements", history["dxa"], "dxa-1", 201),
    ]
    for url, body, key, status in replays:
        first = client.post(url, json=body, headers={**auth, "Idempotency-Key": key})
        again = client.post(url, json=body, headers={**auth, "Idempotency-Key": key}, params=BOTH)
        assert (first.status_code, again.status_code) == (status, status), again.text
        assert again.headers["Idempotent-Replayed"] == "true"
        walk.pair(first.json(), again.json(), url)
    # a day written again with the same values answers the same day, estimate and advice
    day = history["days"][-1]
    one = {k: v for k, v in day.items() if k != "date"}
    put_si = client.put(f"{base}/days/{day['date']}", json=one, headers=auth)
    put_other = client.put(f"{base}/days/{day['date']}", json=one, headers=auth, params=BOTH)
    assert put_si.status_code == put_other.status_code == 200, put_other.text
    walk.volatile = {"updated_at"}
    walk.pair(put_si.json(), put_other.json(), "put_day")
    walk.volatile = set()
    for url, body in (
        (f"{base}/forecast", {"days": 20}),
        ("/v1/forecast", {**_forecast_body(), "days": 20}),
        (f"{base}/forecast", {"days": 10, "schedule": [
            {"from_day": 0, "energy_intake_kcal": 2900.0, "activity_delta": 3.0}]}),
    ):  # fmt: skip
        si = client.post(url, json=body, headers=auth)
        other = client.post(url, json=body, headers=auth, params=BOTH)
        assert si.status_code == other.status_code == 200, other.text
        walk.pair(si.json(), other.json(), url)
    # every field a JSON response may hold with a unit in its name was met, and converted
    document = client.get("/openapi.json").json()
    missing = _schema_names(document) - walk.names
    assert not missing, f"response fields never round-tripped: {sorted(missing)}"
    assert walk.figures > 500, walk.figures


def _forecast_body() -> dict[str, Any]:
    return {
        "baseline": {"weight_kg": 100.0, "fat_mass_kg": 30.0, "lean_mass_kg": 45.0,
                     "ecf_kg": 25.0, "energy_intake_kcal": 3500.0},
        "schedule": [{"from_day": 0, "energy_intake_kcal": 3000.0, "activity_delta": 4.0}],
    }  # fmt: skip


def test_a_response_holds_no_si_name_when_both_units_are_named(
    client: TestClient, history: dict[str, Any]
) -> None:
    """Nothing in a converted answer still says kg or kcal in its name (a field whose unit the
    mechanism does not know would show here)."""
    auth, base = history["auth"], history["base"]

    def names(tree: Any) -> Iterator[str]:
        if isinstance(tree, dict):
            for key, value in tree.items():
                yield key
                yield from names(value)
        elif isinstance(tree, list):
            for value in tree:
                yield from names(value)

    for url in (base, f"{base}/estimates", f"{base}/recommendations", f"{base}/days"):
        found = [n for n in names(_get(client, url, auth, **BOTH)) if re.search(r"_kg|_kcal", n)]
        assert not found, (url, found)


@pytest.mark.parametrize("url", ["days", "estimates", "recommendations", "reference"])
def test_csv_exports_round_trip_through_lb_and_kj(
    client: TestClient, history: dict[str, Any], url: str
) -> None:
    auth, base = history["auth"], history["base"]

    def rows(**params: str) -> tuple[list[str], list[dict[str, str]]]:
        response = client.get(f"{base}/{url}", headers=auth, params={"format": "csv", **params})
        assert response.status_code == 200, response.text
        reader = csv.DictReader(io.StringIO(response.text))
        return list(reader.fieldnames or []), list(reader)

    si_columns, si_rows = rows()
    other_columns, other_rows = rows(**BOTH)
    assert len(si_rows) == len(other_rows) > 0
    compared = 0
    renamed = {c: _csv_other(c) for c in si_columns}
    assert other_columns == list(renamed.values())
    for si_row, other_row in zip(si_rows, other_rows, strict=True):
        for column, other_column in renamed.items():
            a, b = si_row[column], other_row[other_column]
            suffix = _csv_suffix(column)
            if column == "explanation":
                explained_in_units(a, b, f"{url}.{column}")
                continue
            if suffix is None or a == "":
                assert a == b, (column, a, b)
                continue
            Walk().figure(float(a), float(b), suffix, f"{url}.{column}")
            compared += 1
    assert compared >= len(si_rows), compared


def _csv_suffix(column: str) -> str | None:
    """A flattened column's unit (``bounds_energy_intake_kcal_min``: kcal)."""
    for suffix in SUFFIXES:
        if re.search(rf"{suffix}(_min|_max)?$", column):
            return suffix
    return None


def _csv_other(column: str) -> str:
    suffix = _csv_suffix(column)
    if suffix is None:
        return column
    return re.sub(rf"{suffix}(?=(_min|_max)?$)", SUFFIXES[suffix][0], column)


def test_the_fhir_export_is_in_ucum_lb_and_kj(client: TestClient, history: dict[str, Any]) -> None:
    auth, base = history["auth"], history["base"]
    si = _get(client, f"{base}/fhir", auth)
    other = _get(client, f"{base}/fhir", auth, **BOTH)
    by_url = {e["fullUrl"]: e["resource"] for e in other["entry"]}
    codes = {"kg": ("[lb_av]", "_kg"), "kcal/d": ("kJ/d", "_kcal")}
    compared: dict[str, int] = {}
    for entry in si["entry"]:
        quantity = entry["resource"].get("valueQuantity")
        converted = by_url[entry["fullUrl"]].get("valueQuantity")
        if quantity is None:
            continue
        if quantity["code"] not in codes:  # % and kcal/kg/d are no mass or energy
            assert converted == quantity
            continue
        code, suffix = codes[quantity["code"]]
        assert converted["code"] == code
        assert converted["system"] == "http://unitsofmeasure.org"
        Walk().figure(quantity["value"], converted["value"], suffix, entry["fullUrl"])
        compared[code] = compared.get(code, 0) + 1
    assert compared["[lb_av]"] > 20, compared
    assert compared["kJ/d"] >= 10, compared


# the subject's preferred units


def test_a_subject_in_lb_and_kj_is_shown_in_them_unless_a_request_names_others(
    client: TestClient, clinician_token: str
) -> None:
    auth = bearer(clinician_token)
    payload = subject_payload(preferred_units={"mass": "lb", "energy": "kJ"})
    created = client.post("/v1/subjects", json=payload, headers=auth)
    assert created.status_code == 201, created.text
    body = created.json()
    assert body["preferred_units"] == {"mass": "lb", "energy": "kJ"}
    assert body["baseline"]["weight_lb"] == 220.46
    assert "weight_kg" not in body["baseline"]
    assert body["baseline"]["energy_intake_kj"] == 14644.0
    url = f"/v1/subjects/{body['id']}"
    assert _get(client, url, auth)["plan"]["target_lb"] == 154.32
    mixed = _get(client, url, auth, units="kg")  # mass named, energy still the subject's
    assert mixed["baseline"]["weight_kg"] == 100.0
    assert mixed["baseline"]["energy_intake_kj"] == 14644.0
    assert _get(client, url, auth, units="kcal,kg")["baseline"]["energy_intake_kcal"] == 3500.0
    # a recommendation, and the days list, follow the subject's units too
    put = client.put(f"{url}/days/{_day(body, 1)}", json={"weight_lb": 220.0}, headers=auth)
    assert put.status_code == 200, put.text
    assert put.json()["day"]["weight_lb"] == 220.0
    assert "energy_intake_kj" in put.json()["recommendation"]


def test_a_patch_changes_the_units_sent_and_keeps_the_other(
    client: TestClient, clinician_token: str, subject: dict[str, Any]
) -> None:
    auth = bearer(clinician_token)
    url = f"/v1/subjects/{subject['id']}"
    tag = client.get(url, headers=auth).headers["ETag"]
    patched = client.patch(url, json={"preferred_units": {"energy": "kJ"}}, headers=auth)
    assert patched.status_code == 200, patched.text
    assert patched.json()["preferred_units"] == {"mass": "kg", "energy": "kJ"}
    assert patched.headers["ETag"] != tag
    again = client.patch(url, json={"preferred_units": {"mass": "lb"}}, headers=auth)
    assert again.json()["preferred_units"] == {"mass": "lb", "energy": "kJ"}
    assert again.json()["baseline"]["fat_mass_lb"] == 66.14
    refused = client.patch(url, json={"preferred_units": {"mass": "stone"}}, headers=auth)
    problem = assert_problem(refused, 422, VALIDATION)
    assert problem["errors"][0]["loc"] == ["body", "preferred_units", "mass"]
    assert _get(client, url, auth)["preferred_units"] == {"mass": "lb", "energy": "kJ"}


@pytest.mark.parametrize("units", ["stone", "lb,kg", "kJ,kcal", "lb,kJ,kg"])
def test_unknown_or_clashing_units_are_422_at_the_query(
    client: TestClient, clinician_token: str, subject: dict[str, Any], units: str
) -> None:
    response = client.get(
        f"/v1/subjects/{subject['id']}", headers=bearer(clinician_token), params={"units": units}
    )
    problem = assert_problem(response, 422, VALIDATION)
    assert problem["errors"][0]["loc"] == ["query", "units"]


# requests in lb and kJ


def test_a_subject_and_its_days_sent_in_lb_and_kj_are_stored_as_in_kg_and_kcal(
    client: TestClient, clinician_token: str
) -> None:
    auth = bearer(clinician_token)
    si = subject_payload()
    other = subject_payload()
    b = other["baseline"]
    for name in ("weight_kg", "fat_mass_kg", "lean_mass_kg", "ecf_kg"):
        b[name.replace("_kg", "_lb")] = b.pop(name) / KG_PER_LB
    b["energy_intake_kj"] = b.pop("energy_intake_kcal") * KJ_PER_KCAL
    plan = other["plan"]
    plan["target_lb"] = plan.pop("target_kg") / KG_PER_LB
    plan["initial_slope_lb_per_day"] = -0.05 / KG_PER_LB
    si["plan"]["initial_slope_kg_per_day"] = -0.05
    plan["bounds"] = {"energy_intake_kj": {"min": 3000 * KJ_PER_KCAL, "max": 3500 * KJ_PER_KCAL}}
    si["plan"]["bounds"] = {"energy_intake_kcal": {"min": 3000.0, "max": 3500.0}}
    ids = []
    for payload in (si, other):
        response = client.post("/v1/subjects", json=payload, headers=auth)
        assert response.status_code == 201, response.text
        ids.append(response.json()["id"])
    days_si = [{"date": _day(response.json(), i), "weight_kg": 99.8 - 0.2 * i,
                "energy_intake_kcal": 3050.0} for i in range(1, 6)]  # fmt: skip
    days_other = [
        {"date": d["date"], "weight_lb": d["weight_kg"] / KG_PER_LB,
         "energy_intake_kj": d["energy_intake_kcal"] * KJ_PER_KCAL}
        for d in days_si
    ]  # fmt: skip
    for subject_id, days in zip(ids, (days_si, days_other), strict=True):
        response = client.post(f"/v1/subjects/{subject_id}/days", json={"days": days[:4]},
                               headers=auth)  # fmt: skip
        assert response.status_code == 200, response.text
        one = {k: v for k, v in days[4].items() if k != "date"}
        response = client.put(f"/v1/subjects/{subject_id}/days/{days[4]['date']}", json=one,
                              headers=auth)  # fmt: skip
        assert response.status_code == 200, response.text
        dxa = {"date": days[4]["date"], "method": "dxa"}
        dxa |= {"fat_mass_kg": 29.5} if subject_id == ids[0] else {"fat_mass_lb": 29.5 / KG_PER_LB}
        response = client.post(f"/v1/subjects/{subject_id}/measurements", json=dxa, headers=auth)
        assert response.status_code == 201, response.text
    for tail in ("", "/days", "/estimates", "/measurements", "/recommendation"):
        a, b = (_get(client, f"/v1/subjects/{i}{tail}", auth) for i in ids)
        _same_figures(a, b, tail)


def _same_figures(a: Any, b: Any, where: str) -> None:
    """Two SI answers of two subjects given the same figures in other units: equal figures."""
    skip = {"id", "external_id", "created_at", "updated_at", "issued_at", "measurement_id"}
    if isinstance(a, dict):
        assert set(a) == set(b), where
        for key in a:
            if key not in skip:
                _same_figures(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for x, y in zip(a, b, strict=True):
            _same_figures(x, y, where)
    elif isinstance(a, float):
        assert b == pytest.approx(a, abs=2e-3), where
    else:
        assert a == b, where


def _days_stored(client: TestClient, base: str, auth: dict[str, str]) -> Any:
    return _get(client, f"{base}/days", auth)["items"]


@pytest.mark.parametrize(
    ("body", "loc", "words"),
    [
        ({"weight_lb": 900.0}, ["body", "weight_lb"], "less than or equal to 881.84 lb"),
        ({"weight_lb": 40.0}, ["body", "weight_lb"], "greater than or equal to 44.1 lb"),
        ({"energy_intake_kj": 70000}, ["body", "energy_intake_kj"], "62760 kJ"),
        ({"physical_activity_kj": -1}, ["body", "physical_activity_kj"], "0 kJ"),
        ({"weight_lb": "heavy"}, ["body", "weight_lb"], "number"),
        ({"weight_lb": 200.0, "weight_kg": 90.0}, ["body"], "give weight_kg or weight_lb"),
    ],
)
def test_a_bad_day_in_lb_or_kj_names_the_unit_sent_and_changes_nothing(
    client: TestClient, history: dict[str, Any], body: dict[str, Any], loc: list[Any], words: str
) -> None:
    auth, base = history["auth"], history["base"]
    before = _days_stored(client, base, auth)
    response = client.put(f"{base}/days/{_day(history['subject'], 15)}", json=body, headers=auth)
    problem = assert_problem(response, 422, VALIDATION)
    assert problem["errors"][0]["loc"] == loc, problem
    assert words in problem["errors"][0]["msg"], problem
    assert _days_stored(client, base, auth) == before


def test_a_bad_day_of_a_batch_in_kj_is_located_in_kj(
    client: TestClient, history: dict[str, Any]
) -> None:
    auth, base = history["auth"], history["base"]
    before = _days_stored(client, base, auth)
    days = [
        {"date": _day(history["subject"], 15), "weight_lb": 215.0},
        {"date": _day(history["subject"], 16), "energy_intake_kj": 62761},
    ]
    problem = assert_problem(
        client.post(f"{base}/days", json={"days": days}, headers=auth), 422, VALIDATION
    )
    assert problem["errors"] == [
        {"loc": ["body", "days", 1, "energy_intake_kj"],
         "msg": "Input should be less than or equal to 62760 kJ"}
    ]  # fmt: skip
    assert problem["detail"].startswith("body.days.1.energy_intake_kj:")
    assert _days_stored(client, base, auth) == before


def test_a_weight_jump_in_lb_is_told_in_lb(client: TestClient, history: dict[str, Any]) -> None:
    """The service's own check (over 5 kg from the day before, no note) names the pounds."""
    auth, base = history["auth"], history["base"]
    before = _days_stored(client, base, auth)
    last = history["days"][-1]["weight_kg"]
    jump = (last + 6.0) / KG_PER_LB
    response = client.put(
        f"{base}/days/{_day(history['subject'], 15)}", json={"weight_lb": jump}, headers=auth
    )
    problem = assert_problem(response, 422, VALIDATION)
    error = problem["errors"][0]
    assert error["loc"] == ["body", "weight_lb"], problem
    assert "11.02 lb" in error["msg"], error
    assert " kg" not in error["msg"], error
    assert _days_stored(client, base, auth) == before


def test_a_baseline_in_lb_is_checked_in_lb(client: TestClient, clinician_token: str) -> None:
    payload = subject_payload()
    b = payload["baseline"]
    b["weight_lb"], b["fat_mass_lb"] = 220.0, 230.0
    for name in ("weight_kg", "fat_mass_kg", "lean_mass_kg", "ecf_kg"):
        del b[name]
    payload["plan"]["bounds"] = {"energy_intake_kj": {"min": 0, "max": 70000}}
    response = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    problem = assert_problem(response, 422, VALIDATION)
    errors = {tuple(e["loc"]): e["msg"] for e in problem["errors"]}
    assert errors[("body", "baseline", "fat_mass_lb")] == "must be below weight_lb (220 lb)"
    assert errors[("body", "plan", "bounds", "energy_intake_kj", "max")] == (
        "Input should be less than or equal to 62760 kJ"
    )
    listed = client.get("/v1/subjects", headers=bearer(clinician_token)).json()
    assert listed["total"] == 0


def test_a_dxa_result_in_lb_is_stored_in_kg(client: TestClient, history: dict[str, Any]) -> None:
    auth, base = history["auth"], history["base"]
    bad = {"date": _day(history["subject"], 12), "method": "dxa", "fat_mass_lb": 0}
    problem = assert_problem(
        client.post(f"{base}/measurements", json=bad, headers=auth), 422, VALIDATION
    )
    assert problem["errors"][0] == {
        "loc": ["body", "fat_mass_lb"], "msg": "Input should be greater than 0 lb"
    }  # fmt: skip
    good = {**bad, "fat_mass_lb": 64.0, "lean_mass_lb": 99.0}
    stored = client.post(f"{base}/measurements", json=good, headers=auth)
    assert stored.status_code == 201, stored.text
    assert stored.json()["fat_mass_kg"] == round(64.0 * KG_PER_LB, 3)
    assert stored.json()["lean_mass_kg"] == round(99.0 * KG_PER_LB, 3)


def test_a_stateless_forecast_in_lb_and_kj(client: TestClient, clinician_token: str) -> None:
    auth = bearer(clinician_token)
    body = _forecast_body()
    b = body["baseline"]
    other = {
        "days": 5,
        "baseline": {"weight_lb": b["weight_kg"] / KG_PER_LB, "fat_mass_lb": 30 / KG_PER_LB,
                     "lean_mass_lb": 45 / KG_PER_LB, "ecf_lb": 25 / KG_PER_LB,
                     "energy_intake_kj": 3500 * KJ_PER_KCAL},
        "schedule": [{"from_day": 0, "energy_intake_kj": 3000 * KJ_PER_KCAL,
                      "activity_delta": 4.0}],
    }  # fmt: skip
    si = client.post("/v1/forecast", json={**body, "days": 5}, headers=auth)
    converted = client.post("/v1/forecast", json=other, headers=auth)
    assert si.status_code == converted.status_code == 200, converted.text
    _same_figures(si.json(), converted.json(), "forecast")
    other["baseline"]["weight_lb"] = 10.0
    problem = assert_problem(client.post("/v1/forecast", json=other, headers=auth), 422,
                             VALIDATION)  # fmt: skip
    assert problem["errors"][0]["loc"] == ["body", "baseline", "weight_lb"]
    assert "44.1 lb" in problem["errors"][0]["msg"]


def test_every_route_answering_figures_takes_units(client: TestClient) -> None:
    """A route whose answer holds a figure named with a unit (JSON, CSV or a FHIR Bundle)
    takes the ``units`` parameter: a new route cannot answer in SI only."""
    document = client.get("/openapi.json").json()
    checked, missing = 0, []
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            names = _schema_names({"components": document["components"], "paths": {
                path: {method: operation}}})  # fmt: skip
            if not names and not path.endswith("/fhir"):
                continue
            checked += 1
            if "units" not in {p["name"] for p in operation.get("parameters", [])}:
                missing.append(f"{method.upper()} {path}")
    assert not missing, missing
    assert checked >= 20, checked


def test_openapi_documents_both_names_of_every_figure(client: TestClient) -> None:
    document = client.get("/openapi.json").json()
    schemas = document["components"]["schemas"]
    day = schemas["DayPut"]["properties"]
    assert day["weight_lb"]["anyOf"][0]["maximum"] == 881.84
    assert day["energy_intake_kj"]["anyOf"][0]["maximum"] == 62760.0
    estimate = schemas["EstimateRead"]
    assert "weight_kg" not in estimate.get("required", [])
    assert "weight_lb" in estimate["properties"]
    assert "fat_mass_high_lb" in estimate["properties"]
    assert "residual_slope_lb_per_day" in schemas["RecommendationRead"]["properties"]
    bounds = schemas["PlanBounds"]["properties"]["energy_intake_kj"]["anyOf"][0]["$ref"]
    assert schemas[bounds.rsplit("/", 1)[-1]]["properties"]["max"]["maximum"] == 62760.0
    parameters = document["paths"]["/v1/subjects/{subject_id}/days"]["get"]["parameters"]
    units = next(p for p in parameters if p["name"] == "units")
    assert "lb" in units["description"]
    assert "preferred_units" in units["description"]


def test_the_dashboard_reads_every_figure_by_its_name_in_the_subjects_units() -> None:
    """Its figures come in the subject's preferred units, named with them (units.js ``fig``):
    a figure read as ``x.weight_kg`` would be missing for a subject in pounds. The one place
    that computes in kg and kcal (δ of a day logged in kcal) reads an SI copy and says so."""
    static = Path(__file__).resolve().parents[2] / "app" / "dashboard" / "static"
    raw = re.compile(r"\.[a-z][a-z_]*_(?:kg|kcal)\b")
    found = [
        f"{path.name}:{number}: {line.strip()}"
        for path in sorted(static.glob("*.js"))
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if raw.search(line) and "in kg and kcal" not in line
    ]
    assert not found, found
    units_js = (static / "units.js").read_text()
    assert '"_lb"' in units_js
    assert '"_kj"' in units_js
    assert "0.4535" not in units_js  # names, not factors: the API converts


def test_a_new_figure_is_converted_by_its_name_wherever_it_sits() -> None:
    """The mechanism is the name: a response model added later, a plain model inside it, a
    dict of figures keyed by name (a reason's ``figures``) all convert with no code of their
    own."""

    class Reason(BaseModel):
        code: str
        figures: dict[str, float]
        gap_kg: float

    class Advice(ReadModel):
        energy_intake_kcal: float
        reasons: list[Reason]

    advice = Advice(
        energy_intake_kcal=3000.0,
        reasons=[Reason(code="c", figures={"distance_kg": 2.0, "bias_kcal": 100.0}, gap_kg=1.0)],
    )
    shown = json.loads(advice.model_dump_json(context=units_context(Units("lb", "kJ"))))
    assert shown == {
        "energy_intake_kj": 12552.0,
        "reasons": [
            {"code": "c", "figures": {"distance_lb": 4.41, "bias_kj": 418.0}, "gap_lb": 2.2}
        ],
    }
    assert json.loads(advice.model_dump_json())["reasons"][0]["figures"]["distance_kg"] == 2.0


def test_a_plan_too_fast_in_lb_is_refused_in_lb(client: TestClient, clinician_token: str) -> None:
    """The core's refusal (a rate above the safe limit) is told in the pounds the plan used."""
    payload = subject_payload()
    plan = payload["plan"]
    del plan["target_kg"]
    plan["target_lb"] = 150.0
    plan["target_date"] = _day(payload, 40)
    response = client.post("/v1/subjects", json=payload, headers=bearer(clinician_token))
    problem = assert_problem(response, 422, "/problems/invalid-plan")
    error = problem["errors"][0]
    assert error["loc"] == ["body", "plan", "target_date"]
    assert "lb/week" in error["msg"], error
    assert " kg" not in error["msg"], error
    assert " kg" not in problem["detail"], problem
