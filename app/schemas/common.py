"""Base models and unit-carrying field types shared by the schemas."""

from __future__ import annotations

import re
from collections.abc import Mapping
from datetime import date
from typing import Annotated, Any, Generic, TypeVar, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    Strict,
    model_serializer,
    model_validator,
)

from app import limits
from app.core import units as core_units

_ISO_DATE = re.compile(r"\d{4}-\d{2}-\d{2}")


def _iso_date_only(value: Any) -> Any:
    # pydantic would read a number, or a string of digits, as Unix time (0 -> 1970-01-01):
    # a date is a YYYY-MM-DD string (or a date, from Python callers).
    if isinstance(value, date):
        return value
    if not isinstance(value, str) or not _ISO_DATE.fullmatch(value):
        raise ValueError("must be an ISO 8601 date string (YYYY-MM-DD)")
    return value


# Free text: Unicode control characters (category Cc: C0, DEL and C1) are refused, except tab,
# line feed and carriage return in multi-line text (a note); lone surrogates never reach a
# validator (pydantic refuses them as invalid strings). Format characters (category Cf, e.g.
# the zero-width joiner of emoji and of some scripts) are text, not control (decision 0019).
_CONTROL_IN_LINE = re.compile(r"[\x00-\x1f\x7f-\x9f]")
_CONTROL_IN_TEXT = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]")
# the same rules as JSON Schema patterns, for the OpenAPI document
LINE_PATTERN = r"^[^\u0000-\u001F\u007F-\u009F]*$"
TEXT_PATTERN = r"^[^\u0000-\u0008\u000B\u000C\u000E-\u001F\u007F-\u009F]*$"


def _refuse(pattern: re.Pattern[str], allowed: str) -> Any:
    def check(value: str) -> str:
        found = pattern.search(value)
        if found is not None:
            raise ValueError(
                f"must not contain control characters{allowed} (found U+{ord(found.group()):04X})"
            )
        return value

    return AfterValidator(check)


def _whole_number(value: Any) -> Any:
    # JSON Schema's integer is any number without a fractional part: 730.0 is 730, 730.5 no
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _not_before_1900(value: date) -> date:
    if value < limits.EARLIEST_DATE:
        raise ValueError(f"must not be before {limits.EARLIEST_DATE.isoformat()}")
    return value


def _not_after_today(value: date) -> date:
    today = limits.today_utc()
    if value > today:
        raise ValueError(f"must not be in the future (today is {today.isoformat()} UTC)")
    return value


def si_named(data: Any, fields: Mapping[str, Any]) -> Any:
    """A request object with its figures in other units (``weight_lb``, ``energy_intake_kj``)
    renamed to the SI fields of the model (``weight_kg``) and converted; the unnamed members
    of an object in other units (``min`` of ``energy_intake_kj``) are converted with it. A
    value that is not a number is passed on as is for the field's own validation; its error
    names the field the client sent (app.errors). Both names of one figure are an error."""
    if not isinstance(data, dict) or not any(
        isinstance(k, str) and core_units.si_name(k) for k in data
    ):
        return data
    out: dict[Any, Any] = {}
    for key, value in data.items():
        found = core_units.si_name(key) if isinstance(key, str) else None
        if found is None or found[0] not in fields:
            out.setdefault(key, value)
            continue
        si, kind, given = found
        if si in data:
            raise ValueError(f"give {si} or {key}, not both")
        out[si] = _to_si(value, kind, given)
    return out


def _to_si(value: Any, kind: core_units.Kind, given: core_units.Units) -> Any:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return core_units.to_si(float(value), kind, given)
    if isinstance(value, dict):
        return {
            k: v if isinstance(k, str) and core_units.parse_name(k) else _to_si(v, kind, given)
            for k, v in value.items()
        }
    return value


