"""The OpenAPI document as client generators need it: operation ids that are the route
functions' names (``put_day``, ``create_subject``), the response headers, a description on
every field and an example on every schema.

A field's description is the schema's own when it has one; otherwise the entry for
``Model.field`` or, failing that, for the field's name in ``FIELD_DOCS`` (the API's names
carry their unit and mean one thing everywhere). A schema without examples gets one from a
schema that embeds it, or, for a page, from its item's.
"""

from __future__ import annotations

import copy
import re
from typing import Any

from fastapi.routing import APIRoute

from app.core import units as core_units

FIELD_DOCS: dict[str, str] = {
    "active_bounds": "The bounds the recommendation sits on (ei_min, ei_max, delta_min, "
    "delta_max); empty when none is active",
    "activity_delta": "Activity coefficient delta (kcal/kg/day); physical activity = delta x "
    "body mass",
    "age_years": "Age (years)",
    "baseline": "The subject at steady state on day 0",
    "birth_date": "Date of birth (YYYY-MM-DD)",
    "bounds": "Lower and upper bounds of energy intake and activity",
    "carbohydrate_g": "Carbohydrate intake (g/day)",
    "checks": "Each readiness check and its outcome",
    "controller": "The plan's controller: allocation_fl, allocation_smc, tdc or switching",
    "created_at": "When it was created (UTC)",
    "date": "The calendar day (YYYY-MM-DD)",
    "day": "Days since the baseline",
    "days_since_dxa": "Days since the latest DXA result (null before the first)",
    "detail": "What went wrong in this request",
    "ecf_derived": "True when ECF was derived from the weight, not measured",
    "ecf_kg": "Extracellular fluid mass (kg)",
    "energy_intake_kcal": "Energy intake (kcal/day)",
    "errors": "Every invalid field: where (loc) and why (msg)",
    "estimate": "The observer's estimate for that morning (null before the first)",
    "expires_at": "When the token stops working (UTC; null: never)",
    "expires_in_days": "Days until the token expires (default: the service's setting)",
    "external_id": "The clinic's own identifier of the subject (unique per clinician)",
    "fat_g": "Fat intake (g/day)",
    "fat_mass_kg": "Fat mass (kg)",
    "field": "The request field the error concerns",
    "from_day": "The first day (counted from the start) this item applies to",
    "height_cm": "Height (cm)",
    "height_m": "Height (m)",
    "id": "Identifier (UUID)",
    "initial_slope_kg_per_day": "Planned slope of the output at the start (kg/day)",
    "inputs_assumed": "True when the morning was reached with inputs that were not logged "
    "(the recommendation's were assumed)",
    "instance": "The request path",
    "issued_at": "When the recommendation was issued (UTC)",
    "items": "The items of this page",
    "lean_derived": "True when lean mass was derived from the weight, not measured",
    "lean_mass_kg": "Lean mass (kg)",
    "limit": "The most items a page holds (as asked, within the cap)",
    "loc": "Where the invalid value is: body, query, path or header, then the field path",
    "max": "Upper bound",
    "measured_weight_kg": "The weight logged that morning (null when none was)",
    "method": "Measurement method (dxa)",
    "min": "Lower bound",
    "mode": "schedule (the given inputs) or plan (the plan's controller steers)",
    "model": "The physiology: paper (the three-compartment model) or hall (Hall's adult model)",
    "msg": "Why the value is invalid",
    "name": "Display name",
    "note": "Free text about the day",
    "offset": "Items skipped before this page's first",
    "output": "The steered output: body_mass or fat_mass",
    "output_kg": "The steered output's current value (kg)",
    "person": "Sex, age and height, for Hall's model",
    "physical_activity_kcal": "Physical activity (kcal/day)",
    "plan": "The plan: output, controller, target and bounds",
    "principal_id": "The principal the token belongs to",
    "protein_g": "Protein intake (g/day)",
    "recommendation": "The next recommendation (null while the subject has no plan)",
    "reference_kg": "The plan's reference value for that morning (kg)",
    "request_id": "The request's id, also in the X-Request-ID header",
    "residual_slope_kg_per_day": "The advised input's slope minus the slope the feedback law "
    "asked (kg/day): the change penalty moves the advice a share of the way each day, and the "
    "bounds and safety limits may hold it",
    "role": "admin, clinician or device",
    "schedule": "Intake and activity, piecewise constant from each item's from_day",
    "sex": "female or male",
    "status": "The outcome",
    "target_date": "The date the target is to be reached",
    "target_kg": "The output's target (kg)",
    "title": "The problem type's fixed title",
    "token": "The bearer token's secret, shown only in this response",
    "total": "Every item of the list, over all pages",
    "type": "The problem type: a URI of this service describing it",
    "updated_at": "When it last changed (UTC)",
    "version": "Version number, from 1",
    "weight_kg": "Body mass (kg)",
}
MODEL_FIELD_DOCS: dict[str, str] = {
    "DayBatch.days": "The days, one per date",
    "DayBatchResponse.days": "The stored days",
    "DayWriteResponse.day": "The stored day",
    "ForecastRequest.days": "Days to simulate",
    "SubjectForecastRequest.days": "Days to forecast from the latest estimate",
    "ForecastResponse.day": "Days since the baseline, one per entry",
    "SubjectForecastResponse.day": "Days since the subject's baseline, one per entry",
    "SubjectForecastResponse.date": "The calendar day of each entry",
    "SubjectForecastResponse.energy_intake_kcal": "Recommended intake per day (plan mode)",
    "SubjectForecastResponse.activity_delta": "Recommended activity per day (plan mode)",
    "Health.status": "ok: the process answers",
    "Ready.status": "ok: the service can take requests",
    "RecommendationRead.status": "ok; saturated (the bounds cannot deliver the planned slope: "
    "see residual_slope_kg_per_day); insufficient_data (too little logged to steer); stale "
    "(nothing logged for longer than the gap limit: what was last told is held)",
    "RecommendationRead.version": "Version for this date: a new log issues a new version",
    "PlanRead.version": "Plan version: every plan change makes a new one",
    "Problem.status": "The HTTP status code",
    "RecommendationRead.bounds": "The bounds in force that day (the plan's, narrowed by the "
    "intake floor's schedule and the daily-step rails)",
}

