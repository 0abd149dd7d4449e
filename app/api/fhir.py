"""HL7 FHIR R4 at the edge: a subject's data as a Bundle of Observations, and a Bundle (or one
Observation) of body weights and body-fat masses read into the JSON routes' shapes.

Codes: LOINC where it has one (body weight 29463-7, body fat mass 73708-0, body fat percentage
41982-0, energy intake 9052-2), the service's own CodeSystem (``CODE_SYSTEM``) for the model's
lean mass, extracellular fluid and activity coefficient, and for the methods that mark derived
values (the observer's estimates, a percentage calculated from two observations). Units are
UCUM. The export is built as plain JSON (the tests parse it with the FHIR library); an import
is parsed by the library first, so its structural errors come with the library's locations.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, date, datetime
from typing import Any

from pydantic import ValidationError

from app.core import units as core_units
from app.errors import ValidationProblem, clean_message
from app.schemas.day import DayBatchItem, DayRead
from app.schemas.estimate import EstimateRead
from app.schemas.fhir import MAX_IMPORTED_DAYS, MAX_IMPORTED_MEASUREMENTS, ObservationImport
from app.schemas.measurement import MeasurementCreate, MeasurementRead

FHIR_JSON = "application/fhir+json"
LOINC = "http://loinc.org"
UCUM = "http://unitsofmeasure.org"
CATEGORY = "http://terminology.hl7.org/CodeSystem/observation-category"
CODE_SYSTEM = "urn:bodycomp:fhir:codes"
EXTERNAL_ID_SYSTEM = "urn:bodycomp:fhir:external-id"
_NAMESPACE = uuid.UUID("5d6f1b1e-3c39-4b7a-9d0e-2f1a7c4e8b90")  # stable ids per subject and item

Coding = tuple[str, str, str]  # system, code, display
BODY_WEIGHT: Coding = (LOINC, "29463-7", "Body weight")
BODY_WEIGHT_MEASURED: Coding = (LOINC, "3141-9", "Body weight Measured")
BODY_FAT_MASS: Coding = (LOINC, "73708-0", "Body fat [Mass] Calculated")
BODY_FAT_PERCENT: Coding = (LOINC, "41982-0", "Percentage of body fat Measured")
ENERGY_INTAKE: Coding = (LOINC, "9052-2", "Calorie intake total")
LEAN_MASS: Coding = (CODE_SYSTEM, "lean-mass", "Lean mass (the model's lean compartment)")
ECF_MASS: Coding = (CODE_SYSTEM, "ecf-mass", "Extracellular fluid mass")
ACTIVITY_DELTA: Coding = (
    CODE_SYSTEM, "activity-delta", "Activity coefficient (physical activity per kg of body mass)",
)  # fmt: skip
OBSERVER_ESTIMATE: Coding = (
    CODE_SYSTEM, "observer-estimate", "Estimated by the service's observer (derived)",
)  # fmt: skip
CALCULATED: Coding = (CODE_SYSTEM, "calculated", "Calculated from other observations (derived)")
DERIVED_METHODS = frozenset({OBSERVER_ESTIMATE[1], CALCULATED[1]})
VITAL_SIGNS: Coding = (CATEGORY, "vital-signs", "Vital Signs")
ACTIVITY: Coding = (CATEGORY, "activity", "Activity")
DXA_METHOD_TEXT = "Dual-energy X-ray absorptiometry (DXA)"

Loc = list[str | int]


def _concept(coding: Coding) -> dict[str, Any]:
    system, code, display = coding
    return {"coding": [{"system": system, "code": code, "display": display}], "text": display}


def _quantity(value: float, unit: str, digits: int) -> dict[str, Any]:
    return {"value": round(value, digits), "unit": unit, "system": UCUM, "code": unit}


# UCUM codes of the units a figure is exported in (the human-readable unit beside each)
_UCUM_MASS = {"kg": ("kg", "kg"), "lb": ("lb", "[lb_av]")}
_UCUM_ENERGY_PER_DAY = {"kcal": ("kcal/d", "kcal/d"), "kJ": ("kJ/d", "kJ/d")}


def _mass(value_kg: float, units: core_units.Units) -> dict[str, Any]:
    unit, code = _UCUM_MASS[units.mass]
    value = core_units.shown(value_kg, "mass", units)
    return {"value": value, "unit": unit, "system": UCUM, "code": code}


def _energy_per_day(value_kcal: float, units: core_units.Units) -> dict[str, Any]:
    unit, code = _UCUM_ENERGY_PER_DAY[units.energy]
    value = core_units.shown(value_kcal, "energy", units)
    return {"value": value, "unit": unit, "system": UCUM, "code": code}


@dataclass
class _Bundle:
    """Entries of the export, with stable full URLs (``urn:uuid:``, from the subject and what
    each entry stands for)."""

    subject_id: uuid.UUID
    entries: list[dict[str, Any]] = field(default_factory=list)

    @property
    def patient(self) -> str:
        return f"urn:uuid:{self.subject_id}"

    def url(self, name: str) -> str:
        return f"urn:uuid:{uuid.uuid5(_NAMESPACE, f'{self.subject_id}/{name}')}"

    def add(self, url: str, resource: dict[str, Any]) -> str:
        resource["id"] = url.removeprefix("urn:uuid:")
        self.entries.append({"fullUrl": url, "resource": resource})
        return url

    def observation(
        self,
        name: str,
        code: Coding,
        day: date,
        value: dict[str, Any],
        *,
        category: Coding | None = None,
        method: Coding | str | None = None,
        derived_from: Sequence[str] = (),
        status: str = "final",
    ) -> str:
        resource: dict[str, Any] = {"resourceType": "Observation", "status": status}
        if category is not None:
            resource["category"] = [_concept(category)]
        resource["code"] = _concept(code)
        resource["subject"] = {"reference": self.patient}
        resource["effectiveDateTime"] = day.isoformat()
        resource["valueQuantity"] = value
        if isinstance(method, str):
            resource["method"] = {"text": method}
        elif method is not None:
            resource["method"] = _concept(method)
        if derived_from:
            resource["derivedFrom"] = [{"reference": url} for url in derived_from]
        return self.add(self.url(name), resource)


_DXA_STATUS = {"held": "preliminary", "rejected": "cancelled"}


def export_bundle(
    subject: Any,
    days: Sequence[DayRead],
    measurements: Sequence[MeasurementRead],
    estimates: Sequence[EstimateRead],
    now: datetime | None = None,
    links: Sequence[tuple[str, str]] = (),
    units: core_units.Units = core_units.SI,
) -> dict[str, Any]:
    """A ``collection`` Bundle: the Patient, then per day the measured weight, the intake and
    the activity coefficient, the DXA results (fat mass, lean mass, fat percentage of the day's
    weight; ``preliminary`` while held, ``cancelled`` when rejected) and the observer's estimates
    of fat, lean and ECF (``method`` observer-estimate, ``derivedFrom`` the day's weight and the
    DXA result the estimates use). ``links`` are (relation, url) pairs: a
    page's ``self`` and, unless it is the last, ``next`` (as a searchset's paging links).
    Masses and intakes are in ``units`` (UCUM kg or [lb_av], kcal/d or kJ/d)."""
    out = _Bundle(subject.id)
    patient: dict[str, Any] = {"resourceType": "Patient", "gender": subject.sex}
    if subject.external_id:
        patient["identifier"] = [{"system": EXTERNAL_ID_SYSTEM, "value": subject.external_id}]
    if subject.birth_date is not None:
        patient["birthDate"] = subject.birth_date.isoformat()
    out.entries.append({"fullUrl": out.patient, "resource": {**patient, "id": str(subject.id)}})
    weights: dict[date, tuple[str, float]] = {}
    for d in days:
        on = d.date.isoformat()
        if d.weight_kg is not None:
            url = out.observation(
                f"weight/{on}", BODY_WEIGHT, d.date, _mass(d.weight_kg, units),
                category=VITAL_SIGNS,
            )  # fmt: skip
            weights[d.date] = (url, d.weight_kg)
        if d.energy_intake_kcal is not None:
            out.observation(
                f"intake/{on}", ENERGY_INTAKE, d.date, _energy_per_day(d.energy_intake_kcal, units)
            )
        if d.activity_delta is not None:
            out.observation(
                f"activity/{on}", ACTIVITY_DELTA, d.date,
                _quantity(d.activity_delta, "kcal/kg/d", 3), category=ACTIVITY,
            )  # fmt: skip
    dxa: dict[date, str] = {}
    for m in measurements:
        on = m.date.isoformat()
        # a held result is preliminary, a rejected one cancelled: neither feeds an estimate
        status = _DXA_STATUS.get(m.status, "final")
        fat = out.observation(
            f"dxa/{on}/fat", BODY_FAT_MASS, m.date, _mass(m.fat_mass_kg, units),
            method=DXA_METHOD_TEXT, status=status,
        )  # fmt: skip
        if status == "final":
            dxa[m.date] = fat
        if m.lean_mass_kg is not None:
            out.observation(
                f"dxa/{on}/lean", LEAN_MASS, m.date, _mass(m.lean_mass_kg, units),
                method=DXA_METHOD_TEXT, status=status,
            )  # fmt: skip
        if m.date in weights:
            weight_url, weight = weights[m.date]
            out.observation(
                f"dxa/{on}/percent", BODY_FAT_PERCENT, m.date,
                _quantity(100 * m.fat_mass_kg / weight, "%", 2),
                method=CALCULATED, derived_from=[fat, weight_url], status=status,
            )  # fmt: skip
    for e in estimates:
        on = e.date.isoformat()
        sources = [u for u in (weights.get(e.date, ("", 0.0))[0], dxa.get(e.date)) if u]
        for part, code, value in (
            ("fat", BODY_FAT_MASS, e.fat_mass_kg),
            ("lean", LEAN_MASS, e.lean_mass_kg),
            ("ecf", ECF_MASS, e.ecf_kg),
        ):
            out.observation(
                f"estimate/{on}/{part}", code, e.date, _mass(value, units),
                method=OBSERVER_ESTIMATE, derived_from=sources,
            )  # fmt: skip
    stamp = (now or datetime.now(UTC)).isoformat(timespec="seconds")
    bundle: dict[str, Any] = {"resourceType": "Bundle", "type": "collection", "timestamp": stamp}
    if links:
        bundle["link"] = [{"relation": relation, "url": url} for relation, url in links]
    bundle["entry"] = out.entries
    return bundle


# import

# what one unit of each UCUM code is in the service's unit (kg, kcal/day)
_MASS_UNITS = {"kg": 1.0, "g": 0.001, "[lb_av]": core_units.KG_PER_LB}
_INTAKE_UNITS = {
    "kcal/d": 1.0, "kcal": 1.0, "kJ/d": 1 / core_units.KJ_PER_KCAL, "kJ": 1 / core_units.KJ_PER_KCAL
}  # fmt: skip
_IMPORTED: dict[tuple[str, str], tuple[str, dict[str, float]]] = {
    (BODY_WEIGHT[0], BODY_WEIGHT[1]): ("weight_kg", _MASS_UNITS),
    (BODY_WEIGHT_MEASURED[0], BODY_WEIGHT_MEASURED[1]): ("weight_kg", _MASS_UNITS),
    (ENERGY_INTAKE[0], ENERGY_INTAKE[1]): ("energy_intake_kcal", _INTAKE_UNITS),
    (BODY_FAT_MASS[0], BODY_FAT_MASS[1]): ("fat_mass_kg", _MASS_UNITS),
    (LEAN_MASS[0], LEAN_MASS[1]): ("lean_mass_kg", _MASS_UNITS),
    (ACTIVITY_DELTA[0], ACTIVITY_DELTA[1]): ("activity_delta", {"kcal/kg/d": 1.0}),
}
_DAY_FIELDS = ("weight_kg", "energy_intake_kcal", "activity_delta")
_ACCEPTED_STATUSES = ("final", "amended", "corrected")
_IMPORTABLE = (
    "body weight (LOINC 29463-7 or 3141-9), body fat mass (LOINC 73708-0), energy intake "
    f"(LOINC 9052-2), lean mass ({CODE_SYSTEM} lean-mass) or the activity coefficient "
    f"({CODE_SYSTEM} activity-delta)"
)
MAX_ENTRIES = 2000
_ONLY_OBSERVATIONS = "only Observation (and this Patient) entries"
# JSON nesting of an import (an export's deepest value is 7 levels down): deeper documents are
# refused before the library's recursive validation, which exhausts Python's stack at ~250
MAX_DEPTH = 32


@dataclass
class ParsedImport:
    """The import in the JSON routes' shapes, and where each of its values came from in the
    Bundle: ``where`` maps a location the use case may name (``body.days.0.weight_kg``) to the
    Bundle's (``body.entry.3.resource.valueQuantity.value``)."""

    payload: ObservationImport
    where: dict[tuple[str | int, ...], Loc]

    def locate(self, loc: Sequence[str | int]) -> Loc:
        """The Bundle location for a use case's ``loc`` (the longest known prefix, the rest
        kept); ``loc`` itself when nothing matches."""
        for end in range(len(loc), 0, -1):
            found = self.where.get(tuple(loc[:end]))
            if found is not None:
                return [*found, *loc[end:]]
        return list(loc)


