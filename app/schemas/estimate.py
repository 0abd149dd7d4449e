"""Derived data read by clients: per-day estimates and issued recommendations."""

from __future__ import annotations

import uuid
from datetime import date, datetime
from typing import Literal

from pydantic import ConfigDict

from app.schemas.common import ReadModel


class EstimateRead(ReadModel):
    """The observer's estimate for the morning of ``date``."""

    model_config = ConfigDict(
        from_attributes=True,
        json_schema_extra={
            "examples": [
                {
                    "date": "2026-05-02",
                    "fat_mass_kg": 27.91,
                    "lean_mass_kg": 43.62,
                    "ecf_kg": 24.88,
                    "weight_kg": 96.41,
                    "measured_weight_kg": 96.4,
                    "days_since_dxa": 12,
                    "inputs_assumed": False,
                }
            ]
        },
    )

    date: date
    fat_mass_kg: float
    lean_mass_kg: float
    ecf_kg: float
    weight_kg: float
    measured_weight_kg: float | None
    days_since_dxa: int | None
    inputs_assumed: bool


class Interval(ReadModel):
    min: float
    max: float


class BoundsInForce(ReadModel):
    """The bounds the day's recommendation respected: the plan's, narrowed by the intake
    floor's schedule and the daily-step rails."""

    energy_intake_kcal: Interval
    activity_delta: Interval


RecommendationStatus = Literal["ok", "saturated", "insufficient_data"]
# the plan's four bounds, then the safety limits (decision 0022)
ActiveBound = Literal[
    "ei_min",
    "ei_max",
    "delta_min",
    "delta_max",
    "clinical_floor",
    "max_weekly_loss",
    "max_lean_fraction_of_loss",
]


class RecommendationRead(ReadModel):
    """An issued recommendation for ``date`` (the day after the latest log)."""

    model_config = ConfigDict(
        from_attributes=True,
        json_schema_extra={
            "examples": [
                {
                    "id": "6f1d2c7e-0a5b-4d8e-9f3a-2b1c0d9e8f7a",
                    "date": "2026-05-03",
                    "version": 1,
                    "energy_intake_kcal": 3144.2,
                    "activity_delta": 2.01,
                    "physical_activity_kcal": 185.5,
                    "reference_kg": 92.27,
                    "output_kg": 92.17,
                    "controller": "allocation_fl",
                    "status": "ok",
                    "active_bounds": [],
                    "bounds": {
                        "energy_intake_kcal": {"min": 3000.0, "max": 3444.2},
                        "activity_delta": {"min": 0.0, "max": 7.01},
                    },
                    "residual_slope_kg_per_day": 0.0,
                    "issued_at": "2026-05-02T07:31:12Z",
                }
            ]
        },
    )

    id: uuid.UUID | None = None
    date: date
    version: int | None = None
    energy_intake_kcal: float
    activity_delta: float
    physical_activity_kcal: float
    reference_kg: float
    output_kg: float
    controller: Literal["allocation_fl", "allocation_smc", "tdc", "switching"]
    status: RecommendationStatus
    active_bounds: list[ActiveBound]
    bounds: BoundsInForce | None = None
    residual_slope_kg_per_day: float | None = None
    issued_at: datetime


class ReferencePoint(ReadModel):
    """The plan's reference value for the morning of ``date``."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"date": "2026-05-02", "day": 120, "reference_kg": 92.27}]}
    )

    date: date
    day: int
    reference_kg: float
