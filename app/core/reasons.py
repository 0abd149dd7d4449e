"""Why a recommendation is what it is: structured reasons from the facts behind it.

A reason is a code (:data:`app.core.vocabulary.ReasonCode`) with the figures behind it, in SI
and the service's units: masses in kg, energies in kcal/day, slopes in kg/day, counts in days,
shares as fractions. Each figure's name ends with its unit (``distance_kg``, ``expenditure_kcal``,
``days``, ``_fraction``, ``_sd``). Records store the reasons; sentences are made from them when
read (:mod:`app.core.explanation`), never stored.

Codes and their figures
-----------------------
ok, saturated (residual_slope_kg_per_day), insufficient_data (days_since_weigh_in, when one is
known), stale (days_since_log)
    The record's status, one per record.
ei_min, ei_max (energy_intake_kcal), delta_min, delta_max (activity_delta, kcal/kg/day, and
physical_activity_kcal)
    A bound of the plan held, at its value in force that day (in logged terms for intake).
clinical_floor (clinical_floor_kcal, energy_intake_kcal), max_weekly_loss (max_weekly_loss_kg,
max_weekly_loss_fraction), max_lean_fraction_of_loss (max_lean_fraction_of_loss_fraction)
    A safety limit held (decision 0022).
expenditure (expenditure_kcal)
    The control model's energy expenditure at the estimate under the advised inputs.
intake_correction (intake_bias_kcal, model_energy_intake_kcal, energy_intake_kcal)
    The intake bias folded into the intake told (decision 0023).
distance_to_plan, fat_distance_to_plan (distance_kg, output_kg, reference_kg)
    The controlled output (body mass, or fat mass) less the plan's reference.
suspected_fluid_shift, suspected_wrong_person (weight_score_sd)
    The latest weigh-in's flag (decision 0032).
days_unlogged (days), inputs_assumed (no figures)
    Gaps in the logs: days with nothing logged before the advised one; the day before it
    missing an intake or an activity (decision 0033).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

from app.core.errors import ParameterError
from app.core.vocabulary import REASON_CODES, Output, ReasonCode, Status

WEEK_DAYS = 7.0

_BOUND_CODES: frozenset[str] = frozenset(
    {"ei_min", "ei_max", "delta_min", "delta_max", "clinical_floor", "max_weekly_loss",
     "max_lean_fraction_of_loss"}
)  # fmt: skip
_FLAG_CODES: frozenset[str] = frozenset({"suspected_fluid_shift", "suspected_wrong_person"})


@dataclass(frozen=True, slots=True)
class Reason:
    """One reason: its code and the figures behind it (name -> value, units in the names)."""

    code: ReasonCode
    figures: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.code not in REASON_CODES:
            raise ParameterError("code", f"unknown reason code {self.code!r}")
        for name, value in self.figures.items():
            if not math.isfinite(value):
                raise ParameterError(f"figures.{name}", f"must be finite, got {value!r}")


@dataclass(frozen=True, slots=True)
class Facts:
    """What one recommendation rests on. Intakes in kcal/day, masses in kg, slopes in kg/day.

    Attributes
    ----------
    status, active_bounds, output
        The record's status, the bounds that held (names of the schemas' ``ActiveBound``) and
        the controlled output.
    output_kg, reference_kg
        The controlled output on the advised morning and the plan's reference for it.
    body_mass_kg
        The body mass the advice used (the weigh-in, else the estimate).
    energy_intake_kcal, model_energy_intake_kcal
        The intake told (in what the subject logs) and the one the model asked for.
    intake_bias_kcal
        The intake bias folded in (None: not estimated).
    activity_delta, physical_activity_kcal
        The advised activity (kcal/kg/day) and its energy.
    limits
        The bounds in force, (EI min, EI max, delta min, delta max), the intakes as told.
    clinical_floor_kcal, max_weekly_loss_fraction, max_lean_fraction_of_loss
        The safety limits advised under (the last None without a lean goal).
    expenditure_kcal
        The model's expenditure under the advised inputs (None: not computed).
    residual_slope_kg_per_day
        How far the advised slope falls from the demanded one (saturated advice).
    flags
        The latest weigh-in's flags (``suspected_fluid_shift``, ``suspected_wrong_person``).
    weight_score_sd
        That weigh-in against the filter's prediction, in sd (None: not known).
    days_since_log
        Days with nothing logged before the advised day (0 when advice follows the latest log).
    days_since_weigh_in
        Mornings from the latest weigh-in to the advised one (None: never weighed).
    inputs_assumed
        The day before the advised one lacked a logged intake or activity.
    """

    status: Status
    active_bounds: Sequence[str]
    output: Output
    output_kg: float
    reference_kg: float
    body_mass_kg: float
    energy_intake_kcal: float
    model_energy_intake_kcal: float
    intake_bias_kcal: float | None
    activity_delta: float
    physical_activity_kcal: float
    limits: tuple[float, float, float, float]
    clinical_floor_kcal: float
    max_weekly_loss_fraction: float
    max_lean_fraction_of_loss: float | None = None
    expenditure_kcal: float | None = None
    residual_slope_kg_per_day: float = 0.0
    flags: Sequence[str] = ()
    weight_score_sd: float | None = None
    days_since_log: int = 0
    days_since_weigh_in: int | None = None
    inputs_assumed: bool = False


def reasons_of(facts: Facts) -> tuple[Reason, ...]:
    """The reasons of one recommendation, in a fixed order: status, bounds (in the order they
    held), the estimate behind it, the weigh-in's flags, gaps in the logs."""
    out = [_status(facts)]
    out.extend(_bound(facts, name) for name in facts.active_bounds if name in _BOUND_CODES)
    if facts.expenditure_kcal is not None:
        out.append(Reason("expenditure", {"expenditure_kcal": facts.expenditure_kcal}))
    if facts.intake_bias_kcal is not None:
        out.append(
            Reason(
                "intake_correction",
                {
                    "intake_bias_kcal": facts.intake_bias_kcal,
                    "model_energy_intake_kcal": facts.model_energy_intake_kcal,
                    "energy_intake_kcal": facts.energy_intake_kcal,
                },
            )
        )
    code: ReasonCode = "distance_to_plan" if facts.output == "body_mass" else "fat_distance_to_plan"
    out.append(
        Reason(
            code,
            {
                "distance_kg": facts.output_kg - facts.reference_kg,
                "output_kg": facts.output_kg,
                "reference_kg": facts.reference_kg,
            },
        )
    )
    score = {} if facts.weight_score_sd is None else {"weight_score_sd": facts.weight_score_sd}
    out.extend(Reason(cast(ReasonCode, f), score) for f in facts.flags if f in _FLAG_CODES)
    if facts.days_since_log > 0 and facts.status != "stale":
        out.append(Reason("days_unlogged", {"days": float(facts.days_since_log)}))
    if facts.inputs_assumed:
        out.append(Reason("inputs_assumed"))
    return tuple(out)


