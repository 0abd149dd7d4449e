"""Subjects: baseline and plan in, the stored subject with its current plan out."""

from __future__ import annotations

import uuid
from datetime import date, datetime
from typing import Annotated, Any, Literal, Self

from pydantic import ConfigDict, Field, Strict, ValidationInfo, field_validator, model_validator

from app.core.units import EnergyUnit, MassUnit
from app.core.vocabulary import Cadence, Controller, Output
from app.limits import EARLIEST_DATE, MAX_HISTORY_DAYS
from app.schemas.common import (
    ActivityDelta,
    InputModel,
    IntakeKcal,
    IsoDate,
    MassKg,
    PastDate,
    ReadModel,
    WeightKg,
)

Sex = Literal["female", "male"]
ExternalId = Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[\x21-\x7e]+$")]
HeightCm = Annotated[float, Strict(), Field(ge=50, le=272, description="Height (cm)")]
BaselineDate = Annotated[
    PastDate,
    Field(
        description=f"Day 0 of the subject's history: from {EARLIEST_DATE.isoformat()} to today "
        f"(UTC), never in the future; days, measurements and plan targets may follow it by at "
        f"most {MAX_HISTORY_DAYS} days (20 years)"
    ),
]
BirthDate = Annotated[
    PastDate,
    Field(description=f"From {EARLIEST_DATE.isoformat()}, before the baseline date"),
]
TargetDate = Annotated[
    IsoDate,
    Field(
        description="The day the reference reaches target_kg: after the plan's start (the "
        f"baseline, or today for a new version) and at most {MAX_HISTORY_DAYS} days after the "
        "baseline date"
    ),
]
SlopeKgPerDay = Annotated[
    float, Strict(), Field(ge=-1, le=1, description="Planned slope at the start (kg/day)")
]

BASELINE_EXAMPLE: dict[str, Any] = {
    "date": "2026-01-01",
    "weight_kg": 100.0,
    "fat_mass_kg": 30.0,
    "lean_mass_kg": 45.0,
    "ecf_kg": 25.0,
    "energy_intake_kcal": 3500.0,
    "activity_delta": 0.0,
}
PLAN_EXAMPLE: dict[str, Any] = {
    "output": "body_mass",
    "controller": "allocation_fl",
    "target_kg": 70.0,
    "target_date": "2027-05-16",
    "initial_slope_kg_per_day": -0.05,
    "bounds": {
        "energy_intake_kcal": {"min": 3000.0, "max": 3500.0},
        "activity_delta": {"min": 0.0, "max": 20.0},
    },
}


IntakeSourceIn = Literal["food_record", "measured"]
IntakeSource = Literal["food_record", "measured", "estimated"]
PhysicalActivityLevel = Annotated[
    float,
    Strict(),
    Field(
        ge=1.2,
        le=2.5,
        description=(
            "Physical-activity level (total over resting expenditure, 1.2 bed rest to 2.5 very"
            " active); the expenditure reference is this times the resting rate (Mifflin-St"
            " Jeor's, or resting_energy_kcal when measured). Used for an estimated intake and a"
            " food record (decision 0026); a measured intake needs none."
        ),
        examples=[1.6],
    ),
]


