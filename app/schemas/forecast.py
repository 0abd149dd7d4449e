"""The forecast contract, shared by ``bodycomp forecast`` and ``POST /v1/forecast``."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

from app.limits import MAX_FORECAST_DAYS, MAX_SUBJECT_FORECAST_DAYS
from app.schemas.common import RoundedModel, WholeNumber, si_named

# Strict: JSON numbers only (an int is a number); never strings or booleans
Kg = Annotated[float, Strict(), Field(gt=0, le=400)]
Kcal = Annotated[float, Strict(), Field(ge=0, le=15000)]
Delta = Annotated[float, Strict(), Field(ge=0, le=100)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _in_si(cls, data: Any) -> Any:
        return si_named(data, cls.model_fields)  # weight_lb, energy_intake_kj (app.core.units)


class ForecastBaseline(_Strict):
    """The subject at steady state on day 0."""

    weight_kg: Annotated[float, Strict(), Field(ge=20, le=400)]
    fat_mass_kg: Kg
    lean_mass_kg: Kg | None = None
    ecf_kg: Kg | None = None
    energy_intake_kcal: Annotated[float, Strict(), Field(gt=0, le=15000)]
    activity_delta: Delta = 0.0

    @model_validator(mode="after")
    def _fat_below_weight(self) -> Self:
        if self.fat_mass_kg >= self.weight_kg:
            raise ValueError("fat_mass_kg must be below weight_kg")
        return self


class ScheduleItem(_Strict):
    """From ``from_day`` on (until the next item): intake and activity."""

    from_day: Annotated[
        int,
        Strict(),
        Field(ge=0, le=MAX_FORECAST_DAYS, description="First day of the entry (0: day 0)"),
        WholeNumber,
    ]
    energy_intake_kcal: Kcal
    activity_delta: Delta


ForecastModel = Literal["paper", "hall"]


class ForecastPerson(_Strict):
    """Who the subject is, for Hall's model: its baseline equations need sex, age and height."""

    sex: Literal["male", "female"]
    age_years: Annotated[float, Strict(), Field(ge=18, le=120)]
    height_m: Annotated[float, Strict(), Field(ge=1.0, le=2.5)]


class ForecastRequest(_Strict):
    """Simulate ``days`` days from the baseline under a piecewise-constant schedule.

    ``model`` is the physiology: the paper's three-compartment model (default) or Hall's adult
    model, which needs ``person`` and derives lean mass and ECF itself.
    """

    baseline: ForecastBaseline
    days: Annotated[
        int,
        Strict(),
        Field(
            ge=1,
            le=MAX_FORECAST_DAYS,
            description=f"Days to simulate, 1 to {MAX_FORECAST_DAYS} (a whole number; 90.0 is 90)",
        ),
        WholeNumber,
    ]
    schedule: Annotated[list[ScheduleItem], Field(max_length=MAX_FORECAST_DAYS)] = []
    model: ForecastModel = "paper"
    person: ForecastPerson | None = None

    @model_validator(mode="after")
    def _hall_needs_a_person(self) -> Self:
        if self.model == "hall":
            if self.person is None:
                raise ValueError("the hall model needs person (sex, age_years, height_m)")
            if self.baseline.lean_mass_kg is not None or self.baseline.ecf_kg is not None:
                raise ValueError("the hall model derives lean_mass_kg and ecf_kg itself")
        return self

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "examples": [
                {
                    "baseline": {
                        "weight_kg": 100,
                        "fat_mass_kg": 30,
                        "lean_mass_kg": 45,
                        "ecf_kg": 25,
                        "energy_intake_kcal": 3500,
                        "activity_delta": 0,
                    },
                    "days": 90,
                    "schedule": [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 5}],
                }
            ]
        },
    )


_BAND = (
    "The {1} end of the 90% band of the {0} per day (kg). It widens with the horizon: the "
    "starting estimate's uncertainty (a stored subject's intake-bias filter; a stateless "
    "forecast's baseline, its schedule taken as eaten), the model's error and each day's "
    "intake scatter about the schedule, grown by the model's own dynamics."
)


