"""The model-mismatch state: the part of the measured weight change the control model misses.

The allocation controllers invert the control model, y' = C (f + g u), so any steady error in
that model (another physiology, a biased intake log) becomes a tracking error of about
mismatch / lambda: with the sliding-mode lambda_sm = 0.1 per day, 0.03 kg/day of unexplained
loss leaves 0.3 kg behind. The mismatch is estimated as a slowly varying weight slope w (kg/day)
from each day's residual between the measured change and the model's prediction,

    w_k = w_{k-1} + kappa (y_k - y_{k-1} - C1 (f + g u)(x_hat_{k-1}, y_{k-1}, u_{k-1}) - w_{k-1}),

a first-order filter (the steady Kalman gain of a random-walk bias seen in white noise), and the
demand subtracts it: b = y_d' - lambda e - C f - w_C. For a fat-mass output, w_C is the fat share
of w, as for an energy surplus: w * g_F,EI / (g_F,EI + g_L,EI).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.errors import ParameterError
from app.core.model import ControlModel, State
from app.core.vocabulary import Output


@dataclass(frozen=True, slots=True)
class MismatchGains:
    """``rate`` kappa (1/day): the filter's time constant is about 1 / kappa days."""

    rate: float = 1.0 / 60.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and 0.0 < self.rate <= 1.0):
            raise ParameterError("rate", f"must be in (0, 1], got {self.rate!r}")


def predicted_slope(
    model: ControlModel, x_hat: State, y: float, EI: float, delta: float, ci_ratio: float
) -> float:
    """The control model's body-mass slope C1 (f + g u) (kg/day) at the estimate ``x_hat``."""
    dF, dL, dECF = model.derivative(x_hat, y, EI, delta, ci_ratio)
    return dF + dL + dECF


def update(bias: float, measured_slope: float, predicted: float, gains: MismatchGains) -> float:
    """One day's filter step: w + kappa (measured - predicted - w), all in kg/day."""
    return bias + gains.rate * (measured_slope - predicted - bias)


def output_bias(model: ControlModel, output: Output, x_hat: State, y: float, bias: float) -> float:
    """The mismatch on the controlled output's slope (kg/day)."""
    if output == "body_mass":
        return bias
    g = model.g(x_hat, y)
    return bias * float(g[0, 0] / (g[0, 0] + g[1, 0]))