class BaselineIn(InputModel):
    """The subject at steady state on day 0. Missing lean/ECF are derived; missing fat mass is
    estimated from sex, age (birth_date) and BMI (height_cm), missing intake from the resting
    rate times the activity level (decision 0022); a DXA on the baseline date replaces an
    estimated fat mass."""

    date: BaselineDate
    weight_kg: WeightKg
    fat_mass_kg: MassKg | None = Field(
        default=None,
        description="Fat mass (kg), e.g. by DXA; left out: estimated (needs birth_date and "
        "height_cm)",
    )
    lean_mass_kg: MassKg | None = None
    ecf_kg: MassKg | None = None
    energy_intake_kcal: Annotated[IntakeKcal, Field(gt=0)] | None = Field(
        default=None,
        description="Habitual energy intake (kcal/day); left out: estimated (needs birth_date "
        "and height_cm)",
    )
    energy_intake_source: IntakeSourceIn | None = Field(
        default=None,
        description="What energy_intake_kcal is: food_record (a self-report, e.g. a 7-day food"
        " record: a biased observation of maintenance, fused with the expenditure reference;"
        " needs birth_date and height_cm for that reference) or measured (doubly labelled water"
        " or a weighed intake: taken as maintenance). Default measured when an intake is given;"
        " a self-reported intake should say food_record (decision 0026).",
    )
    resting_energy_kcal: Annotated[IntakeKcal, Field(ge=500, le=6000)] | None = Field(
        default=None,
        description="Measured resting energy expenditure (kcal/day, 500-6000, indirect"
        " calorimetry): the"
        " expenditure reference is this times physical_activity_level instead of the"
        " Mifflin-St Jeor rate",
    )
    physical_activity_level: PhysicalActivityLevel = 1.6
    activity_delta: ActivityDelta = 0.0

    @model_validator(mode="after")
    def _source_with_intake(self) -> Self:
        if self.energy_intake_source is not None and self.energy_intake_kcal is None:
            raise ValueError("energy_intake_source needs energy_intake_kcal")
        return self

    @field_validator("fat_mass_kg")
    @classmethod
    def _fat_below_weight(cls, value: float | None, info: ValidationInfo) -> float | None:
        weight = info.data.get("weight_kg")
        if value is not None and weight is not None and value >= weight:
            raise ValueError(f"must be below weight_kg ({weight} kg)")
        return value


class IntakeRange(InputModel):
    min: IntakeKcal
    max: IntakeKcal

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.min > self.max:
            raise ValueError("min must not exceed max")
        return self


class ActivityRange(InputModel):
    min: ActivityDelta
    max: ActivityDelta

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.min > self.max:
            raise ValueError("min must not exceed max")
        return self


class PlanBounds(InputModel):
    energy_intake_kcal: IntakeRange | None = None
    activity_delta: ActivityRange | None = None


class PlanIn(InputModel):
    """Output to steer, controller, target; defaults are the paper's where absent."""

    output: Output
    controller: Controller
    target_kg: Annotated[float, Strict(), Field(gt=0, le=400)]
    target_date: TargetDate
    initial_slope_kg_per_day: SlopeKgPerDay | None = None
    bounds: PlanBounds | None = None
    ei_change_weight: Annotated[float, Strict()] | None = Field(
        default=None,
        ge=0,
        le=1000,
        description="Allocation controllers: weight of the day-to-day change of the intake, per "
        "(kcal/day)^2 (default 200; 0 with delta_change_weight 0: the paper's QP, no change "
        "penalty)",
        examples=[200.0],
    )
    delta_change_weight: Annotated[float, Strict()] | None = Field(
        default=None,
        ge=0,
        le=1e6,
        description="Allocation controllers: weight of the day-to-day change of delta, per "
        "(kcal/kg/day)^2 (default 2e6: a change of 0.5 costs as much as one of 50 kcal/day)",
        examples=[2e6],
    )
    max_lean_fraction_of_loss: Annotated[float, Strict()] | None = Field(
        default=None,
        gt=0,
        le=1,
        description="Largest share of a loss that may be lean mass; when the model's share at "
        "the current fat mass exceeds it, the allocation controllers ask for no further loss "
        "and say so (active bound max_lean_fraction_of_loss)",
        examples=[0.25],
    )
    cadence: Cadence = Field(
        default="daily",
        description="How often the advice may change: `daily` (the default), or `weekly`: one "
        "intake and one activity target for the coming week, set at a check-in every 7 days "
        "from the plan's start (the first advice asked for in a week when its check-in day "
        "passed unlogged) under the same limits, with no catch-up after a missed week. "
        "Allocation controllers only; switching cadence is a new plan version.",
        examples=["weekly"],
    )
    maintenance_band_kg: Annotated[float, Strict()] | None = Field(
        default=None,
        gt=0,
        le=10,
        description="Weekly cadence: once the reference is within this many kg of the target "
        "(a maintenance plan, or any plan near its end), the week's targets stay last week's "
        "while the output is within this many kg of the reference (default 1.0)",
        examples=[1.0],
    )

    @field_validator("cadence")
    @classmethod
    def _weekly_needs_allocation(cls, value: Cadence, info: ValidationInfo) -> Cadence:
        controller = info.data.get("controller")
        if value == "weekly" and controller not in (None, "allocation_fl", "allocation_smc"):
            raise ValueError("weekly advice needs an allocation controller (allocation_fl or "
                             f"allocation_smc), not {controller}")  # fmt: skip
        return value

    @model_validator(mode="after")
    def _both_change_weights_or_neither(self) -> Self:
        given = (self.ei_change_weight is None, self.delta_change_weight is None)
        if given[0] != given[1]:
            raise ValueError("give both ei_change_weight and delta_change_weight, or neither")
        if (self.ei_change_weight == 0) != (self.delta_change_weight == 0):
            raise ValueError("change weights are both 0 (no penalty) or both > 0")
        return self


