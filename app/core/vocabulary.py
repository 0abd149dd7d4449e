"""The words the core, the schemas and the tables share, declared once: the controllers, the
controlled outputs, the statuses of a recommendation and the codes of its reasons."""

from __future__ import annotations

from typing import Literal, get_args

Controller = Literal["allocation_fl", "allocation_smc", "tdc", "switching"]
Output = Literal["body_mass", "fat_mass"]
Status = Literal["ok", "saturated", "insufficient_data", "stale"]
Cadence = Literal["daily", "weekly"]

CONTROLLERS: tuple[Controller, ...] = get_args(Controller)
OUTPUTS: tuple[Output, ...] = get_args(Output)
STATUSES: tuple[Status, ...] = get_args(Status)
CADENCES: tuple[Cadence, ...] = get_args(Cadence)
# the safety limits a recommendation may name in its active bounds (decision 0022): they hold
# the demand itself, whatever the plan's bounds
SAFETY_LIMITS: tuple[str, ...] = ("clinical_floor", "max_weekly_loss", "max_lean_fraction_of_loss")

# The codes of a recommendation's reasons (app/core/reasons.py): its status, the bound or
# safety limit that held, the estimate behind it, the latest weigh-in's flag and gaps in the
# data. Stored with each record; never renamed (a new meaning gets a new code).
ReasonCode = Literal[
    "ok",
    "saturated",
    "insufficient_data",
    "stale",
    "ei_min",
    "ei_max",
    "delta_min",
    "delta_max",
    "clinical_floor",
    "max_weekly_loss",
    "max_lean_fraction_of_loss",
    "expenditure",
    "intake_correction",
    "distance_to_plan",
    "fat_distance_to_plan",
    "suspected_fluid_shift",
    "suspected_wrong_person",
    "days_unlogged",
    "inputs_assumed",
]
REASON_CODES: tuple[ReasonCode, ...] = get_args(ReasonCode)
