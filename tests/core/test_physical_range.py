"""Forecasts stop with an error instead of reporting impossible bodies."""

import pytest

from app.core.errors import OutOfPhysicalRange
from app.core.model import Plant, ScheduleEntry, forecast
from app.core.parameters import Baseline, ModelParameters


def _plant(F: float) -> Plant:
    return Plant(ModelParameters(), Baseline.from_weight(F + 70.0, F, 2500.0))


def test_starving_a_lean_body_stops_where_a_compartment_runs_out() -> None:
    # F = 5 kg at 0 kcal for 3000 days used to report a body mass of -26 kg
    with pytest.raises(OutOfPhysicalRange, match="would fall to") as info:
        forecast(_plant(5.0), 3000, [ScheduleEntry(0, 0.0, 0.0)])
    assert 0 < info.value.day < 3000


def test_a_huge_intake_stops_at_the_heaviest_body() -> None:
    # 15,000 kcal/day used to reach 1,797 kg
    with pytest.raises(OutOfPhysicalRange, match="body mass"):
        forecast(_plant(30.0), 3000, [ScheduleEntry(0, 15000.0, 0.0)])


def test_an_ordinary_forecast_is_untouched() -> None:
    f = forecast(_plant(30.0), 365, [ScheduleEntry(0, 2000.0, 0.0)])
    assert f.F[-1] > 0