X_REQUEST_ID = {
    "description": "The request's id (the one sent, or a new one); quote it when reporting",
    "schema": {"type": "string"},
}
HEADERS: dict[str, dict[str, Any]] = {
    "ETag": {
        "description": "The subject's version: send it back in If-Match to change it",
        "schema": {"type": "string"},
    },
    "Location": {"description": "The new resource's path", "schema": {"type": "string"}},
    "Idempotent-Replayed": {
        "description": "true when this is the stored response of an earlier request with the "
        "same Idempotency-Key",
        "schema": {"type": "string", "enum": ["true"]},
    },
}
# operation id -> status -> the headers it sets beside X-Request-ID
OPERATION_HEADERS: dict[str, dict[str, tuple[str, ...]]] = {
    "create_subject": {"201": ("Location", "ETag", "Idempotent-Replayed")},
    "read_subject": {"200": ("ETag",)},
    "update_subject": {"200": ("ETag",)},
    "create_measurement": {"201": ("Location", "Idempotent-Replayed")},
    "put_days": {"200": ("Idempotent-Replayed",)},
    "import_fhir": {"200": ("Idempotent-Replayed",)},
}


_DAY = {
    "date": "2026-01-02", "weight_kg": 99.4, "energy_intake_kcal": 3100.0,
    "carbohydrate_g": 380.0, "fat_g": 100.0, "protein_g": 160.0, "activity_delta": 4.0,
    "physical_activity_kcal": None, "note": None, "updated_at": "2026-01-02T07:30:00Z",
}  # fmt: skip
_ERROR = {"loc": ["body", "weight_kg"], "msg": "Input should be less than or equal to 400"}
# examples of the schemas that neither carry one nor sit in one that does
SCHEMA_EXAMPLES: dict[str, Any] = {
    "DayRead": _DAY,
    "MeasurementRead": {
        "id": "3c1d2e4f-5a6b-4c7d-8e9f-0a1b2c3d4e5f",
        "date": "2026-04-01",
        "method": "dxa",
        "fat_mass_kg": 26.4,
        "lean_mass_kg": 44.1,
        "created_at": "2026-04-01T09:00:00Z",
        "status": "held",
        "status_reason": "3.4 sd from the expected 29.8 ± 1.0 kg; awaiting confirmation",
    },
    "ForecastPerson": {"sex": "male", "age_years": 46, "height_m": 1.8},
    "Health": {"status": "ok"},
    "Ready": {"status": "ok", "checks": {"database": "ok", "migrations": "ok", "write": "ok"}},
    "PrincipalRead": {
        "id": "0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10",
        "name": "Dr. Ada Example",
        "role": "clinician",
        "created_at": "2026-01-01T08:00:00Z",
    },
    "ProblemError": _ERROR,
    "Problem": {
        "type": "/problems/validation-error",
        "title": "Request validation failed",
        "status": 422,
        "detail": "body.weight_kg: Input should be less than or equal to 400",
        "instance": "/v1/subjects/0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10/days/2026-01-02",
        "request_id": "5b0c0b6f0e1e4e7c9a4e3c2d1b0a9f8e",
        "errors": [_ERROR],
    },
}


