"""Change in fat and lean between two DXA results or two estimates, judged against the least
significant change (app.core.change)."""

from __future__ import annotations

import uuid
from datetime import date
from typing import Literal

from pydantic import ConfigDict, Field

from app.core.change import Verdict
from app.schemas.common import ReadModel

PrecisionSource = Literal["deployment", "request"]
VERDICT_TEXT = (
    "loss or gain (|change| at least the least significant change) or not_yet_detectable "
    "(|change| below it: within what two measurements differ by chance)"
)


class CompartmentChange(ReadModel):
    """One compartment's change, later minus earlier."""

    change_kg: float = Field(description="Later minus earlier (kg; negative: a loss)")
    low_kg: float = Field(description="Lower end of the change's 90% interval (kg)")
    high_kg: float = Field(description="Upper end of the change's 90% interval (kg)")
    least_significant_change_kg: float = Field(
        description="The least significant change at 95% (kg): 2.77 x the precision between "
        "two DXA results, 1.96 x the change's sd between two estimates"
    )
    verdict: Verdict = Field(description=VERDICT_TEXT)


class CompositionPoint(ReadModel):
    """One end of a comparison: a DXA result or the subject's baseline."""

    date: date
    source: Literal["measurement", "baseline"] = Field(
        description="measurement (a DXA result) or baseline (the subject's baseline figures)"
    )
    measurement_id: uuid.UUID | None = Field(description="The DXA result's id (null: baseline)")
    fat_mass_kg: float | None = Field(
        description="Fat mass (kg); null for a baseline whose fat was estimated, not measured"
    )
    lean_mass_kg: float | None = Field(
        description="Lean mass (kg); null when not measured (a fat-only DXA, a derived lean)"
    )


class CompositionChange(ReadModel):
    """The change between two composition points."""

    start: CompositionPoint = Field(description="The earlier end")
    end: CompositionPoint = Field(description="The later end")
    fat_mass: CompartmentChange | None = Field(
        description="The fat change (null when either end has no measured fat)"
    )
    lean_mass: CompartmentChange | None = Field(
        description="The lean change (null when either end has no measured lean)"
    )


class PrecisionRead(ReadModel):
    fat_mass_kg: float = Field(description="DXA precision error for fat mass (RMS-SD, kg)")
    lean_mass_kg: float = Field(description="DXA precision error for lean mass (RMS-SD, kg)")
    source: PrecisionSource = Field(
        description="deployment (APP_DXA_FAT_PRECISION_KG, APP_DXA_LEAN_PRECISION_KG) or request "
        "(at least one given as a query parameter)"
    )


class MeasurementChangeRead(ReadModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "precision": {
                        "fat_mass_kg": 0.45, "lean_mass_kg": 0.55, "source": "deployment",
                    },
                    "between": {
                        "start": {
                            "date": "2026-01-10", "source": "measurement",
                            "measurement_id": "3c1d2e4f-5a6b-4c7d-8e9f-0a1b2c3d4e5f",
                            "fat_mass_kg": 31.2, "lean_mass_kg": 45.0,
                        },
                        "end": {
                            "date": "2026-04-01", "source": "measurement",
                            "measurement_id": "7d2e3f4a-5b6c-4d7e-8f9a-0b1c2d3e4f5a",
                            "fat_mass_kg": 29.4, "lean_mass_kg": 44.6,
                        },
                        "fat_mass": {
                            "change_kg": -1.8, "low_kg": -2.847, "high_kg": -0.753,
                            "least_significant_change_kg": 1.247, "verdict": "loss",
                        },
                        "lean_mass": {
                            "change_kg": -0.4, "low_kg": -1.679, "high_kg": 0.879,
                            "least_significant_change_kg": 1.524,
                            "verdict": "not_yet_detectable",
                        },
                    },
                    "since_baseline": None,
                }
            ]
        }
    )  # fmt: skip

    precision: PrecisionRead = Field(description="The precision the changes are judged with")
    between: CompositionChange | None = Field(
        description="Between the DXA results on or nearest `from` and `to` (default: the first "
        "and the latest); null with fewer than two results"
    )
    since_baseline: CompositionChange | None = Field(
        description="From the subject's baseline figures (their measured compartments, judged "
        "as a DXA of the same precision) to the later result of `between` (the only result "
        "when there is one); null without a result after the baseline date"
    )


class EstimatePoint(ReadModel):
    """One morning's served estimate (the filter's, with its 90% intervals)."""

    date: date
    fat_mass_kg: float = Field(description="Estimated fat mass that morning (kg)")
    lean_mass_kg: float = Field(description="Estimated lean mass that morning (kg)")


class EstimateChange(ReadModel):
    start: EstimatePoint = Field(description="The earlier morning")
    end: EstimatePoint = Field(description="The later morning")
    fat_mass: CompartmentChange = Field(description="The estimated fat change")
    lean_mass: CompartmentChange = Field(description="The estimated lean change")


class EstimateChangeRead(ReadModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "between": {
                        "start": {"date": "2026-03-01", "fat_mass_kg": 30.1, "lean_mass_kg": 44.9},
                        "end": {"date": "2026-04-01", "fat_mass_kg": 28.9, "lean_mass_kg": 44.7},
                        "fat_mass": {
                            "change_kg": -1.2, "low_kg": -2.022, "high_kg": -0.378,
                            "least_significant_change_kg": 0.98, "verdict": "loss",
                        },
                        "lean_mass": {
                            "change_kg": -0.2, "low_kg": -1.31, "high_kg": 0.91,
                            "least_significant_change_kg": 1.323,
                            "verdict": "not_yet_detectable",
                        },
                    },
                    "since_baseline": None,
                }
            ]
        }
    )  # fmt: skip

    between: EstimateChange | None = Field(
        description="Between the estimates of the mornings `from` and `to` (default: the "
        "baseline's and the latest); null with fewer than two estimates"
    )
    since_baseline: EstimateChange | None = Field(
        description="From the baseline morning's estimate to `to`'s (null with fewer than two "
        "estimates)"
    )
