"""The service's input limits, in one place (decision 0019).

The schemas publish them in the OpenAPI document (``minimum``/``maximum``/``maxItems`` and
descriptions) and refuse what breaks them; the use cases check the limits that need stored
data (a log's date against the subject's baseline). Every refusal is a 422 problem document
naming the field.

Dates relative to today read :func:`today_utc`, the service's only clock for calendar days.
"""

from __future__ import annotations

from datetime import UTC, date, datetime

EARLIEST_DATE = date(1900, 1, 1)
"""No baseline or birth date before this."""

MAX_HISTORY_DAYS = 7305
"""A subject's history is at most 20 years of days (20 x 365.25) after its baseline: no day
log, measurement or plan target is dated later than ``baseline + MAX_HISTORY_DAYS``."""

MAX_DAYS_PER_SUBJECT = MAX_HISTORY_DAYS + 1
"""Day logs per subject (one per date, the baseline day to the last day of the history); the
stored estimates follow, one per morning through the day after the latest log."""

MAX_FUTURE_DAYS = 1
"""A log or measurement may be dated tomorrow (UTC) at the latest; a baseline today at the
latest."""

MAX_FORECAST_DAYS = 3650
"""Horizon of a stateless forecast (``POST /v1/forecast``), and its schedule's ``from_day``."""

MAX_SUBJECT_FORECAST_DAYS = 730
"""Horizon of a subject forecast (``POST /v1/subjects/{id}/forecast``)."""

MAX_BATCH_DAYS = 1000
"""Days in one ``POST /v1/subjects/{id}/days``."""

MAX_REFERENCE_DAYS = 3660
"""Days in one ``GET /v1/subjects/{id}/reference``."""


def today_utc() -> date:
    """Today's date in UTC."""
    return datetime.now(UTC).date()


def last_history_date(baseline: date) -> date:
    """The last date a subject with this baseline may log (never past the calendar's end)."""
    return date.fromordinal(min(baseline.toordinal() + MAX_HISTORY_DAYS, date.max.toordinal()))
