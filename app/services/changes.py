"""Change in fat and lean a clinician can trust: between two DXA results and between two
estimates, each judged against its least significant change (``app.core.change``). Reads only.

The DXA results compared are those the estimates use (accepted or confirmed, decision 0031):
a held result awaits its clinician and a rejected one is out, here as everywhere."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import date

from sqlalchemy.orm import Session

from app.core import change
from app.db import repository
from app.db.models import COUNTED_MEASUREMENT_STATUSES, Estimate, Measurement, Subject
from app.errors import Conflict, ValidationProblem
from app.schemas.change import (
    CompartmentChange,
    CompositionChange,
    CompositionPoint,
    EstimateChange,
    EstimateChangeRead,
    EstimatePoint,
    MeasurementChangeRead,
    PrecisionRead,
    PrecisionSource,
)


def measurement_change(
    session: Session,
    subject: Subject,
    from_date: date | None,
    to_date: date | None,
    precision: change.Precision,
    precision_source: PrecisionSource,
) -> MeasurementChangeRead:
    """Between the counted DXA results on or nearest ``from_date`` and ``to_date`` (default:
    the first and the latest; null with fewer than two) and from the baseline to the later one
    (or the only one). 422 at ``from`` or ``to``: ``from`` after ``to``, a date given with
    fewer than two results to compare, or both dates nearest the same result."""
    _check_order(from_date, to_date)
    rows = [
        m
        for m in repository.list_measurements(session, subject.id)
        if m.status in COUNTED_MEASUREMENT_STATUSES
    ]
    given = [(loc, day) for loc, day in (("from", from_date), ("to", to_date)) if day is not None]
    if given and len(rows) < 2:
        raise ValidationProblem(
            [
                (["query", loc], f"needs two DXA results (accepted or confirmed); "
                 f"the subject has {len(rows)}")
                for loc, _ in given
            ]
        )  # fmt: skip
    between, end = None, rows[-1] if rows else None
    if len(rows) >= 2:
        start = _nearest(rows, from_date, later=False) if from_date is not None else rows[0]
        end = _nearest(rows, to_date, later=True) if to_date is not None else rows[-1]
        if start is end:
            raise ValidationProblem.single(
                ["query", given[-1][0]],
                f"from and to are both nearest the DXA result of {end.date}; "
                "choose dates nearer two different results",
            )
        between = _between(_point(start), _point(end), precision)
    since = None
    if end is not None and end.date > subject.baseline_date:
        since = _between(_baseline_point(subject), _point(end), precision)
    read = PrecisionRead(
        fat_mass_kg=precision.fat_kg, lean_mass_kg=precision.lean_kg,
        source=precision_source,
    )  # fmt: skip
    return MeasurementChangeRead(precision=read, between=between, since_baseline=since)


def estimate_change(
    session: Session, subject: Subject, from_date: date | None, to_date: date | None
) -> EstimateChangeRead:
    """Between the stored estimates of the mornings ``from_date`` and ``to_date`` (default: the
    baseline's and the latest) and from the baseline morning to ``to_date``. 422 at the field
    for a morning without an estimate or ``from`` after ``to``; 409 when a stored estimate has
    no interval yet (a row from before intervals: the next write replays it)."""
    _check_order(from_date, to_date)
    first, latest = repository.estimate_dates(session, subject.id)
    if first is None or latest is None:
        for loc, given in (("from", from_date), ("to", to_date)):
            if given is not None:
                raise ValidationProblem.single(["query", loc], "the subject has no estimate yet")
        return EstimateChangeRead(between=None, since_baseline=None)
    errors = [
        (["query", loc], f"no estimate on that morning: they run from {first} to {latest}")
        for loc, given in (("from", from_date), ("to", to_date))
        if given is not None and not first <= given <= latest
    ]
    if errors:
        raise ValidationProblem(errors)
    start, end = from_date or first, to_date or latest
    if start == end:
        loc = "to" if to_date is not None else "from"
        raise ValidationProblem.single(["query", loc], "must differ from the other end's date")
    rows = repository.estimates_on(session, subject.id, sorted({first, start, end}))
    if end not in rows or start not in rows:  # a gap in the stored rows: not expected
        raise Conflict("The estimates of those mornings are not stored; retry after a write.")
    between = _estimated(rows[start], rows[end])
    since = _estimated(rows[first], rows[end]) if first < end else None
    return EstimateChangeRead(between=between, since_baseline=since)


def _check_order(from_date: date | None, to_date: date | None) -> None:
    if from_date is not None and to_date is not None and from_date > to_date:
        raise ValidationProblem.single(["query", "from"], f"must not be after to ({to_date})")


def _nearest(rows: Sequence[Measurement], day: date, later: bool) -> Measurement:
    """The result nearest ``day``; a tie goes to the later one for ``to``, the earlier for
    ``from`` (the wider span)."""
    return min(rows, key=lambda m: (abs((m.date - day).days), -m.date.toordinal() if later else 0))


def _point(m: Measurement) -> CompositionPoint:
    return CompositionPoint(
        date=m.date, source="measurement", measurement_id=m.id,
        fat_mass_kg=m.fat_mass_kg, lean_mass_kg=m.lean_mass_kg,
    )  # fmt: skip


def _baseline_point(subject: Subject) -> CompositionPoint:
    """The baseline's measured compartments: an estimated fat or a derived lean is no
    measurement to compare with."""
    return CompositionPoint(
        date=subject.baseline_date, source="baseline", measurement_id=None,
        fat_mass_kg=None if subject.fat_estimated else subject.baseline_fat_mass_kg,
        lean_mass_kg=None if subject.lean_derived else subject.baseline_lean_mass_kg,
    )  # fmt: skip


def _between(
    start: CompositionPoint, end: CompositionPoint, precision: change.Precision
) -> CompositionChange:
    def of(first: float | None, second: float | None, sigma: float) -> CompartmentChange | None:
        if first is None or second is None:
            return None
        return _read(change.measured_change(first, second, sigma))

    return CompositionChange(
        start=start, end=end,
        fat_mass=of(start.fat_mass_kg, end.fat_mass_kg, precision.fat_kg),
        lean_mass=of(start.lean_mass_kg, end.lean_mass_kg, precision.lean_kg),
    )  # fmt: skip


def _estimated(start: Estimate, end: Estimate) -> EstimateChange:
    def of(name: str) -> CompartmentChange:
        ends = []
        for row in (start, end):
            low, high = getattr(row, f"{name}_low_kg"), getattr(row, f"{name}_high_kg")
            if low is None or high is None:
                raise Conflict(
                    f"The estimate of {row.date} has no interval yet (stored before intervals); "
                    "the subject's next write replays it."
                )
            ends.append((getattr(row, f"{name}_kg"), change.sd_of_interval(low, high)))
        (first, first_sd), (second, second_sd) = ends
        return _read(change.estimated_change(first, first_sd, second, second_sd))

    return EstimateChange(
        start=_estimate_point(start), end=_estimate_point(end),
        fat_mass=of("fat_mass"), lean_mass=of("lean_mass"),
    )  # fmt: skip


def _estimate_point(row: Estimate) -> EstimatePoint:
    return EstimatePoint(date=row.date, fat_mass_kg=row.fat_mass_kg, lean_mass_kg=row.lean_mass_kg)


def _read(c: change.Change) -> CompartmentChange:
    return CompartmentChange(
        change_kg=c.change_kg, low_kg=c.low_kg, high_kg=c.high_kg,
        least_significant_change_kg=c.least_significant_kg, verdict=c.verdict,
    )  # fmt: skip
