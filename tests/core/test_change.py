"""Change between two composition figures, against hand-computed values.

By hand, with the default precision (fat 0.45 kg, lean 0.55 kg RMS-SD) and z90 = 1.64485:
fat LSC = 2.77 x 0.45 = 1.2465 kg, half-width of the 90% interval = 1.64485 x sqrt(2) x 0.45
= 1.64485 x 0.63640 = 1.04678 kg; lean LSC = 2.77 x 0.55 = 1.5235 kg, half-width = 1.64485 x
0.77782 = 1.27940 kg. Tolerance 1e-4 kg: the hand figures' last digit.
"""

from __future__ import annotations

import pytest

from app.core import change
from app.core.errors import ParameterError

DEFAULT = change.Precision()
HAND = pytest.approx  # a hand-computed figure, to 1e-4 kg


def test_the_defaults_give_an_lsc_of_1_25_kg_for_fat_and_1_52_kg_for_lean() -> None:
    assert change.least_significant_change(DEFAULT.fat_kg) == HAND(1.2465, abs=1e-4)
    assert change.least_significant_change(DEFAULT.lean_kg) == HAND(1.5235, abs=1e-4)


def test_a_fat_loss_beyond_the_lsc_is_a_detectable_loss() -> None:
    c = change.measured_change(32.0, 30.5, DEFAULT.fat_kg)
    assert c.change_kg == HAND(-1.5, abs=1e-4)
    assert c.low_kg == HAND(-2.5468, abs=1e-4)
    assert c.high_kg == HAND(-0.4532, abs=1e-4)
    assert c.least_significant_kg == HAND(1.2465, abs=1e-4)
    assert c.verdict == "loss"


def test_a_lean_gain_beyond_the_lsc_is_a_detectable_gain() -> None:
    c = change.measured_change(50.0, 51.8, DEFAULT.lean_kg)
    assert c.change_kg == HAND(1.8, abs=1e-4)
    assert c.low_kg == HAND(0.5206, abs=1e-4)
    assert c.high_kg == HAND(3.0794, abs=1e-4)
    assert c.least_significant_kg == HAND(1.5235, abs=1e-4)
    assert c.verdict == "gain"


def test_a_change_within_the_lsc_is_not_yet_detectable() -> None:
    c = change.measured_change(30.0, 29.0, DEFAULT.fat_kg)
    assert c.change_kg == HAND(-1.0, abs=1e-4)
    assert (c.low_kg, c.high_kg) == (HAND(-2.0468, abs=1e-4), HAND(0.0468, abs=1e-4))
    assert c.verdict == "not_yet_detectable"
    # the same kilogram is a loss on a scanner three times as precise (LSC 0.4155 kg)
    assert change.measured_change(30.0, 29.0, 0.15).verdict == "loss"


def test_a_change_of_exactly_the_lsc_is_detectable_and_a_zero_change_is_not() -> None:
    assert change.verdict(-1.25, 1.25) == "loss"
    assert change.verdict(1.25, 1.25) == "gain"
    assert change.verdict(0.0, 1.25) == "not_yet_detectable"


def test_an_estimated_change_adds_the_two_variances() -> None:
    # sd 0.3 and 0.4 kg: sd of the change 0.5, half-width 1.64485 x 0.5 = 0.82243, LSC 1.96 x 0.5
    c = change.estimated_change(30.0, 0.3, 28.8, 0.4)
    assert c.change_kg == HAND(-1.2, abs=1e-4)
    assert (c.low_kg, c.high_kg) == (HAND(-2.0224, abs=1e-4), HAND(-0.3776, abs=1e-4))
    assert c.least_significant_kg == HAND(0.9800, abs=1e-4)
    assert c.verdict == "loss"
    assert change.estimated_change(30.0, 0.3, 29.2, 0.4).verdict == "not_yet_detectable"


def test_the_sd_behind_a_90_percent_interval() -> None:
    # [29, 31]: half-width 1 kg = 1.64485 sd
    assert change.sd_of_interval(29.0, 31.0) == HAND(0.6080, abs=1e-4)
    with pytest.raises(ParameterError, match="high_kg"):
        change.sd_of_interval(31.0, 31.0)


@pytest.mark.parametrize("bad", [0.0, -0.4, float("nan"), float("inf")])
def test_a_precision_must_be_positive_and_finite(bad: float) -> None:
    with pytest.raises(ParameterError, match="fat_kg"):
        change.Precision(fat_kg=bad)
    with pytest.raises(ParameterError, match="precision_kg"):
        change.measured_change(30.0, 29.0, bad)