def _status(facts: Facts) -> Reason:
    if facts.status == "saturated":
        return Reason("saturated", {"residual_slope_kg_per_day": facts.residual_slope_kg_per_day})
    if facts.status == "stale":
        return Reason("stale", {"days_since_log": float(facts.days_since_log)})
    if facts.status == "insufficient_data":
        days = facts.days_since_weigh_in
        return Reason("insufficient_data", {} if days is None else {"days_since_weigh_in": days})
    return Reason("ok")


def _bound(facts: Facts, bound: str) -> Reason:
    """The reason of the bound named ``bound`` (one of ``_BOUND_CODES``)."""
    name = cast(ReasonCode, bound)
    ei_lo, ei_hi, d_lo, d_hi = facts.limits
    if name in ("ei_min", "ei_max"):
        return Reason(name, {"energy_intake_kcal": ei_lo if name == "ei_min" else ei_hi})
    if name in ("delta_min", "delta_max"):
        delta = d_lo if name == "delta_min" else d_hi
        return Reason(
            name, {"activity_delta": delta, "physical_activity_kcal": delta * facts.body_mass_kg}
        )
    if name == "clinical_floor":
        return Reason(
            "clinical_floor",
            {
                "clinical_floor_kcal": facts.clinical_floor_kcal,
                "energy_intake_kcal": facts.energy_intake_kcal,
            },
        )
    if name == "max_weekly_loss":
        rate = facts.max_weekly_loss_fraction
        return Reason(
            "max_weekly_loss",
            {"max_weekly_loss_kg": rate * facts.body_mass_kg, "max_weekly_loss_fraction": rate},
        )
    goal = facts.max_lean_fraction_of_loss
    return Reason(
        "max_lean_fraction_of_loss",
        {} if goal is None else {"max_lean_fraction_of_loss_fraction": goal},
    )


def as_json(reasons: Sequence[Reason]) -> list[dict[str, Any]]:
    """The stored form: a list of ``{"code": ..., "figures": {name: value}}``."""
    return [
        {"code": r.code, "figures": {k: float(v) for k, v in r.figures.items()}} for r in reasons
    ]


def from_json(stored: Sequence[Mapping[str, Any]] | None) -> tuple[Reason, ...]:
    """The reasons of a stored record (none for a record from before they were stored); a code
    this version does not know (stored by a later one) is left out."""
    if not stored:
        return ()
    return tuple(
        Reason(item["code"], {k: float(v) for k, v in (item.get("figures") or {}).items()})
        for item in stored
        if item.get("code") in REASON_CODES
    )