class _Problems:
    def __init__(self) -> None:
        self.items: list[tuple[Loc, str]] = []

    def add(self, loc: Loc, msg: str) -> None:
        self.items.append((loc, msg))

    def raise_any(self) -> None:
        if self.items:
            raise ValidationProblem(self.items)


def library_problems(error: ValidationError, prefix: Loc) -> ValidationProblem:
    """The FHIR library's structural errors, at their place in the body."""
    return ValidationProblem(
        [
            ([*prefix, *error_loc(e["loc"])], clean_message(str(e.get("msg", "invalid value"))))
            for e in error.errors()
        ]
    )


def error_loc(loc: Sequence[Any]) -> Loc:
    return [part if isinstance(part, int) else str(part) for part in loc]


def parse_import(body: Any, subject_id: uuid.UUID, external_id: str | None = None) -> ParsedImport:
    """Read a Bundle (collection, batch or transaction) or one Observation. The library checks
    its structure; then each entry must be a final (amended, corrected) Observation of this
    subject with a known code, a date and a quantity in a UCUM unit. The Patient of this
    subject, and the derived Observations an export carries, are skipped. A Patient is this
    subject by its id, or by the subject's external id (an export of the same person kept
    elsewhere, or of an earlier record of them: it imports into this one)."""
    from fhir.resources.R4B.bundle import Bundle
    from fhir.resources.R4B.observation import Observation

    if not isinstance(body, dict):
        raise ValidationProblem.single(["body"], "must be a FHIR Bundle or Observation (JSON)")
    kind = body.get("resourceType")
    if kind not in ("Bundle", "Observation"):
        raise ValidationProblem.single(["body", "resourceType"], "must be Bundle or Observation")
    too_deep = _too_deep(body, MAX_DEPTH)
    if too_deep is not None:
        raise ValidationProblem.single(too_deep, f"nested deeper than {MAX_DEPTH} levels")
    entries: list[tuple[Loc, Any]]
    if kind == "Bundle":
        raw = body.get("entry") or []
        if isinstance(raw, list) and len(raw) > MAX_ENTRIES:
            raise ValidationProblem.single(["body", "entry"], f"at most {MAX_ENTRIES} entries")
        _check_entries(raw)
        _library_validate(Bundle, body, raw)
        entries = [(["body", "entry", i, "resource"], e.get("resource")) for i, e in enumerate(raw)]
        patients = {
            e.get("fullUrl")
            for e in raw
            if _is_this_patient(e.get("resource") or {}, subject_id, external_id)
        }
    else:
        _library_validate(Observation, body, [])
        entries, patients = [(["body"], body)], set()
    return _read_entries(entries, subject_id, external_id, patients - {None})


