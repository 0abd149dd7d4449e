"""Cubic reference trajectory y_d(t) from (y0, s0) to (y1, s1) over a horizon, held after it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from app.core.errors import PlanError


@dataclass(frozen=True, slots=True)
class CubicReference:
    """Reference y_d(t) = y0 + s0 t + c2 t^2 + c3 t^3 on [0, H], y1 after H (t in days).

    Parameters
    ----------
    y0, y1 : float
        Start and target value (kg).
    s0, s1 : float
        Start and end slope (kg/day).
    horizon : float
        Days from the start to the target date, H > 0.
    start_day : float
        The day (since the baseline) on which the plan starts.

    Raises
    ------
    PlanError
        If the trajectory is not monotone from y0 to y1 (it would overshoot or turn back).
    """

    y0: float
    s0: float
    y1: float
    s1: float
    horizon: float
    start_day: float = 0.0
    c2: float = field(init=False)
    c3: float = field(init=False)

    def __post_init__(self) -> None:
        for name in ("y0", "s0", "y1", "s1", "horizon", "start_day"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise PlanError(name, f"must be finite, got {v!r}")
        H = self.horizon
        if not H > 0:
            raise PlanError("target_date", f"the horizon must be > 0 days, got {H!r}")
        dy = self.y1 - self.y0
        object.__setattr__(self, "c2", (3.0 * dy - (2.0 * self.s0 + self.s1) * H) / H**2)
        object.__setattr__(self, "c3", (-2.0 * dy + (self.s0 + self.s1) * H) / H**3)
        direction = math.copysign(1.0, dy) if dy != 0 else 0.0
        # The slope is a quadratic: check its sign at both ends and at its extremum.
        checks = [0.0, H]
        if self.c3 != 0:
            t_ext = -self.c2 / (3.0 * self.c3)
            if 0 < t_ext < H:
                checks.append(t_ext)
        scale = max(abs(dy) / H, 1e-9)
        for t in checks:
            if direction * self._slope_local(t) < -1e-9 * scale or (
                direction == 0 and abs(self._slope_local(t)) > 1e-12
            ):
                raise PlanError(
                    "initial_slope_kg_per_day",
                    f"the trajectory from {self.y0:g} to {self.y1:g} kg with slopes "
                    f"{self.s0:g} and {self.s1:g} kg/day over {H:g} days is not monotone",
                )

    def _slope_local(self, t: float) -> float:
        return self.s0 + 2.0 * self.c2 * t + 3.0 * self.c3 * t * t

    def value(self, day: float) -> float:
        """Reference value (kg) on ``day`` (days since the baseline)."""
        t = day - self.start_day
        if t <= 0:
            return self.y0 + self.s0 * t if t < 0 else self.y0
        if t >= self.horizon:
            return self.y1
        return self.y0 + self.s0 * t + self.c2 * t * t + self.c3 * t**3

    def slope(self, day: float) -> float:
        """Reference slope (kg/day) on ``day``: s0 before the start, 0 after the horizon."""
        t = day - self.start_day
        if t >= self.horizon:
            return 0.0
        return self._slope_local(max(t, 0.0))

    def max_rate(self) -> float:
        """Largest |slope| over the horizon (kg/day)."""
        candidates = [abs(self._slope_local(0.0)), abs(self._slope_local(self.horizon))]
        if self.c3 != 0:
            t_ext = -self.c2 / (3.0 * self.c3)
            if 0 < t_ext < self.horizon:
                candidates.append(abs(self._slope_local(t_ext)))
        return max(candidates)

    def check_rate(self, weight_kg: float, max_fraction_per_week: float = 0.01) -> None:
        """Reject the plan if it asks for more than ``max_fraction_per_week`` of body weight a week.

        The limit is taken against the lower of the start weight and the weight at the target,
        so a fast end of a long loss is caught too.
        """
        limit = max_fraction_per_week * weight_kg / 7.0
        rate = self.max_rate()
        if rate > limit * (1 + 1e-9):
            raise PlanError(
                "target_date",
                f"the plan needs up to {rate * 7:.2f} kg/week, above the safe limit of "
                f"{limit * 7:.2f} kg/week ({max_fraction_per_week:.1%} of {weight_kg:g} kg); "
                "choose a later target date",
            )
