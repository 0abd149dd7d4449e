"""Base models and unit-carrying field types shared by the schemas."""

from __future__ import annotations

import re
from datetime import date
from typing import Annotated, Any, Generic, TypeVar

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, Strict

from app import limits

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


class InputModel(BaseModel):
    """Request bodies: unknown fields, NaN and infinities are errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, str_strip_whitespace=True)


class ReadModel(BaseModel):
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