def _is_this_patient(
    resource: Mapping[str, Any], subject_id: uuid.UUID, external_id: str | None
) -> bool:
    """A Patient resource that stands for this subject: its id, or its external id."""
    if resource.get("resourceType") != "Patient":
        return False
    if resource.get("id") == str(subject_id):
        return True
    identifiers = resource.get("identifier")
    return external_id is not None and isinstance(identifiers, list) and any(
        isinstance(i, dict) and i.get("system") == EXTERNAL_ID_SYSTEM
        and i.get("value") == external_id
        for i in identifiers
    )  # fmt: skip


_ENTRY_KINDS = ("Observation", "Patient")


def _check_entries(raw: Any) -> None:
    """Each entry an object whose resource (if any) is an Observation or a Patient: checked
    before the library, whose choice of model by ``resourceType`` fails on anything else."""
    if not isinstance(raw, list):
        return  # the library names it
    problems = _Problems()
    for i, entry in enumerate(raw):
        loc: Loc = ["body", "entry", i]
        if not isinstance(entry, dict):
            problems.add(loc, "each entry must be an object")
            continue
        resource = entry.get("resource")
        if resource is None:
            continue
        if not isinstance(resource, dict):
            problems.add([*loc, "resource"], "must be a FHIR resource (an object)")
        elif resource.get("resourceType") not in _ENTRY_KINDS:
            problems.add([*loc, "resource", "resourceType"], _ONLY_OBSERVATIONS)
    problems.raise_any()


