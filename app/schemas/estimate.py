"""Derived data read by clients: per-day estimates and issued recommendations."""

from __future__ import annotations

import uuid
from datetime import date, datetime
from datetime import date as Day
from typing import Literal

from pydantic import ConfigDict, Field, SerializationInfo, field_serializer

from app.core import explanation, reasons
from app.core.vocabulary import Controller, ReasonCode, Status
from app.schemas.common import ReadModel, units_of

WeightFlag = Literal["suspected_fluid_shift", "suspected_wrong_person"]


class EstimateRead(ReadModel):
    """The estimate for the morning of ``date``: fat, lean, ECF and body mass with their 90%
    intervals are the intake-bias filter's mean and covariance (one probabilistic estimate);
    the paper's soft-switching observer, which drives the controllers, is given beside them
    (``observer_*``; decision 0026)."""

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
                    "observer_fat_mass_kg": 28.05,
                    "observer_lean_mass_kg": 43.55,
                    "observer_ecf_kg": 24.81,
                    "observer_weight_kg": 96.25,
                    "measured_weight_kg": 96.4,
                    "days_since_dxa": 12,
                    "inputs_assumed": False,
                    "fat_mass_low_kg": 27.02,
                    "fat_mass_high_kg": 28.80,
                    "lean_mass_low_kg": 42.55,
                    "lean_mass_high_kg": 44.69,
                    "ecf_low_kg": 24.31,
                    "ecf_high_kg": 25.45,
                    "weight_low_kg": 95.93,
                    "weight_high_kg": 96.89,
                    "intake_bias_kcal": 412.0,
                    "intake_bias_low_kcal": 301.5,
                    "intake_bias_high_kcal": 522.5,
                    "adherence": 0.81,
                    "weight_score_sd": 0.4,
                    "flags": [],
                }
            ]
        },
    )

    date: date
    fat_mass_kg: float = Field(description="Fat mass (kg), the filter's mean.")
    lean_mass_kg: float = Field(description="Lean mass (kg), the filter's mean.")
    ecf_kg: float = Field(description="Extracellular fluid (kg), the filter's mean.")
    weight_kg: float = Field(
        description="Body mass (kg): fat + lean + ECF, without the morning's transient water"
        " (measured_weight_kg is what the scale read)."
    )
    observer_fat_mass_kg: float | None = Field(
        None,
        description="The soft-switching observer's fat mass (kg), what the controllers use;"
        " null on rows from before it was stored.",
    )
    observer_lean_mass_kg: float | None = Field(None, description="The observer's lean mass (kg).")
    observer_ecf_kg: float | None = Field(
        None, description="The observer's extracellular fluid (kg)."
    )
    measured_weight_kg: float | None = Field(description="The morning's weigh-in as read.")
    observer_weight_kg: float | None = Field(
        None,
        description="The weigh-in the observer and the body-mass controllers used: the reading"
        " (one beyond 2 sd of the filter's prediction pulled in to 2 sd first) less the filter's"
        " transient water and scale offset, so a salty morning is not read as tissue"
        " (decision 0032).",
    )
    days_since_dxa: int | None
    weight_score_sd: float | None = Field(
        None,
        description="The weigh-in against the filter's prediction, in standard deviations"
        " (null: not weighed); beyond 2 it is Huber-weighted: it moves the estimates no more"
        " than one at 2 sd would; beyond 3 it is flagged (decision 0032).",
    )
    flags: list[WeightFlag] = Field(
        default_factory=list,
        description="suspected_fluid_shift: the weigh-in is 3-8 sd from the prediction (a"
        " salty meal, a weekend); suspected_wrong_person: beyond 8 sd (someone else on the"
        " scale, a typo). Each clears when the weight returns.",
    )
    inputs_assumed: bool = Field(
        description="The previous day's intake or activity was not logged: the intake-bias "
        "filter's implied intake (recent logged mean plus the bias) or the latest logged "
        "activity stood in for it, never 0 kcal and never the recommendation issued then."
    )
    fat_mass_low_kg: float | None = Field(
        None, description="Lower end of the 90% interval of the fat mass (kg)."
    )
    fat_mass_high_kg: float | None = Field(
        None, description="Upper end of the 90% interval of the fat mass (kg)."
    )
    lean_mass_low_kg: float | None = Field(
        None, description="Lower end of the 90% interval of the lean mass (kg)."
    )
    lean_mass_high_kg: float | None = Field(
        None, description="Upper end of the 90% interval of the lean mass (kg)."
    )
    ecf_low_kg: float | None = Field(
        None, description="Lower end of the 90% interval of the extracellular fluid (kg)."
    )
    ecf_high_kg: float | None = Field(
        None, description="Upper end of the 90% interval of the extracellular fluid (kg)."
    )
    weight_low_kg: float | None = Field(
        None, description="Lower end of the 90% interval of the body mass (kg)."
    )
    weight_high_kg: float | None = Field(
        None, description="Upper end of the 90% interval of the body mass (kg)."
    )
    intake_bias_kcal: float | None = Field(
        None,
        description="Estimated intake bias: what the body took in minus what was logged "
        "(kcal/day; positive when intake is under-reported), from the weight and DXA "
        "residuals. None on a row stored before the estimator existed.",
    )
    intake_bias_low_kcal: float | None = Field(
        None, description="Lower end of the 90% interval of the intake bias (kcal/day)."
    )
    intake_bias_high_kcal: float | None = Field(
        None, description="Upper end of the 90% interval of the intake bias (kcal/day)."
    )
    adherence: float | None = Field(
        None,
        description="Logged intake over the intake the weight implies, summed over the 14 "
        "days before this morning (an unlogged day counts 0 logged): 1 is a complete and "
        "unbiased log. None before the first day.",
    )


