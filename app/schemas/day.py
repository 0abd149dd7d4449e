"""Daily logs: morning weight, that day's intake (with optional macronutrients) and activity."""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Any, Self

from pydantic import ConfigDict, Field, Strict, ValidationInfo, field_validator, model_validator

from app.limits import MAX_BATCH_DAYS, MAX_FUTURE_DAYS, MAX_HISTORY_DAYS
from app.schemas.common import (
    ActivityDelta,
    ActivityKcal,
    FreeText,
    InputModel,
    IntakeKcal,
    IsoDate,
    ReadModel,
    WeightKg,
)
from app.schemas.estimate import EstimateRead, RecommendationRead, WeightFlag

Grams = Annotated[float, Strict(), Field(ge=0, le=4000, description="grams per day")]
FatGrams = Annotated[float, Strict(), Field(ge=0, le=2000, description="grams per day")]
Note = Annotated[FreeText, Field(min_length=1, max_length=500)]
DAY_FIELDS = (
    "weight_kg",
    "energy_intake_kcal",
    "carbohydrate_g",
    "fat_g",
    "protein_g",
    "activity_delta",
    "physical_activity_kcal",
    "note",
)
DAY_EXAMPLE: dict[str, Any] = {
    "weight_kg": 99.4,
    "energy_intake_kcal": 3100.0,
    "carbohydrate_g": 380.0,
    "fat_g": 100.0,
    "protein_g": 160.0,
    "activity_delta": 4.0,
}


class DayFields(InputModel):
    """Fields present overwrite the stored day (``null`` clears one); absent ones are kept."""

    weight_kg: WeightKg | None = None
    energy_intake_kcal: IntakeKcal | None = None
    carbohydrate_g: Grams | None = None
    fat_g: FatGrams | None = None
    protein_g: Grams | None = None
    activity_delta: ActivityDelta | None = None
    physical_activity_kcal: ActivityKcal | None = None
    note: Note | None = Field(
        default=None,
        description="Free text (tab, line feed and carriage return allowed, no other control "
        "characters); required to accept a weight jump over 5 kg",
    )

    @field_validator("physical_activity_kcal")
    @classmethod
    def _one_activity(cls, value: float | None, info: ValidationInfo) -> float | None:
        if value is not None and info.data.get("activity_delta") is not None:
            raise ValueError("give activity_delta or physical_activity_kcal, not both")
        return value

    @model_validator(mode="after")
    def _not_empty(self) -> Self:
        if not self.model_fields_set & set(DAY_FIELDS):
            raise ValueError(f"at least one of {', '.join(DAY_FIELDS)} is required")
        return self

    def given(self) -> dict[str, Any]:
        """The fields the client sent, with their values."""
        return {name: getattr(self, name) for name in DAY_FIELDS if name in self.model_fields_set}


class DayPut(DayFields):
    model_config = ConfigDict(json_schema_extra={"examples": [DAY_EXAMPLE]})


DAY_DATE_RULE = (
    f"from the subject's baseline date to tomorrow (UTC; {MAX_FUTURE_DAYS} day ahead at most), "
    f"and at most {MAX_HISTORY_DAYS} days after the baseline"
)


class DayBatchItem(DayFields):
    date: IsoDate = Field(description=f"The calendar day (YYYY-MM-DD), {DAY_DATE_RULE}")


class DayBatch(InputModel):
    """Many days at once (offline sync); stored all or nothing."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "days": [
                        {"date": "2026-01-02", **DAY_EXAMPLE},
                        {"date": "2026-01-03", "weight_kg": 99.1},
                    ]
                }
            ]
        }
    )

    days: list[DayBatchItem] = Field(
        min_length=1, max_length=MAX_BATCH_DAYS, description=f"1 to {MAX_BATCH_DAYS} days"
    )


class DayRead(ReadModel):
    date: date
    weight_kg: float | None
    energy_intake_kcal: float | None
    carbohydrate_g: float | None
    fat_g: float | None
    protein_g: float | None
    activity_delta: float | None
    physical_activity_kcal: float | None
    note: str | None
    updated_at: datetime
    flags: list[WeightFlag] = Field(
        default_factory=list,
        description="What the day's weigh-in suggests, as on its estimate: "
        "suspected_fluid_shift (3-8 sd from the prediction) or suspected_wrong_person (beyond "
        "8 sd); empty when it fits or was not weighed",
    )


class DayWriteResponse(ReadModel):
    """The stored day, the estimate for that day and the next recommendation."""

    day: DayRead
    estimate: EstimateRead | None
    recommendation: RecommendationRead | None


class DayBatchResponse(ReadModel):
    """The stored days; estimate and recommendation as of the latest day in the batch."""

    days: list[DayRead]
    estimate: EstimateRead | None
    recommendation: RecommendationRead | None