def _library_validate(model: Any, body: Mapping[str, Any], raw: Sequence[Any]) -> None:
    """The library's structural check; its errors keep their place. A value the library
    fails on (a contained resource of no known type, say) is a 422 at its entry, not a 500."""
    try:
        model.model_validate(body)
    except ValidationError as exc:
        raise library_problems(exc, ["body"]) from exc
    except (TypeError, KeyError, AttributeError, ValueError) as exc:
        loc: Loc = ["body"]
        for i, entry in enumerate(raw):
            try:
                model.model_validate({**body, "entry": [entry]})
            except ValidationError:
                continue
            except (TypeError, KeyError, AttributeError, ValueError):
                loc = ["body", "entry", i, "resource"]
                break
        raise ValidationProblem.single(
            loc, "holds a value that is not FHIR R4 (a resource of no known resourceType?)"
        ) from exc


def _too_deep(body: Any, limit: int) -> Loc | None:
    """The location of a container nested deeper than ``limit`` levels, or None (walked
    iteratively: the document may be deeper than Python's stack)."""
    stack: list[tuple[Any, Loc]] = [(body, ["body"])]
    while stack:
        value, loc = stack.pop()
        if len(loc) > limit:
            return loc
        items: Any = value.items() if isinstance(value, dict) else enumerate(value)
        stack.extend((inner, [*loc, key]) for key, inner in items if isinstance(inner, dict | list))
    return None