class Interval(ReadModel):
    min: float
    max: float


class BoundsInForce(ReadModel):
    """The bounds the day's recommendation respected: the plan's, narrowed by the intake
    floor's schedule and the daily-step rails."""

    energy_intake_kcal: Interval
    activity_delta: Interval


RecommendationStatus = Status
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


class Reason(ReadModel):
    """One reason for a recommendation: a stable code and the figures behind it."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "code": "intake_correction",
                    "figures": {
                        "intake_bias_kcal": 412.0,
                        "model_energy_intake_kcal": 3556.2,
                        "energy_intake_kcal": 3144.2,
                    },
                }
            ]
        }
    )

    code: ReasonCode = Field(
        description="What the advice rests on or what held it back. The record's status (ok, "
        "saturated, insufficient_data, stale); a bound or safety limit that held (ei_min, "
        "ei_max, delta_min, delta_max, clinical_floor, max_weekly_loss, "
        "max_lean_fraction_of_loss); the estimate behind it (expenditure, intake_correction, "
        "distance_to_plan, fat_distance_to_plan); the latest weigh-in's flag "
        "(suspected_fluid_shift, suspected_wrong_person); gaps in the logs (days_unlogged, "
        "inputs_assumed). Codes are never renamed."
    )
    figures: dict[str, float] = Field(
        description="The figures behind it, each name ending with its unit: _kg (kg), _kcal "
        "(kcal/day), _kg_per_day, _sd (standard deviations), _fraction, days; activity_delta "
        "in kcal/kg/day. Always in these units, whatever the explanation's."
    )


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
                    "reasons": [
                        {"code": "ok", "figures": {}},
                        {"code": "expenditure", "figures": {"expenditure_kcal": 3480.6}},
                        {
                            "code": "intake_correction",
                            "figures": {
                                "intake_bias_kcal": 412.0,
                                "model_energy_intake_kcal": 3556.2,
                                "energy_intake_kcal": 3144.2,
                            },
                        },
                        {
                            "code": "distance_to_plan",
                            "figures": {
                                "distance_kg": -0.1,
                                "output_kg": 92.17,
                                "reference_kg": 92.27,
                            },
                        },
                    ],
                    "explanation": "Your log seems to miss about 410 kcal a day, so the "
                    "target you log is set lower. You are 0.1 kg below your plan today.",
                    "issued_at": "2026-05-02T07:31:12Z",
                }
            ]
        },
    )

    id: uuid.UUID | None = None
    date: date
    version: int | None = None
    energy_intake_kcal: float = Field(
        description="The intake to eat, expressed in what the subject will log: the model's "
        "intake (model_energy_intake_kcal) minus the estimated intake bias "
        "(intake_bias_kcal), so a subject who under-logs by 400 kcal/day is told a number "
        "400 below what the body needs. The plan's intake bounds are in these terms."
    )
    intake_bias_kcal: float | None = Field(
        None,
        description="The intake bias folded into energy_intake_kcal (kcal/day; None on a "
        "record issued before the estimator existed).",
    )
    model_energy_intake_kcal: float | None = Field(
        None, description="The intake the model asked for, before the bias is folded in."
    )
    activity_delta: float
    physical_activity_kcal: float
    reference_kg: float
    output_kg: float
    controller: Controller
    status: RecommendationStatus
    active_bounds: list[ActiveBound]
    bounds: BoundsInForce | None = None
    residual_slope_kg_per_day: float | None = None
    check_in_date: Day | None = Field(
        None,
        description="Weekly plans: the check-in these targets were set on; they stand until "
        "the next one (7 days after it from the plan's start). None under a daily plan.",
    )
    reasons: list[Reason] = Field(
        default_factory=list,
        description="Why the advice is what it is, stored with the record when it was issued: "
        "its status first, then each bound that held, the estimate behind it, the latest "
        "weigh-in's flag and gaps in the logs. Empty on a record issued before reasons were "
        "stored.",
    )
    explanation: str = Field(
        "",
        description="One or two plain sentences made from reasons when the record is read "
        "(never stored), in the response's units (`units`, else the subject's preferred "
        "units): what held the advice back first, what it rests on last. Empty when the "
        "record has no reasons.",
    )
    issued_at: datetime

    @field_serializer("explanation")
    def _in_units(self, text: str, info: SerializationInfo) -> str:
        # the sentences are made again in the response's units (the figures convert by name)
        shown = units_of(info.context)
        if shown is None or not self.reasons:
            return text
        stored = tuple(reasons.Reason(r.code, r.figures) for r in self.reasons)
        return explanation.explain(stored, shown)


class ReferencePoint(ReadModel):
    """The plan's reference value for the morning of ``date``."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"date": "2026-05-02", "day": 120, "reference_kg": 92.27}]}
    )

    date: date
    day: int
    reference_kg: float