class ForecastResponse(RoundedModel):
    """Daily trajectory, N + 1 entries each (day 0 is the baseline)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "day": [0, 1, 2],
                    "weight_kg": [100.0, 99.79, 99.63],
                    "fat_mass_kg": [30.0, 29.94, 29.88],
                    "lean_mass_kg": [45.0, 44.99, 44.98],
                    "ecf_kg": [25.0, 24.86, 24.77],
                }
            ]
        }
    )

    day: list[int]
    weight_kg: list[float]
    fat_mass_kg: list[float]
    lean_mass_kg: list[float]
    ecf_kg: list[float]
    model: ForecastModel = Field(
        "paper",
        description="The physiology that produced the trajectory (`paper` or `hall`); Hall's "
        "lean mass holds glycogen and its water, so the compartments still sum to the weight.",
    )
    weight_low_kg: list[float] | None = Field(None, description=_BAND.format("body mass", "lower"))
    weight_high_kg: list[float] | None = Field(None, description=_BAND.format("body mass", "upper"))
    fat_mass_low_kg: list[float] | None = Field(None, description=_BAND.format("fat mass", "lower"))
    fat_mass_high_kg: list[float] | None = Field(
        None, description=_BAND.format("fat mass", "upper")
    )
    lean_mass_low_kg: list[float] | None = Field(
        None, description=_BAND.format("lean mass", "lower")
    )
    lean_mass_high_kg: list[float] | None = Field(
        None, description=_BAND.format("lean mass", "upper")
    )
    ecf_low_kg: list[float] | None = Field(None, description=_BAND.format("ECF", "lower"))
    ecf_high_kg: list[float] | None = Field(None, description=_BAND.format("ECF", "upper"))


class SubjectForecastRequest(_Strict):
    """Forecast a stored subject from its latest estimate.

    With ``schedule`` the subject follows that intake/activity schedule (``from_day`` counts from
    the latest estimate's day); without it, the plan's controller steers and the subject follows
    every recommendation. ``model`` is the physiology that plays the subject.
    """

    days: Annotated[
        int,
        Strict(),
        Field(
            ge=1,
            le=MAX_SUBJECT_FORECAST_DAYS,
            description=f"Days to forecast, 1 to {MAX_SUBJECT_FORECAST_DAYS} (a whole number; "
            "60.0 is 60); the forecast must end by 9999-12-31",
        ),
        WholeNumber,
    ]
    schedule: Annotated[list[ScheduleItem], Field(max_length=MAX_SUBJECT_FORECAST_DAYS)] | None = (
        None
    )
    model: ForecastModel = Field(
        "paper",
        description=(
            "The physiology that plays the subject: `paper`, the three-compartment model the "
            "controllers use (default), or `hall`, Hall's adult model, built from the subject's "
            "sex, age (completed years on the forecast's first day, from `birth_date`) and "
            "`height_cm`, in balance at the baseline weight, fat, intake and activity, and "
            "started from the latest estimate (glycogen at its baseline, no adaptive "
            "thermogenesis). A subject without any of those three fields gets 422 at "
            "`body.model`. Under the plan the controllers still use the paper's model."
        ),
    )

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "examples": [
                {"days": 60},
                {"days": 30, "schedule": [{"from_day": 0, "energy_intake_kcal": 2800,
                                           "activity_delta": 6}]},
                {"days": 60, "model": "hall"},
            ]
        },
    )  # fmt: skip


class SubjectForecastResponse(ForecastResponse):
    """The forecast with calendar dates; under the plan, also the recommended inputs per day."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "mode": "plan",
                    "day": [120, 121, 122],
                    "date": ["2026-05-03", "2026-05-04", "2026-05-05"],
                    "weight_kg": [92.17, 92.15, 92.1],
                    "fat_mass_kg": [24.99, 24.95, 24.91],
                    "lean_mass_kg": [42.37, 42.35, 42.34],
                    "ecf_kg": [24.82, 24.85, 24.85],
                    "energy_intake_kcal": [3144.2, 3124.0],
                    "activity_delta": [2.01, 2.05],
                }
            ]
        }
    )

    date: list[str]
    mode: Literal["schedule", "plan"]
    energy_intake_kcal: list[float] | None = Field(
        None,
        description="Under the plan: the intake the body takes in each day (the plan's "
        "bounds, which are in logged terms, moved by the estimated intake bias); the subject "
        "would log it minus that bias, as the recommendation says.",
    )
    activity_delta: list[float] | None = None
