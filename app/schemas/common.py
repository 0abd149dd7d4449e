"""Base models and unit-carrying field types shared by the schemas."""

from __future__ import annotations

import re
from datetime import date
from typing import Annotated, Any, Generic, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, Strict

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


class ReadModel(BaseModel):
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
