"""The words the core, the schemas and the tables share, declared once: the controllers, the
controlled outputs and the statuses of a recommendation."""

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
