"""Change in a compartment between two composition figures, and whether it is detectable.

Two DXA scans of one person differ by their true change plus the scanner's repeat error. The
precision error ``sigma`` (kg) of a scanner and its operators is the root-mean-square standard
deviation (RMS-SD) of repeated scans of the same people; the difference of two scans then has
the standard deviation ``sqrt(2) sigma``, and

- its 90% interval is ``change +/- z90 sqrt(2) sigma``;
- the least significant change at 95% confidence (LSC) is ``2.77 sigma`` (``1.96 sqrt(2)``,
  as a clinic's densitometry practice states it): a change smaller than that in magnitude is
  not yet detectable, one at least that large is a loss or a gain.

Defaults (:class:`Precision`): whole-body fat 0.45 kg, lean 0.55 kg RMS-SD (short-term in vivo
precision of whole-body DXA, roughly 0.4-0.5 kg for fat mass and 0.5-0.9 kg for lean mass in
published repeat-scan studies; total-body fat 0.44 kg and lean 0.55 kg RMS-SD in one such
table, PMC6127003 table 4). They give an LSC of 1.25 kg for fat and 1.52 kg for lean. A site
should measure its own (30 people scanned twice, or 15 three times) and set it.

Two estimates (the filter's mean with a 90% interval each morning) are judged the same way
with the sd of their difference in place of ``sqrt(2) sigma``: the LSC of an estimated change
is ``z95 sd_diff``. :func:`estimated_change` takes the two mornings' errors as independent,
``sd_diff = sqrt(sd_1^2 + sd_2^2)``: the stored filter state holds each morning's covariance,
not the cross-covariance of two mornings, which needs the smoother's gains over every day
between. The two errors share the days before the first morning and are positively correlated,
so the independent sd is the larger one: the interval is conservative (wider), never too narrow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from app.core.errors import ParameterError

# two-sided normal quantiles: 90% (the intervals served everywhere) and 95% (the LSC)
Z90 = 1.6448536269514722
Z95 = 1.959963984540054
# the LSC factor of two measurements at 95% confidence, 1.96 x sqrt(2) rounded as used in
# densitometry practice
LSC_FACTOR = 2.77

Verdict = Literal["loss", "gain", "not_yet_detectable"]
VERDICTS: tuple[Verdict, ...] = ("loss", "gain", "not_yet_detectable")


@dataclass(frozen=True, slots=True)
class Precision:
    """A scanner's precision error (RMS-SD of repeat scans, kg) for whole-body fat and lean."""

    fat_kg: float = 0.45
    lean_kg: float = 0.55

    def __post_init__(self) -> None:
        for name in ("fat_kg", "lean_kg"):
            _check_positive(name, getattr(self, name))


@dataclass(frozen=True, slots=True)
class Change:
    """A change ``second - first`` (kg) with its 90% interval, the least significant change
    (kg, > 0) it is judged against and the verdict."""

    change_kg: float
    low_kg: float
    high_kg: float
    least_significant_kg: float
    verdict: Verdict


def verdict(change_kg: float, least_significant_kg: float) -> Verdict:
    """``not_yet_detectable`` when ``|change| < LSC``, else ``loss`` (negative) or ``gain``."""
    if abs(change_kg) < least_significant_kg:
        return "not_yet_detectable"
    return "loss" if change_kg < 0 else "gain"


def least_significant_change(precision_kg: float) -> float:
    """LSC (kg) of two measurements of precision error ``precision_kg``: 2.77 x precision."""
    _check_positive("precision_kg", precision_kg)
    return LSC_FACTOR * precision_kg


def measured_change(first_kg: float, second_kg: float, precision_kg: float) -> Change:
    """The change between two scans of one compartment (kg) by a scanner of precision error
    ``precision_kg`` (RMS-SD, kg): 90% interval ``+/- z90 sqrt(2) precision``, judged against
    ``2.77 precision``."""
    _check_finite("first_kg", first_kg)
    _check_finite("second_kg", second_kg)
    lsc = least_significant_change(precision_kg)
    return _change(second_kg - first_kg, math.sqrt(2.0) * precision_kg, lsc)


def estimated_change(
    first_kg: float, first_sd_kg: float, second_kg: float, second_sd_kg: float
) -> Change:
    """The change between two estimates of one compartment (kg), each with its sd (kg), their
    errors taken as independent (module docstring): sd of the change ``sqrt(sd1^2 + sd2^2)``,
    90% interval ``+/- z90 sd``, LSC ``z95 sd``."""
    _check_finite("first_kg", first_kg)
    _check_finite("second_kg", second_kg)
    _check_positive("first_sd_kg", first_sd_kg)
    _check_positive("second_sd_kg", second_sd_kg)
    sd = math.hypot(first_sd_kg, second_sd_kg)
    return _change(second_kg - first_kg, sd, Z95 * sd)


def sd_of_interval(low_kg: float, high_kg: float) -> float:
    """The sd behind a symmetric normal 90% interval [low, high]: ``(high - low) / (2 z90)``."""
    _check_finite("low_kg", low_kg)
    _check_finite("high_kg", high_kg)
    if not high_kg > low_kg:
        raise ParameterError("high_kg", f"must be above low_kg ({low_kg!r}), got {high_kg!r}")
    return (high_kg - low_kg) / (2.0 * Z90)


def _change(change_kg: float, sd_kg: float, lsc_kg: float) -> Change:
    half = Z90 * sd_kg
    return Change(change_kg, change_kg - half, change_kg + half, lsc_kg, verdict(change_kg, lsc_kg))


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ParameterError(name, f"must be finite, got {value!r}")


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(name, f"must be > 0, got {value!r}")