TAGS: list[dict[str, str]] = [
    {"name": "subjects", "description": "Subjects: baseline, plan (versioned), descriptive "
     "fields; a clinician's own"},
    {"name": "days", "description": "Daily logs: weight, intake, activity; one day or many"},
    {"name": "measurements", "description": "DXA results"},
    {"name": "estimates", "description": "The observer's daily fat, lean and ECF"},
    {"name": "recommendations", "description": "The next day's intake and activity, every "
     "issued version, the plan's reference"},
    {"name": "forecast", "description": "Simulations ahead, stateless or from a subject"},
    {"name": "fhir", "description": "HL7 FHIR R4: a subject's Observations out, weights and "
     "body-fat masses in"},
    {"name": "alerts", "description": "Alerts a clinician can act on: one per episode of a "
     "rule, open, acknowledged, resolved; a subject's rule overrides"},
    {"name": "auth", "description": "Principals and bearer tokens"},
    {"name": "webhooks", "description": "Signed event deliveries (Standard Webhooks) to "
     "registered endpoints, retried, replayable"},
    {"name": "health", "description": "Liveness, readiness and metrics"},
]  # fmt: skip


def operation_id(route: APIRoute) -> str:
    """The route function's name: ``put_day``, ``create_subject``."""
    return route.name


_NEW_SUBJECT = {"subject_id": "$response.body#/id"}
_SAME_SUBJECT = {"subject_id": "$request.path.subject_id"}
# OpenAPI links: what a client (and the stateful fuzzing of scripts/fuzz) may call next with an
# answer's ids, by operationId and status
LINKS: dict[str, dict[str, dict[str, tuple[str, dict[str, str]]]]] = {
    "create_subject": {"201": {
        name: (target, _NEW_SUBJECT)
        for name, target in (
            ("ReadSubject", "read_subject"), ("UpdateSubject", "update_subject"),
            ("PutDay", "put_day"), ("PutDays", "put_days"),
            ("CreateMeasurement", "create_measurement"), ("ListEstimates", "list_estimates"),
            ("GetRecommendation", "get_recommendation"),
            ("PostSubjectForecast", "post_subject_forecast"), ("ExportFhir", "export_fhir"),
            ("ImportFhir", "import_fhir"), ("ListAudit", "list_audit"),
            ("CreateDeviceToken", "create_device_token"), ("DeleteSubject", "delete_subject"),
        )
    }},
    "put_day": {"200": {
        "GetRecommendation": ("get_recommendation", _SAME_SUBJECT),
        "ListDays": ("list_days", _SAME_SUBJECT),
    }},
    "put_days": {"200": {"ListEstimates": ("list_estimates", _SAME_SUBJECT)}},
    "create_measurement": {"201": {
        "ListMeasurements": ("list_measurements", _SAME_SUBJECT),
        "ListEstimates": ("list_estimates", _SAME_SUBJECT),
        "ConfirmMeasurement": (
            "confirm_measurement", {**_SAME_SUBJECT, "measurement_id": "$response.body#/id"}
        ),
    }},
    "create_token": {"201": {"RevokeToken": ("revoke_token", {"token_id": "$response.body#/id"})}},
    "create_device_token": {
        "201": {"RevokeToken": ("revoke_token", {"token_id": "$response.body#/id"})}
    },
}  # fmt: skip