def _read_entries(
    entries: Sequence[tuple[Loc, Any]],
    subject_id: uuid.UUID,
    external_id: str | None,
    patient_urls: set[Any],
) -> ParsedImport:
    problems = _Problems()
    own = {f"Patient/{subject_id}", f"urn:uuid:{subject_id}", *patient_urls}
    days: dict[date, dict[str, tuple[float, Loc]]] = {}
    dxa: dict[date, dict[str, tuple[float, Loc]]] = {}
    first_loc: dict[tuple[str, date], Loc] = {}
    for loc, resource in entries:
        if not isinstance(resource, dict):
            problems.add(loc, "each entry needs a resource")
            continue
        kind = resource.get("resourceType")
        if kind == "Patient":
            if not _is_this_patient(resource, subject_id, external_id):
                problems.add(
                    [*loc, "id"],
                    "is another patient (neither this subject's id nor its external id); "
                    "import into that subject",
                )
            continue
        if kind != "Observation":
            problems.add([*loc, "resourceType"], _ONLY_OBSERVATIONS)
            continue
        if _is_derived(resource):
            continue  # the export's estimates and percentages: derived data, not observed
        read = _read_observation(resource, loc, own, problems)
        if read is None:
            continue
        name, day, value = read
        target = days if name in _DAY_FIELDS else dxa
        slot = target.setdefault(day, {})
        if name in slot:
            earlier = first_loc[(name, day)]
            problems.add(
                [*loc, "effectiveDateTime"],
                f"a second {name} for {day.isoformat()} in this request (the first is at "
                f"{'.'.join(str(p) for p in earlier)})",
            )
            continue
        slot[name] = (value, [*loc, "valueQuantity", "value"])
        first_loc[(name, day)] = loc
    problems.raise_any()
    return _shapes(days, dxa, first_loc, problems)


def _is_derived(resource: Mapping[str, Any]) -> bool:
    codings = (resource.get("method") or {}).get("coding") or []
    return any(c.get("system") == CODE_SYSTEM and c.get("code") in DERIVED_METHODS for c in codings)


def _read_observation(
    resource: Mapping[str, Any], loc: Loc, own: set[str], problems: _Problems
) -> tuple[str, date, float] | None:
    """(field, date, value in the service's unit), or None with the problems noted."""
    start = len(problems.items)
    if resource.get("status") not in _ACCEPTED_STATUSES:
        problems.add([*loc, "status"], f"must be one of {', '.join(_ACCEPTED_STATUSES)}")
    reference = (resource.get("subject") or {}).get("reference")
    if reference is not None and reference not in own:
        problems.add([*loc, "subject", "reference"], "refers to another patient than this subject")
    codings = (resource.get("code") or {}).get("coding") or []
    known = [
        _IMPORTED[key] for c in codings if (key := (c.get("system"), c.get("code"))) in _IMPORTED
    ]
    if not known:
        problems.add([*loc, "code", "coding"], f"not an importable code; send {_IMPORTABLE}")
    day = _effective_date(resource, loc, problems)
    quantity = resource.get("valueQuantity")
    if not isinstance(quantity, dict) or quantity.get("value") is None:
        problems.add([*loc, "valueQuantity"], "a valueQuantity with a value is required")
    if len(problems.items) > start or not known or day is None or not isinstance(quantity, dict):
        return None
    name, units = known[0]
    unit = quantity.get("code") if quantity.get("code") is not None else quantity.get("unit")
    if quantity.get("system") not in (None, UCUM) or unit not in units:
        problems.add(
            [*loc, "valueQuantity", "code"],
            f"must be a UCUM unit: one of {', '.join(units)}",
        )
        return None
    number = _number(quantity["value"], [*loc, "valueQuantity", "value"], problems)
    return None if number is None else (name, day, number * units[unit])