class InputModel(BaseModel):
    """Request bodies: unknown fields, NaN and infinities are errors. A figure may come in
    other units under its other name (``weight_lb`` for ``weight_kg``): see :func:`si_named`."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, str_strip_whitespace=True)

    @model_validator(mode="before")
    @classmethod
    def _in_si(cls, data: Any) -> Any:
        return si_named(data, cls.model_fields)


# Decimals a response keeps, by the field name's unit (decision 0024): the model's numbers
# carry solver and integrator noise (3399.9999999987526 kcal, 7.99e-11 delta) far below what
# a scale, a food log or a DXA scan resolves.
# Masses, slopes and energies keep their unit's decimals (app.core.units), in either unit.
DECIMALS_BY_SUFFIX = (
    *core_units.suffix_decimals(),
    ("activity_delta", 3),
    ("_g", 1),
    ("_cm", 1),
    ("_m", 3),
)


def decimals_of(name: str) -> int | None:
    """The decimals a field named ``name`` keeps, or None (left as is)."""
    return next((d for suffix, d in DECIMALS_BY_SUFFIX if name.endswith(suffix)), None)


def rounded(name: str, value: Any, decimals: int | None = None) -> Any:
    """``value`` with its floats rounded for the field ``name`` (nested dicts and lists too: an
    unnamed member such as ``min`` takes its parent's unit); never -0.0."""
    own = decimals_of(name)
    places = own if own is not None else decimals
    if isinstance(value, float):
        return value if places is None else round(value, places) + 0.0
    if isinstance(value, list):
        return [rounded(name, v, places) for v in value]
    if isinstance(value, dict):
        return {k: rounded(k, v, places) for k, v in value.items()}
    return value


class RoundedModel(BaseModel):
    """A response whose numbers are rounded where they are serialised, once for every response
    (JSON, CSV, stored idempotent replays): kcal to 0.1, kg to 0.001, delta to 0.001, slopes
    to 0.0001 kg/day. Nested models round their own fields; a member without a unit of its own
    (``min`` of ``bounds.energy_intake_kcal``) takes its parent field's."""

    # no return annotation: pydantic would take it for the serialised schema (an "any" in
    # place of every response's fields in OpenAPI)
    @model_serializer(mode="wrap")
    def _rounded(self, handler: SerializerFunctionWrapHandler, info: SerializationInfo):  # type: ignore[no-untyped-def]
        data = handler(self)
        if isinstance(data, dict):
            for name, places in _unit_fields(type(self)):
                value = data.get(name)
                if type(value) is float:  # the common case, inline
                    data[name] = round(value, places) + 0.0 if places is not None else value
                elif value is not None:
                    data[name] = rounded(name, value)
            units = units_of(info.context)
            if units is not None:
                return _own_in_units(type(self), data, units)
        return data


UNITS_CONTEXT = "units"


def units_context(units: core_units.Units) -> dict[str, Any] | None:
    """The serialisation context that shows a response in ``units`` (None: SI)."""
    return None if units.is_si else {UNITS_CONTEXT: units}


def units_of(context: Any) -> core_units.Units | None:
    """The units a serialisation context asks for; None for SI."""
    if isinstance(context, dict):
        units = context.get(UNITS_CONTEXT)
        if isinstance(units, core_units.Units) and not units.is_si:
            return units
    return None


def in_units(data: dict[str, Any], units: core_units.Units) -> dict[str, Any]:
    """A serialised response (SI names, SI decimals) in ``units``: every member named with an
    SI unit renamed (``weight_kg`` -> ``weight_lb``) and converted (app.core.units.shown),
    nested objects and lists too; an unnamed member (``min``) takes its parent's unit. Members
    already in other units, or in none, are left as they are, so a tree converted once is
    not converted again. Used on stored answers (an idempotent replay) and CSV headers; a
    model converts itself when serialised with :func:`units_context`."""
    return {_name_in(k, units): _value_in(k, v, units, None) for k, v in data.items()}


def _own_in_units(
    model: type[BaseModel], data: dict[str, Any], units: core_units.Units
) -> dict[str, Any]:
    """A model's serialised fields in ``units``: its SI-named fields, and plain dicts that may
    hold some; a nested model's fields were converted by its own serialiser (an unnamed one,
    ``min`` of ``energy_intake_kcal``, is converted here with its parent)."""
    own = _CONVERTED.get(model)
    if own is None:
        own = frozenset(
            name
            for name, info in model.model_fields.items()
            if core_units.parse_name(name) is not None
            or _may_nest_numbers(info.annotation)
            or not _converts_itself(info.annotation)
        )
        _CONVERTED[model] = own
    return {
        _name_in(k, units): _value_in(k, v, units, None) if k in own else v for k, v in data.items()
    }


_CONVERTED: dict[type[BaseModel], frozenset[str]] = {}


def _converts_itself(annotation: Any) -> bool:
    """Every model in ``annotation`` (``list[X] | None``) converts its own fields (a
    ``RoundedModel``); a plain ``BaseModel`` is walked by its parent instead."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return issubclass(annotation, RoundedModel)
    return all(_converts_itself(arg) for arg in get_args(annotation))


def _name_in(name: str, units: core_units.Units) -> str:
    kind = core_units.si_kind(name)
    return name if kind is None else core_units.name_in(name, units)


def _value_in(
    name: str, value: Any, units: core_units.Units, inherited: core_units.Kind | None
) -> Any:
    # a name in SI converts; one in other units is converted already; none: the parent's unit
    kind = core_units.si_kind(name) if core_units.parse_name(name) else inherited
    if isinstance(value, float | int) and not isinstance(value, bool):
        return value if kind is None else core_units.shown(float(value), kind, units)
    if isinstance(value, list):
        return [_value_in(name, v, units, kind) for v in value]
    if isinstance(value, dict):
        return {_name_in(k, units): _value_in(k, v, units, kind) for k, v in value.items()}
    return value


_UNIT_FIELDS: dict[type[BaseModel], tuple[tuple[str, int | None], ...]] = {}


def _unit_fields(model: type[BaseModel]) -> tuple[tuple[str, int | None], ...]:
    """The fields of ``model`` whose values are rounded: those with a unit in their name, and
    those holding a dict or list whose members may have one (computed once per model)."""
    names = _UNIT_FIELDS.get(model)
    if names is None:
        names = tuple(
            (name, decimals_of(name))
            for name, info in model.model_fields.items()
            if decimals_of(name) is not None or _may_nest_numbers(info.annotation)
        )
        _UNIT_FIELDS[model] = names
    return names


def _may_nest_numbers(annotation: Any) -> bool:
    """A plain dict (not a model, which rounds itself) may carry unit-named members."""
    text = str(annotation)
    return "dict" in text and "BaseModel" not in text


class ReadModel(RoundedModel):
    """Response bodies, built from ORM rows or dicts."""

    model_config = ConfigDict(from_attributes=True)


IsoDate = Annotated[date, BeforeValidator(_iso_date_only)]
# a date of the subject's life before its history: not before 1900-01-01, not in the future
PastDate = Annotated[IsoDate, AfterValidator(_not_before_1900), AfterValidator(_not_after_today)]
# After the constraints of a strict int (``Annotated[int, Strict(), Field(...), WholeNumber]``,
# so the schema keeps minimum/maximum): a JSON integer, or a number with a zero fraction
# (730.0, an integer to JSON Schema); never a string, a boolean or 730.5.
WholeNumber = BeforeValidator(_whole_number)
# one line of text (names): no control character at all
LineText = Annotated[
    str,
    _refuse(_CONTROL_IN_LINE, ""),
    Field(
        description="One line of text: no control characters (U+0000-U+001F, U+007F-U+009F)",
        json_schema_extra={"pattern": LINE_PATTERN},
    ),
]
# free text (notes): tab, line feed and carriage return allowed, no other control character
FreeText = Annotated[
    str,
    _refuse(_CONTROL_IN_TEXT, " other than tab, line feed and carriage return"),
    Field(
        description="Free text: tab, line feed and carriage return allowed, no other control "
        "characters (U+0000-U+001F, U+007F-U+009F)",
        json_schema_extra={"pattern": TEXT_PATTERN},
    ),
]
# Strict floats accept JSON numbers (ints too) but never strings or booleans.
WeightKg = Annotated[float, Strict(), Field(ge=20, le=400, description="Body mass (kg)")]
MassKg = Annotated[float, Strict(), Field(gt=0, lt=400, description="Compartment mass (kg)")]
IntakeKcal = Annotated[
    float, Strict(), Field(ge=0, le=15000, description="Energy intake (kcal/day)")
]
ActivityDelta = Annotated[
    float,
    Strict(),
    Field(ge=0, le=100, description="Activity coefficient delta (kcal/kg/day); PA = delta * BM"),
]
ActivityKcal = Annotated[
    float, Strict(), Field(ge=0, le=20000, description="Physical activity (kcal/day)")
]

T = TypeVar("T")


class Page(ReadModel, Generic[T]):
    """One page of a list; ``total`` counts every item."""

    items: list[T]
    total: int
    limit: int
    offset: int