def refine(schema: dict[str, Any]) -> dict[str, Any]:
    """Headers, links, field descriptions and schema examples added to a generated document."""
    for operations in schema.get("paths", {}).values():
        for operation in operations.values():
            operation_id = operation.get("operationId", "")
            extra = OPERATION_HEADERS.get(operation_id, {})
            links = LINKS.get(operation_id, {})
            for status, response in operation.get("responses", {}).items():
                headers = response.setdefault("headers", {})
                headers["X-Request-ID"] = X_REQUEST_ID
                for name in extra.get(status, ()):
                    headers[name] = HEADERS[name]
                if status in links:
                    response["links"] = {
                        name: {"operationId": target, "parameters": parameters}
                        for name, (target, parameters) in links[status].items()
                    }
    components: dict[str, Any] = schema.get("components", {}).get("schemas", {})
    for model, body in components.items():
        for name, prop in body.get("properties", {}).items():
            if "description" not in prop:
                text = MODEL_FIELD_DOCS.get(f"{model}.{name}") or FIELD_DOCS.get(name)
                if text is not None:
                    prop["description"] = text
    for name, example in SCHEMA_EXAMPLES.items():
        if name in components and not components[name].get("examples"):
            components[name]["examples"] = [example]
    _derive_examples(components)
    for body in list(components.values()):
        _other_units(body, components)
    return schema


# the SI unit named in a description, per kind (``Body mass (kg)``)
_UNIT_WORD = {
    "mass": re.compile(r"\bkg\b(?!/kg)"),
    "mass_rate": re.compile(r"\bkg/day\b"),
    "energy": re.compile(r"\bkcal\b"),
}
_LIMITS = (("minimum", False), ("exclusiveMinimum", False), ("maximum", True),
           ("exclusiveMaximum", True))  # fmt: skip


def _other_units(body: dict[str, Any], components: dict[str, Any]) -> None:
    """Beside every property named with an SI unit (``weight_kg``), the same figure in the
    other unit (``weight_lb``, its limits converted): a request may send either, a response
    holds the one its units name (the ``units`` query parameter, else the subject's preferred
    units). A required figure is required under one of its names: neither is listed in
    ``required``, the pair is described."""
    props: dict[str, Any] = body.get("properties", {})
    required: list[str] = body.get("required", [])
    for name in list(props):
        parsed = core_units.parse_name(name)
        if parsed is None or core_units.si_name(name) is not None:
            continue
        for other, units in core_units.other_names(name).items():
            if other in props:
                continue
            unit = units.unit(parsed[1])
            prop = _converted(copy.deepcopy(props[name]), parsed[1], units, components)
            prop.pop("title", None)
            what = _UNIT_WORD[parsed[1]].sub(unit, props[name].get("description", ""))
            prop["description"] = (
                f"{name} in {unit}: sent by a client that writes {unit}, and in a response "
                f"whose units are {unit} (instead of {name})" + (f". {what}" if what else "")
            )
            props[other] = prop
            if name in required:
                required.remove(name)
                props[name]["description"] = (
                    props[name].get("description", "").rstrip(".") + f". Required: this or {other}"
                )
    if "required" in body and not required:
        del body["required"]