_UNITS_TEXT = (
    "The units the subject's figures are shown in when a request names none (the `units` "
    "query parameter): masses in kg or lb, energies in kcal or kJ; stored figures stay kg "
    "and kcal (decision: units at the edge)"
)


class PreferredUnits(InputModel):
    """The subject's units: on create an absent member is SI (kg, kcal); on a patch an absent
    member is kept."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"mass": "lb", "energy": "kJ"}]})

    mass: MassUnit = Field("kg", description="Masses and mass slopes: kg or lb")
    energy: EnergyUnit = Field("kcal", description="Energies (kcal/day or kJ/day): kcal or kJ")


class PreferredUnitsRead(ReadModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"mass": "kg", "energy": "kcal"}]})

    mass: MassUnit = Field(description="Masses and mass slopes: kg or lb")
    energy: EnergyUnit = Field(description="Energies (kcal/day or kJ/day): kcal or kJ")


class SubjectCreate(InputModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "external_id": "patient-0042",
                    "sex": "male",
                    "birth_date": "1980-03-14",
                    "height_cm": 180.0,
                    "baseline": BASELINE_EXAMPLE,
                    "plan": PLAN_EXAMPLE,
                }
            ]
        }
    )

    external_id: ExternalId | None = None
    sex: Sex
    birth_date: BirthDate | None = None
    height_cm: HeightCm | None = None
    preferred_units: PreferredUnits | None = Field(default=None, description=_UNITS_TEXT)
    baseline: BaselineIn
    plan: PlanIn


class SubjectUpdate(InputModel):
    """Changed fields only; a ``plan`` creates a new plan version (history is kept)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"plan": PLAN_EXAMPLE}]})

    external_id: ExternalId | None = None
    sex: Sex | None = None
    birth_date: BirthDate | None = None
    height_cm: HeightCm | None = None
    preferred_units: PreferredUnits | None = Field(default=None, description=_UNITS_TEXT)
    plan: PlanIn | None = None

    @model_validator(mode="after")
    def _not_empty(self) -> Self:
        if not self.model_fields_set:
            raise ValueError("at least one field is required")
        if "sex" in self.model_fields_set and self.sex is None:
            raise ValueError("sex cannot be cleared")
        if "preferred_units" in self.model_fields_set and self.preferred_units is None:
            raise ValueError("preferred_units cannot be cleared (send kg and kcal)")
        if "plan" in self.model_fields_set and self.plan is None:
            raise ValueError("plan cannot be cleared")
        return self


Source = Literal["measured", "estimated", "derived"]


class FigureSource(ReadModel):
    """Where one baseline figure comes from."""

    source: Source = Field(
        description="measured (given, or a DXA on the baseline date), estimated (a published "
        "equation) or derived (the remainder of the weight)"
    )
    equation: str | None = Field(
        default=None,
        description="The equation, when not measured: jackson-2002-bmi-age (body fat from age "
        "and BMI), mifflin-st-jeor-1990-x-pal (resting rate times activity level), "
        "silva-ecf (ECF from sex, age, height and weight), ecf-25/70-of-fat-free-mass (when "
        "age or height is unknown), weight-minus-fat-and-ecf; publications in decisions 0022 "
        "and 0026",
        examples=["jackson-2002-bmi-age"],
    )


