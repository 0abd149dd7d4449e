"""What a FHIR import hands the use case, and what it answers (the Bundle itself is mapped in
``app.api.fhir``)."""

from __future__ import annotations

from pydantic import Field

from app.schemas.common import InputModel, ReadModel
from app.schemas.day import DayBatchItem, DayRead
from app.schemas.estimate import EstimateRead, RecommendationRead
from app.schemas.measurement import MeasurementCreate, MeasurementRead

MAX_IMPORTED_DAYS = 1000
MAX_IMPORTED_MEASUREMENTS = 100


class ObservationImport(InputModel):
    """The days and DXA results read from a Bundle, in the JSON routes' own shapes."""

    days: list[DayBatchItem] = Field(
        default_factory=list,
        max_length=MAX_IMPORTED_DAYS,
        description="One item per date: the body weight (and intake) observed that day",
    )
    measurements: list[MeasurementCreate] = Field(
        default_factory=list,
        max_length=MAX_IMPORTED_MEASUREMENTS,
        description="One DXA result per date: its body fat mass (and lean mass)",
    )


class ObservationImportResponse(ReadModel):
    """What the import stored: the days, the DXA results, and the estimate and recommendation
    as of its latest date."""

    days: list[DayRead] = Field(description="The stored days, in date order")
    measurements: list[MeasurementRead] = Field(
        description="The DXA results of the Bundle as stored (one already stored with the same "
        "values is kept, not stored twice)"
    )
    estimate: EstimateRead | None = Field(
        description="The observer's estimate for the import's latest date"
    )
    recommendation: RecommendationRead | None = Field(
        description="The next recommendation (null while the subject has no plan)"
    )
