"""Derived data read by clients: per-day estimates and issued recommendations."""

from __future__ import annotations

import uuid
from datetime import date, datetime

from app.schemas.common import ReadModel


class EstimateRead(ReadModel):
    """The observer's estimate for the morning of ``date``."""

    date: date
    fat_mass_kg: float
    lean_mass_kg: float
    ecf_kg: float
    weight_kg: float
    measured_weight_kg: float | None
    days_since_dxa: int | None
    inputs_assumed: bool


class RecommendationRead(ReadModel):
    """An issued recommendation for ``date`` (the day after the latest log)."""

    id: uuid.UUID | None = None
    date: date
    version: int | None = None
    energy_intake_kcal: float
    activity_delta: float
    physical_activity_kcal: float
    reference_kg: float
    output_kg: float
    controller: str
    status: str
    active_bounds: list[str]
    residual_slope_kg_per_day: float | None = None
    issued_at: datetime