class BaselineSources(ReadModel):
    fat_mass_kg: FigureSource
    lean_mass_kg: FigureSource
    ecf_kg: FigureSource
    energy_intake_kcal: FigureSource


class BaselineRead(ReadModel):
    date: date
    weight_kg: float
    fat_mass_kg: float
    lean_mass_kg: float
    ecf_kg: float
    lean_derived: bool
    ecf_derived: bool
    energy_intake_kcal: float
    physical_activity_level: float | None = Field(
        description="The activity level the intake was estimated with (None: intake measured)"
    )
    activity_delta: float
    energy_intake_source: IntakeSource = Field(
        description="What energy_intake_kcal is: food_record, measured or estimated"
    )
    maintenance_kcal: float = Field(
        description="The expenditure at baseline the model's energy scale rests on (kcal/day):"
        " the intake the body would hold its weight at (decision 0026)"
    )
    maintenance_sd_kcal: float = Field(
        description="Its standard deviation (kcal/day): part of intake_bias_kcal's interval"
        " that no weigh-in removes"
    )
    sources: BaselineSources = Field(
        description="Per baseline figure: measured, derived or estimated, and with which equation"
    )


class Range(ReadModel):
    min: float
    max: float


class BoundsRead(ReadModel):
    energy_intake_kcal: Range
    activity_delta: Range


class PlanRead(ReadModel):
    version: int
    output: Output
    controller: Controller
    target_kg: float
    target_date: date
    initial_slope_kg_per_day: float
    bounds: BoundsRead
    ei_change_weight: float = Field(description="Day-to-day change weight of the intake in use")
    delta_change_weight: float = Field(description="Day-to-day change weight of delta in use")
    max_lean_fraction_of_loss: float | None = Field(
        default=None,
        description="Largest share of a loss that may be lean mass (None: no goal); the "
        "recommendation names max_lean_fraction_of_loss in active_bounds when it binds",
    )
    cadence: Cadence = Field(default="daily", description="`daily` or `weekly` advice")
    maintenance_band_kg: float = Field(
        default=1.0, description="Weekly cadence: the maintenance band in use (kg)"
    )
    created_at: datetime


class SubjectRead(ReadModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10",
                    "external_id": "patient-0042",
                    "sex": "male",
                    "birth_date": "1980-03-14",
                    "height_cm": 180.0,
                    "preferred_units": {"mass": "kg", "energy": "kcal"},
                    "baseline": {
                        **BASELINE_EXAMPLE,
                        "lean_derived": False,
                        "ecf_derived": False,
                        "physical_activity_level": None,
                        "energy_intake_source": "measured",
                        "maintenance_kcal": 3500.0,
                        "maintenance_sd_kcal": 210.0,
                        "sources": {
                            name: {"source": "measured", "equation": None}
                            for name in (
                                "fat_mass_kg",
                                "lean_mass_kg",
                                "ecf_kg",
                                "energy_intake_kcal",
                            )
                        },
                    },
                    "plan": {
                        **PLAN_EXAMPLE,
                        "version": 1,
                        "ei_change_weight": 200.0,
                        "delta_change_weight": 2e6,
                        "max_lean_fraction_of_loss": None,
                        "cadence": "daily",
                        "maintenance_band_kg": 1.0,
                        "created_at": "2026-01-01T08:00:00Z",
                    },
                    "created_at": "2026-01-01T08:00:00Z",
                    "updated_at": "2026-01-01T08:00:00Z",
                }
            ]
        }
    )

    id: uuid.UUID
    external_id: str | None
    sex: Sex
    birth_date: date | None
    height_cm: float | None
    preferred_units: PreferredUnitsRead = Field(description=_UNITS_TEXT)
    baseline: BaselineRead
    plan: PlanRead
    created_at: datetime
    updated_at: datetime
