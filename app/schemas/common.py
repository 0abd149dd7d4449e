"""Base models and unit-carrying field types shared by the schemas."""

from __future__ import annotations

import re
from datetime import date
from typing import Annotated, Any, Generic, TypeVar

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    Strict,
    model_serializer,
)

_ISO_DATE = re.compile(r"\d{4}-\d{2}-\d{2}")


def _iso_date_only(value: Any) -> Any:
    # pydantic would read a number, or a string of digits, as Unix time (0 -> 1970-01-01):
    # a date is a YYYY-MM-DD string (or a date, from Python callers).
    if isinstance(value, date):
        return value
    if not isinstance(value, str) or not _ISO_DATE.fullmatch(value):
        raise ValueError("must be an ISO 8601 date string (YYYY-MM-DD)")
    return value


class InputModel(BaseModel):
    """Request bodies: unknown fields, NaN and infinities are errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, str_strip_whitespace=True)


# Decimals a response keeps, by the field name's unit (decision 0024): the model's numbers
# carry solver and integrator noise (3399.9999999987526 kcal, 7.99e-11 delta) far below what
# a scale, a food log or a DXA scan resolves.
DECIMALS_BY_SUFFIX = (
    ("_kg_per_day", 4),
    ("_kcal", 1),
    ("_kg", 3),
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
    def _rounded(self, handler: SerializerFunctionWrapHandler):  # type: ignore[no-untyped-def]
        data = handler(self)
        if isinstance(data, dict):
            for name, places in _unit_fields(type(self)):
                value = data.get(name)
                if type(value) is float:  # the common case, inline
                    data[name] = round(value, places) + 0.0 if places is not None else value
                elif value is not None:
                    data[name] = rounded(name, value)
        return data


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
