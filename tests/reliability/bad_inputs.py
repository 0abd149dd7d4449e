"""The bad-input catalogue (issue 4, item 4): requests every route must refuse with a 422
naming the field. Compact on purpose, one case a line.

A body is JSON, or a ``bytes`` object sent as is (non-finite numbers, broken JSON), or
``None`` for no body at all. ``{d0}``..``{d2}`` are days from the baseline, ``{before}`` the
day before it, ``{ahead}`` two days after today, ``{cap}`` the first day past the history
cap (``app.limits.MAX_HISTORY_DAYS`` after the baseline). A subject case's body is merged into a
valid subject (one level down), so it changes only what it names. ``loc`` is dotted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Bad:
    name: str
    method: str
    path: str  # under /v1/subjects/{id} unless it starts with /v1/
    body: Any
    loc: tuple[str | int, ...]


def _loc(dotted: str) -> tuple[str | int, ...]:
    return tuple(int(p) if p.isdigit() else p for p in dotted.split("."))


NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e309")
DXA = {"date": "{d1}", "method": "dxa"}
FORECAST_BASE = {"weight_kg": 100, "fat_mass_kg": 30, "energy_intake_kcal": 3500}

PUT_DAY: dict[str, tuple[Any, str]] = {
    **{f"weight-{r}": (f'{{"weight_kg": {r}}}'.encode(), "body.weight_kg") for r in NON_FINITE},
    **{
        f"intake-{r}": (f'{{"energy_intake_kcal": {r}}}'.encode(), "body.energy_intake_kcal")
        for r in NON_FINITE
    },
    "weight-huge-int": (b'{"weight_kg": 1' + b"0" * 400 + b"}", "body.weight_kg"),
    "weight-string": ({"weight_kg": "99.5"}, "body.weight_kg"),
    "weight-bool": ({"weight_kg": True}, "body.weight_kg"),
    "weight-object": ({"weight_kg": {"kg": 99}}, "body.weight_kg"),
    "weight-list": ({"weight_kg": [99.0]}, "body.weight_kg"),
    "weight-zero": ({"weight_kg": 0}, "body.weight_kg"),
    "weight-negative": ({"weight_kg": -99.0}, "body.weight_kg"),
    "weight-19.99": ({"weight_kg": 19.99}, "body.weight_kg"),
    "weight-400.01": ({"weight_kg": 400.01}, "body.weight_kg"),
    "intake-negative": ({"energy_intake_kcal": -0.5}, "body.energy_intake_kcal"),
    "intake-15000.1": ({"energy_intake_kcal": 15000.1}, "body.energy_intake_kcal"),
    "intake-string": ({"energy_intake_kcal": "3000"}, "body.energy_intake_kcal"),
    "delta-negative": ({"activity_delta": -0.1}, "body.activity_delta"),
    "delta-101": ({"activity_delta": 101}, "body.activity_delta"),
    "pa-negative": ({"physical_activity_kcal": -5}, "body.physical_activity_kcal"),
    "both-activities": (
        {"activity_delta": 2.0, "physical_activity_kcal": 100.0},
        "body.physical_activity_kcal",
    ),
    "carbs-negative": ({"carbohydrate_g": -1}, "body.carbohydrate_g"),
    "fat-2001": ({"fat_g": 2001}, "body.fat_g"),
    "protein-string": ({"protein_g": "x"}, "body.protein_g"),
    "note-empty": ({"note": ""}, "body.note"),
    "note-501": ({"note": "n" * 501}, "body.note"),
    "note-number": ({"note": 5}, "body.note"),
    "note-nul": ({"note": "a\u0000b"}, "body.note"),
    "note-escape": ({"note": "a\u001b[31mb"}, "body.note"),
    "note-del": ({"note": "a\u007fb"}, "body.note"),
    "note-c1": ({"note": "a\u0085b"}, "body.note"),
    "note-surrogate": ({"note": "a\ud800b"}, "body.note"),
    "unknown-field": ({"weight_kg": 99.0, "weigth": 1}, "body.weigth"),
    "empty-object": ({}, "body"),
    "no-body": (None, "body"),
    "empty-bytes": (b"", "body"),
    "null": (b"null", "body"),
    "array": ([], "body"),
    "string": ("weight", "body"),
    "broken-json": (b'{"weight_kg": 9', "body"),
    "not-utf8": (b"\xff\xfe\x00{", "body"),
    "jump-from-baseline": ({"weight_kg": 94.5}, "body.weight_kg"),
}
DAY_PATHS: dict[str, tuple[str, str]] = {
    "before-baseline": ("{before}", "path.day"),
    "two-days-ahead": ("{ahead}", "path.day"),
    "date-number": ("20260101", "path.day"),
    "date-zero": ("0", "path.day"),
    "date-impossible": ("2026-02-30", "path.day"),
    "date-words": ("yesterday", "path.day"),
}
POST_DAYS: dict[str, tuple[Any, str]] = {
    "empty": ({"days": []}, "body.days"),
    "not-a-list": ({"days": {}}, "body.days"),
    "missing": ({}, "body.days"),
    "no-date": ({"days": [{"weight_kg": 99.0}]}, "body.days.0.date"),
    "date-number": ({"days": [{"date": 20260101, "weight_kg": 99.0}]}, "body.days.0.date"),
    "date-short": ({"days": [{"date": "2026-1-1", "weight_kg": 99.0}]}, "body.days.0.date"),
    "before-baseline": ({"days": [{"date": "{before}", "weight_kg": 99}]}, "body.days.0.date"),
    "two-days-ahead": ({"days": [{"date": "{ahead}", "weight_kg": 99}]}, "body.days.0.date"),
    "duplicate-date": (
        {"days": [{"date": "{d1}", "weight_kg": 99.0}, {"date": "{d1}", "weight_kg": 99.1}]},
        "body.days.1.date",
    ),
    "one-bad-day": (
        {"days": [{"date": "{d1}", "weight_kg": 99.0}, {"date": "{d2}", "weight_kg": 500.0}]},
        "body.days.1.weight_kg",
    ),
    "jump-inside": (
        {"days": [{"date": "{d1}", "weight_kg": 99.0}, {"date": "{d2}", "weight_kg": 93.0}]},
        "body.days.1.weight_kg",
    ),
    "NaN": (b'{"days": [{"date": "{d1}", "weight_kg": NaN}]}', "body.days.0.weight_kg"),
    "unknown-field": ({"days": [{"date": "{d1}", "mood": 3}]}, "body.days.0.mood"),
    "note-nul": ({"days": [{"date": "{d1}", "note": "a\u0000b"}]}, "body.days.0.note"),
    "too-many": ({"days": [{"date": "{d1}", "weight_kg": 99.0}] * 1001}, "body.days"),
}
POST_DXA: dict[str, tuple[Any, str]] = {
    "fat-above-weight": ({**DXA, "fat_mass_kg": 100.5}, "body.fat_mass_kg"),
    "fat-plus-lean-above-weight": (
        {**DXA, "fat_mass_kg": 40.0, "lean_mass_kg": 61.0},
        "body.lean_mass_kg",
    ),
    "fat-zero": ({**DXA, "fat_mass_kg": 0}, "body.fat_mass_kg"),
    "fat-negative": ({**DXA, "fat_mass_kg": -29.0}, "body.fat_mass_kg"),
    "fat-string": ({**DXA, "fat_mass_kg": "29"}, "body.fat_mass_kg"),
    **{
        f"fat-{r}": (
            f'{{"date": "{{d1}}", "method": "dxa", "fat_mass_kg": {r}}}'.encode(),
            "body.fat_mass_kg",
        )
        for r in NON_FINITE
    },
    "method": ({**DXA, "method": "bia", "fat_mass_kg": 29}, "body.method"),
    "date-number": ({**DXA, "date": 12345, "fat_mass_kg": 29.0}, "body.date"),
    "before-baseline": ({**DXA, "date": "{before}", "fat_mass_kg": 29.0}, "body.date"),
    "two-days-ahead": ({**DXA, "date": "{ahead}", "fat_mass_kg": 29.0}, "body.date"),
    "unknown-field": ({**DXA, "fat_mass_kg": 29.0, "ecf_kg": 20.0}, "body.ecf_kg"),
    "empty": ({}, "body.date"),
}
POST_SUBJECT: dict[str, tuple[Any, str]] = {
    **{
        f"weight-{w}": ({"baseline": {"weight_kg": w}}, "body.baseline.weight_kg")
        for w in (0, -70.0, 19.9, 400.5)
    },
    "weight-NaN": ({"baseline": {"weight_kg": "__NaN__"}}, "body.baseline.weight_kg"),
    "weight-1e309": ({"baseline": {"weight_kg": "__1e309__"}}, "body.baseline.weight_kg"),
    "weight-string": ({"baseline": {"weight_kg": "100"}}, "body.baseline.weight_kg"),
    "fat-above-weight": ({"baseline": {"fat_mass_kg": 100.0}}, "body.baseline.fat_mass_kg"),
    "intake-zero": ({"baseline": {"energy_intake_kcal": 0}}, "body.baseline.energy_intake_kcal"),
    "intake-15001": (
        {"baseline": {"energy_intake_kcal": 15001}},
        "body.baseline.energy_intake_kcal",
    ),
    "date-number": ({"baseline": {"date": 12345}}, "body.baseline.date"),
    "sex": ({"sex": "other"}, "body.sex"),
    "height-string": ({"height_cm": "180"}, "body.height_cm"),
    "target-string": ({"plan": {"target_kg": "70"}}, "body.plan.target_kg"),
    "controller": ({"plan": {"controller": "pid"}}, "body.plan.controller"),
    "bounds-inverted": (
        {"plan": {"bounds": {"energy_intake_kcal": {"min": 3000, "max": 2000}}}},
        "body.plan.bounds.energy_intake_kcal",
    ),
    "unknown-baseline-field": ({"baseline": {"bmi": 30}}, "body.baseline.bmi"),
    "no-plan": ({"plan": None}, "body.plan"),
    "empty": (b"{}", "body.sex"),
    "external-id-spaces": ({"external_id": "a b"}, "body.external_id"),
    "external-id-nul": ({"external_id": "a\u0000b"}, "body.external_id"),
    "baseline-1899-12-31": ({"baseline": {"date": "1899-12-31"}}, "body.baseline.date"),
    "baseline-0001-01-01": ({"baseline": {"date": "0001-01-01"}}, "body.baseline.date"),
    "baseline-two-days-ahead": ({"baseline": {"date": "{ahead}"}}, "body.baseline.date"),
    "baseline-2100-01-01": ({"baseline": {"date": "2100-01-01"}}, "body.baseline.date"),
    "baseline-9999-12-31": ({"baseline": {"date": "9999-12-31"}}, "body.baseline.date"),
    "birth-1899-12-31": ({"birth_date": "1899-12-31"}, "body.birth_date"),
    "target-past-the-cap": ({"plan": {"target_date": "{cap}"}}, "body.plan.target_date"),
    "target-before-baseline": ({"plan": {"target_date": "{before}"}}, "body.plan.target_date"),
}
PATCH_SUBJECT: dict[str, tuple[Any, str]] = {
    "empty": ({}, "body"),
    "height": ({"height_cm": 10.0}, "body.height_cm"),
    "clear-sex": ({"sex": None}, "body"),
    "unknown": ({"weight_kg": 90.0}, "body.weight_kg"),
    "external-id-nul": ({"external_id": "p\u0000"}, "body.external_id"),
    "birth-1899-12-31": ({"birth_date": "1899-12-31"}, "body.birth_date"),
    "target-past-the-cap": (
        {
            "plan": {
                "output": "body_mass",
                "controller": "tdc",
                "target_kg": 90.0,
                "target_date": "{cap}",
            }
        },
        "body.plan.target_date",
    ),
    "target-nan": (
        b'{"plan": {"output": "body_mass", "controller": "tdc", "target_kg": NaN,'
        b' "target_date": "2030-01-01"}}',
        "body.plan.target_kg",
    ),
}
OTHER: list[Bad] = [
    Bad("device-name-empty", "POST", "/device-tokens", {"name": ""}, _loc("body.name")),
    Bad("device-days-string", "POST", "/device-tokens", {"expires_in_days": "30"},
        _loc("body.expires_in_days")),
    Bad("device-days-30.5", "POST", "/device-tokens", {"expires_in_days": 30.5},
        _loc("body.expires_in_days")),
    Bad("device-name-nul", "POST", "/device-tokens", {"name": "my\u0000phone"},
        _loc("body.name")),
    Bad("device-name-line-feed", "POST", "/device-tokens", {"name": "my\nphone"},
        _loc("body.name")),
    Bad("forecast-days-3651", "POST", "/v1/forecast", {"baseline": FORECAST_BASE, "days": 3651},
        _loc("body.days")),
    Bad("forecast-days-730.5", "POST", "/v1/forecast", {"baseline": FORECAST_BASE, "days": 730.5},
        _loc("body.days")),
    Bad("forecast-days-1e309", "POST", "/v1/forecast",
        b'{"baseline": {"weight_kg": 100, "fat_mass_kg": 30, "energy_intake_kcal": 3500},'
        b' "days": 1e309}', _loc("body.days")),
    Bad("forecast-from-day-3651", "POST", "/v1/forecast",
        {"baseline": FORECAST_BASE, "days": 3,
         "schedule": [{"from_day": 3651, "energy_intake_kcal": 3000, "activity_delta": 0}]},
        _loc("body.schedule.0.from_day")),
    Bad("subject-forecast-days-731", "POST", "/forecast", {"days": 731}, _loc("body.days")),
    Bad("subject-forecast-days-730.5", "POST", "/forecast", {"days": 730.5}, _loc("body.days")),
    Bad("subject-forecast-days-string", "POST", "/forecast", {"days": "30"}, _loc("body.days")),
    Bad("forecast-NaN", "POST", "/v1/forecast",
        b'{"baseline": {"weight_kg": NaN, "fat_mass_kg": 30, "energy_intake_kcal": 3500},'
        b' "days": 3}', _loc("body.baseline.weight_kg")),
    Bad("forecast-fat-above-weight", "POST", "/v1/forecast",
        {"baseline": {**FORECAST_BASE, "fat_mass_kg": 101}, "days": 3}, _loc("body.baseline")),
    Bad("forecast-days-zero", "POST", "/v1/forecast", {"baseline": FORECAST_BASE, "days": 0},
        _loc("body.days")),
    Bad("forecast-unknown-field", "POST", "/v1/forecast",
        {"baseline": FORECAST_BASE, "days": 3, "noise": 1}, _loc("body.noise")),
    Bad("forecast-weight-string", "POST", "/v1/forecast",
        {"baseline": {**FORECAST_BASE, "weight_kg": "100"}, "days": 3},
        _loc("body.baseline.weight_kg")),
    Bad("forecast-delta-bool", "POST", "/v1/forecast",
        {"baseline": FORECAST_BASE, "days": 3,
         "schedule": [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": False}]},
        _loc("body.schedule.0.activity_delta")),
]  # fmt: skip


def catalogue() -> list[Bad]:
    cases = [Bad(f"day-{n}", "PUT", "/days/{d1}", b, _loc(loc)) for n, (b, loc) in PUT_DAY.items()]
    cases += [
        Bad(f"day-{n}", "PUT", f"/days/{day}", {"weight_kg": 99.0}, _loc(loc))
        for n, (day, loc) in DAY_PATHS.items()
    ]
    cases += [Bad(f"batch-{n}", "POST", "/days", b, _loc(loc)) for n, (b, loc) in POST_DAYS.items()]
    cases += [
        Bad(f"dxa-{n}", "POST", "/measurements", b, _loc(loc)) for n, (b, loc) in POST_DXA.items()
    ]
    cases += [
        Bad(f"subject-{n}", "POST", "/v1/subjects", b, _loc(loc))
        for n, (b, loc) in POST_SUBJECT.items()
    ]
    cases += [Bad(f"patch-{n}", "PATCH", "", b, _loc(loc)) for n, (b, loc) in PATCH_SUBJECT.items()]
    return cases + OTHER


CASES = catalogue()