def _converted(
    prop: dict[str, Any],
    kind: core_units.Kind,
    units: core_units.Units,
    components: dict[str, Any],
) -> Any:
    """A property's schema (limits, default, examples, descriptions; nested in anyOf and items)
    in ``units``. An object it refers to whose members have no unit of their own (``min``,
    ``max``) refers to a copy in ``units`` (``IntakeRange_kJ``)."""
    ref = prop.get("$ref")
    if isinstance(ref, str):
        name = ref.rsplit("/", 1)[-1]
        unit = units.unit(kind).replace("/", "_per_")
        target = f"{name}_{unit}"
        if target not in components and name in components:
            copied = copy.deepcopy(components[name])
            for inner in copied.get("properties", {}).values():
                _converted(inner, kind, units, components)
            if copied == components[name]:  # nothing in it has a unit (FigureSource)
                return prop
            copied["examples"] = [
                {k: _shown(v, kind, units) for k, v in example.items()}
                for example in copied.get("examples", [])
                if isinstance(example, dict)
            ]
            copied["title"] = target
            components[target] = copied
        if target in components:
            prop["$ref"] = f"{ref.rsplit('/', 1)[0]}/{target}"
        return prop
    if isinstance(prop.get("description"), str):
        prop["description"] = _UNIT_WORD[kind].sub(units.unit(kind), prop["description"])
    for key, upper in _LIMITS:
        if isinstance(prop.get(key), int | float):
            prop[key] = core_units.limit_in(float(prop[key]), kind, units, upper=upper)
    for key in ("default",):
        if isinstance(prop.get(key), int | float) and not isinstance(prop[key], bool):
            prop[key] = core_units.shown(float(prop[key]), kind, units)
    if isinstance(prop.get("examples"), list):
        prop["examples"] = [_shown(v, kind, units) for v in prop["examples"]]
    for inner in prop.get("anyOf", []):
        if isinstance(inner, dict):
            _converted(inner, kind, units, components)
    if isinstance(prop.get("items"), dict):
        _converted(prop["items"], kind, units, components)
    return prop


def _shown(value: Any, kind: core_units.Kind, units: core_units.Units) -> Any:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return core_units.shown(float(value), kind, units)
    return value


def _ref_name(prop: dict[str, Any]) -> str | None:
    for candidate in (prop, *prop.get("anyOf", []), prop.get("items") or {}):
        ref = candidate.get("$ref") if isinstance(candidate, dict) else None
        if isinstance(ref, str):
            return ref.rsplit("/", 1)[-1]
    return None


def _derive_examples(components: dict[str, Any]) -> None:
    """Until nothing changes: a schema without examples takes the value an embedding schema's
    example gives its property; a page (``Page_X_``) takes one item of X's."""
    changed = True
    while changed:
        changed = False
        for name, body in components.items():
            if body.get("examples"):
                continue
            example = (
                _page_example(name, components)
                or _embedded_example(name, components)
                or _composed_example(body, components)
            )
            if example is not None:
                body["examples"] = [example]
                changed = True


def _page_example(name: str, components: dict[str, Any]) -> dict[str, Any] | None:
    if not (name.startswith("Page_") and name.endswith("_")):
        return None
    item = components.get(name[len("Page_") : -1], {}).get("examples")
    if not item:
        return None
    return {"items": [copy.deepcopy(item[0])], "total": 1, "limit": 100, "offset": 0}


def _embedded_example(name: str, components: dict[str, Any]) -> Any:
    for body in components.values():
        for example in body.get("examples") or []:
            if not isinstance(example, dict):
                continue
            for prop_name, prop in body.get("properties", {}).items():
                if _ref_name(prop) != name or example.get(prop_name) is None:
                    continue
                value = example[prop_name]
                if isinstance(value, list):
                    value = value[0] if value else None
                if isinstance(value, dict):
                    return copy.deepcopy(value)
    return None


def _composed_example(body: dict[str, Any], components: dict[str, Any]) -> Any:
    """An object whose every property is another schema with an example: those examples."""
    props = body.get("properties", {})
    example: dict[str, Any] = {}
    for name, prop in props.items():
        ref = _ref_name(prop)
        inner = components.get(ref or "", {}).get("examples")
        if not inner:
            return None
        array = prop.get("type") == "array"
        example[name] = [copy.deepcopy(inner[0])] if array else copy.deepcopy(inner[0])
    return example or None
