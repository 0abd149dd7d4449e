"""Controllers: time-delayed control (TDC), switching INC/PI, and the FL/SMC allocation demand.

Error convention: e = y - y_d, positive when the subject is heavier than planned. The model-free
controllers act on the activity coefficient delta (kcal/kg/day) with a daily step (Delta = 1 day).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from app.core.errors import ParameterError
from app.core.model import ControlModel, FloatArray, State
from app.core.vocabulary import Output


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ParameterError(name, f"must be finite, got {value!r}")


@dataclass(frozen=True, slots=True)
class DeltaBounds:
    """Bounds on the recommended activity coefficient (kcal/kg/day)."""

    lower: float = 0.0
    upper: float = 20.0

    def __post_init__(self) -> None:
        _finite("delta_min", self.lower)
        _finite("delta_max", self.upper)
        if self.lower > self.upper:
            raise ParameterError("delta_min", f"must be <= delta_max ({self.upper!r})")

    def clip(self, value: float) -> tuple[float, bool]:
        """``value`` clipped to the bounds, and whether it was clipped."""
        clipped = min(self.upper, max(self.lower, value))
        return clipped, clipped != value


@dataclass(frozen=True, slots=True)
class TDCGains:
    """TDC gains: g_bar, the nominal C g (kg/day per kcal/kg/day, < 0), and Pi > 0 (1/day)."""

    g_bar: float = -0.1
    Pi: float = 10.0

    def __post_init__(self) -> None:
        _finite("g_bar", self.g_bar)
        _finite("Pi", self.Pi)
        if not self.g_bar < 0:
            raise ParameterError(
                "g_bar", f"must be < 0 (more activity, faster loss), got {self.g_bar!r}"
            )
        if not self.Pi > 0:
            raise ParameterError("Pi", f"must be > 0, got {self.Pi!r}")


def tdc(u_prev: float, yd_slope: float, y_slope_prev: float, e: float, gains: TDCGains) -> float:
    """Time-delayed control law u_k = u_{k-1} + (y_d'(k) - y'(k-1) - Pi e_k) / g_bar.

    ``y_slope_prev`` is the last day's measured slope y_k - y_{k-1} (kg/day). Clip the result
    outside if bounds apply: the incremental form then carries the clipped input forward, which is
    its anti-windup.
    """
    return u_prev + (yd_slope - y_slope_prev - gains.Pi * e) / gains.g_bar


@dataclass(frozen=True, slots=True)
class SwitchingGains:
    """Switching INC/PI gains (the paper's body-mass values as defaults; k2 = 0.7 for fat)."""

    delta0: float = 4.0
    k1: float = 0.5
    xi: float = 1.0
    k2: float = 0.2
    k3: float = 0.4

    def __post_init__(self) -> None:
        for name in ("delta0", "k1", "xi", "k2", "k3"):
            _finite(name, getattr(self, name))
        if not self.xi > 0:
            raise ParameterError("xi", f"must be > 0, got {self.xi!r}")


@dataclass(frozen=True, slots=True)
class SwitchingStep:
    """One day of the switching controller: command, chosen branch and the new integral."""

    delta: float
    branch: Literal["inc", "pi"]
    integral: float
    clipped: bool


def switching(
    integral: float,
    y0: float,
    y: float,
    e: float,
    gains: SwitchingGains,
    bounds: DeltaBounds | None = None,
    dt: float = 1.0,
) -> SwitchingStep:
    """delta = min(delta_INC, delta_PI) with conditional integration.

    delta_INC = delta0 + k1 sgn(y0 - y) |y0 - y|^xi, delta_PI = k2 e + k3 * integral(e). The
    integral grows by e dt only on days the PI branch is chosen and the command is not clipped
    (an integrator running from day 0 winds up).
    """
    d = y0 - y
    inc = gains.delta0 + gains.k1 * math.copysign(abs(d) ** gains.xi, d)
    pi = gains.k2 * e + gains.k3 * integral
    branch: Literal["inc", "pi"] = "pi" if pi < inc else "inc"
    delta = pi if branch == "pi" else inc
    clipped = False
    if bounds is not None:
        delta, clipped = bounds.clip(delta)
    if branch == "pi" and not clipped:
        integral += e * dt
    return SwitchingStep(delta=delta, branch=branch, integral=integral, clipped=clipped)


@dataclass(frozen=True, slots=True)
class AllocationGains:
    """FL and SMC gains: lambda_fl, lambda_sm (1/day) and Gamma (kg/day)."""

    lambda_fl: float = 0.7
    lambda_sm: float = 0.1
    Gamma: float = 0.01

    def __post_init__(self) -> None:
        for name in ("lambda_fl", "lambda_sm", "Gamma"):
            _finite(name, getattr(self, name))
            if getattr(self, name) < 0:
                raise ParameterError(name, f"must be >= 0, got {getattr(self, name)!r}")


OUTPUT_ROWS: dict[str, tuple[float, float, float]] = {
    "body_mass": (1.0, 1.0, 1.0),
    "fat_mass": (1.0, 0.0, 0.0),
}


def allocation_demand(
    model: ControlModel,
    output: Output,
    x_hat: State,
    y_bm: float,
    yd_slope: float,
    e: float,
    mode: Literal["fl", "smc"],
    gains: AllocationGains,
    error_integral: float = 0.0,
    slope_bias: float = 0.0,
) -> tuple[FloatArray, float]:
    """The equality row A u = b of the allocation QP, u = [EI, delta].

    A = C g(x_hat, y), b = y_d' - lambda e - C f (FL), minus Gamma sgn(S) for SMC with
    S = e + lambda_sm * integral(e) (``error_integral`` is the daily sum of e up to today).
    ``slope_bias`` (kg/day of the output, :mod:`app.core.mismatch`) is subtracted from b: the
    slope the model misses; 0 is the paper's law.
    """
    C = np.asarray(OUTPUT_ROWS[output])
    A = C @ model.g(x_hat, y_bm)
    Cf = float(C @ model.f(x_hat, y_bm))
    if mode == "fl":
        b = yd_slope - gains.lambda_fl * e - Cf
    else:
        S = e + gains.lambda_sm * error_integral
        b = yd_slope - gains.lambda_sm * e - Cf - gains.Gamma * float(np.sign(S))
    return A, b - slope_bias
