"""What every list route shares: the page parameters, and the CSV form of a list
(``?format=csv`` or ``Accept: text/csv``).

A route takes its list's query parameters as one dependency: ``PageDep`` (limit, offset),
``DateWindowDep`` (from, to) or ``HistoryDep`` (from, to, limit, offset, format). Each is a
function whose signature names the parameters in the order the OpenAPI document lists them, so
a client sees the same parameters as when every route declared them itself."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import date
from typing import Annotated, Any, Literal, TypeVar

from fastapi import Depends, Query, Request
from fastapi.responses import Response
from pydantic import BaseModel

from app.core import units as core_units
from app.schemas.common import IsoDate, Page, in_units, units_context

# the most items one page of a subject's history holds (days, DXA results, estimates,
# recommendations, reference points); a CSV export is not paged
HISTORY_PAGE_MAX = 1000
HISTORY_PAGE_DEFAULT = 100
CSV_MEDIA_TYPE = "text/csv"

Limit = Annotated[
    int,
    Query(
        ge=1,
        le=HISTORY_PAGE_MAX,
        description=f"Items per page (at most {HISTORY_PAGE_MAX})",
    ),
]
Offset = Annotated[
    int, Query(ge=0, le=10_000_000, description="Items to skip before the page's first")
]
Format = Annotated[
    Literal["json", "csv"] | None,
    Query(
        alias="format",
        description="`csv`: every item in [from, to] as CSV, not paged (as `Accept: text/csv`)",
    ),
]

# a date range of a subject's history, both ends included and optional
FromDate = Annotated[IsoDate | None, Query(alias="from", description="First date")]
ToDate = Annotated[IsoDate | None, Query(description="Last date")]

T = TypeVar("T", bound=BaseModel)


def wants_csv(request: Request, format_: str | None) -> bool:
    """``?format=csv``, or no ``format`` and an Accept header that names text/csv."""
    if format_ is not None:
        return format_ == "csv"
    return CSV_MEDIA_TYPE in request.headers.get("accept", "")


@dataclass(frozen=True, slots=True)
class PageQuery:
    """One page of a list: at most ``limit`` items after the first ``offset``."""

    limit: int
    offset: int


@dataclass(frozen=True, slots=True)
class DateWindow:
    """A date range of a subject's history, both ends included; ``None`` leaves an end open."""

    from_date: date | None
    to_date: date | None

    def holds(self, day: date) -> bool:
        """``day`` lies within the window."""
        return (self.from_date is None or day >= self.from_date) and (
            self.to_date is None or day <= self.to_date
        )


@dataclass(frozen=True, slots=True)
class HistoryQuery:
    """A list of a subject's history: a date window and a page of it, or (``csv``) every item
    of the window as CSV, not paged."""

    from_date: date | None
    to_date: date | None
    limit: int
    offset: int
    csv: bool


def page_query(limit: Limit = HISTORY_PAGE_DEFAULT, offset: Offset = 0) -> PageQuery:
    """The page parameters of a list."""
    return PageQuery(limit, offset)


def date_window(from_: FromDate = None, to: ToDate = None) -> DateWindow:
    """The ``from`` and ``to`` parameters of an export."""
    return DateWindow(from_, to)


def history_query(
    request: Request,
    from_: FromDate = None,
    to: ToDate = None,
    limit: Limit = HISTORY_PAGE_DEFAULT,
    offset: Offset = 0,
    format_: Format = None,
) -> HistoryQuery:
    """The parameters of a list of a subject's history, and whether it is asked for as CSV."""
    return HistoryQuery(from_, to, limit, offset, wants_csv(request, format_))


PageDep = Annotated[PageQuery, Depends(page_query)]
DateWindowDep = Annotated[DateWindow, Depends(date_window)]
HistoryDep = Annotated[HistoryQuery, Depends(history_query)]


def page_of(items: Sequence[T], limit: int, offset: int) -> Page[T]:
    """A page cut from a computed list."""
    return Page[T](items=list(items[offset : offset + limit]), total=len(items), limit=limit,
                   offset=offset)  # fmt: skip


# OWASP's rule against CSV (formula) injection: a text cell starting with one of these is
# read by a spreadsheet as a formula (``=HYPERLINK(...)``, ``@SUM(...)``, ``-2+3``), so it is
# written with a leading apostrophe, which the spreadsheet shows as text
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def text_cell(text: str) -> str:
    """``text`` as a CSV cell a spreadsheet shows as text, never runs as a formula."""
    return f"'{text}" if text.startswith(FORMULA_STARTS) else text


def _flat(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """Text cells (strings: notes, names, enums, dates; lists holding one) pass through
    :func:`text_cell`; numbers stay numbers, so -0.25 in a numeric column is still -0.25. A
    list of objects (reasons) is written as their codes."""
    if isinstance(value, dict):
        for key, inner in value.items():
            _flat(f"{prefix}_{key}" if prefix else key, inner, out)
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        # objects with a code (a recommendation's reasons): their codes, as a list of names
        _flat(prefix, [str(v.get("code", "")) for v in value], out)
    elif isinstance(value, list):
        joined = ";".join(str(v) for v in value)
        out[prefix] = text_cell(joined) if any(isinstance(v, str) for v in value) else joined
    elif isinstance(value, str):
        out[prefix] = text_cell(value)
    else:
        out[prefix] = value


def csv_response(
    items: Sequence[BaseModel],
    model: type[BaseModel],
    filename: str,
    units: core_units.Units = core_units.SI,
) -> Response:
    """``items`` as CSV with a header row: nested fields flattened (``bounds_activity_delta_min``),
    lists joined by ``;``, null as an empty cell; numbers as the JSON form writes them, in
    ``units`` under their names in them (``weight_lb``); a text cell that a spreadsheet would
    run as a formula prefixed with ``'`` (:func:`text_cell`)."""
    rows = []
    context = units_context(units)
    for item in items:
        row: dict[str, Any] = {}
        _flat("", item.model_dump(mode="json", context=context), row)
        rows.append(row)
    columns = list(rows[0]) if rows else list(in_units(dict.fromkeys(model.model_fields), units))
    for row in rows[1:]:  # a nested object null in the first row: its columns come later
        columns.extend(c for c in row if c not in columns)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\r\n", restval="")
    writer.writeheader()
    writer.writerows(rows)
    return Response(
        buffer.getvalue(),
        media_type=f"{CSV_MEDIA_TYPE}; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


CSV_RESPONSE: dict[int | str, dict[str, Any]] = {
    200: {
        "content": {
            CSV_MEDIA_TYPE: {
                "schema": {"type": "string"},
                "example": "date,weight_kg\r\n2026-01-02,99.4\r\n",
            }
        }
    }
}