def _number(value: Any, loc: Loc, problems: _Problems) -> float | None:
    """``value`` as a finite float, or None with the problem noted (a JSON number only: an
    integer of 309 digits does not fit a double)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        problems.add(loc, "must be a JSON number")
        return None
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        problems.add(loc, "must be a finite number (within ±1.8e308)")
        return None
    return number


def _effective_date(resource: Mapping[str, Any], loc: Loc, problems: _Problems) -> date | None:
    """The calendar day of ``effectiveDateTime`` as written (a time's own offset is kept: the
    subject's days are local dates)."""
    when = resource.get("effectiveDateTime")
    if not isinstance(when, str):
        problems.add([*loc, "effectiveDateTime"], "is required (the day of the observation)")
        return None
    try:
        return date.fromisoformat(when[:10])
    except ValueError:
        problems.add([*loc, "effectiveDateTime"], "must give a full date (YYYY-MM-DD)")
        return None


def _shapes(
    days: Mapping[date, Mapping[str, tuple[float, Loc]]],
    dxa: Mapping[date, Mapping[str, tuple[float, Loc]]],
    first_loc: Mapping[tuple[str, date], Loc],
    problems: _Problems,
) -> ParsedImport:
    """The days and DXA results checked by the JSON routes' own schemas, errors placed in the
    Bundle."""
    where: dict[tuple[str | int, ...], Loc] = {}
    day_items: list[DayBatchItem] = []
    for i, (day, values) in enumerate(sorted(days.items())):
        entry = first_loc[(next(iter(values)), day)]
        if i == MAX_IMPORTED_DAYS:
            problems.add(
                [*entry, "effectiveDateTime"],
                f"more than {MAX_IMPORTED_DAYS} distinct days in one import (the "
                f"{i + 1}th is {day.isoformat()}); send the rest in another",
            )
            break
        where[("body", "days", i)] = entry
        where[("body", "days", i, "date")] = [*entry, "effectiveDateTime"]
        for name, (_, value_loc) in values.items():
            where[("body", "days", i, name)] = value_loc
        data = {"date": day, **{name: v for name, (v, _) in values.items()}}
        item = _validated(DayBatchItem, data, where, ("body", "days", i), problems)
        if item is not None:
            day_items.append(item)
    results: list[MeasurementCreate] = []
    for j, (day, values) in enumerate(sorted(dxa.items())):
        if "fat_mass_kg" not in values:
            problems.add(
                values["lean_mass_kg"][1][:-2], f"a lean mass needs the body fat mass of {day}"
            )
            continue
        entry = first_loc[("fat_mass_kg", day)]
        if j == MAX_IMPORTED_MEASUREMENTS:
            problems.add(
                [*entry, "effectiveDateTime"],
                f"more than {MAX_IMPORTED_MEASUREMENTS} DXA results in one import (the "
                f"{j + 1}th is {day.isoformat()}); send the rest in another",
            )
            break
        base = ("body", "measurements", j)
        where[base] = entry
        where[(*base, "date")] = [*entry, "effectiveDateTime"]
        for name, (_, value_loc) in values.items():
            where[(*base, name)] = value_loc
        data = {"date": day, "method": "dxa", **{name: v for name, (v, _) in values.items()}}
        result = _validated(MeasurementCreate, data, where, base, problems)
        if result is not None:
            results.append(result)
    if not days and not dxa:
        problems.add(["body"], f"nothing to import; send {_IMPORTABLE}")
    problems.raise_any()
    parsed = ParsedImport(ObservationImport(days=day_items, measurements=results), where)
    return parsed


def _validated(
    model: Any,
    data: dict[str, Any],
    where: Mapping[tuple[str | int, ...], Loc],
    base: tuple[str | int, ...],
    problems: _Problems,
) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        for e in exc.errors():
            loc = tuple(e["loc"])
            target = where.get((*base, *loc)) or where[base]
            problems.add(target, clean_message(str(e.get("msg", "invalid value"))))
        return None
