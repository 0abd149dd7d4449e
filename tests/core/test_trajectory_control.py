"""Reference trajectory and the model-free controllers."""

import itertools

import pytest

from app.core.control import DeltaBounds, SwitchingGains, TDCGains, switching, tdc
from app.core.errors import ParameterError, PlanError
from app.core.trajectory import CubicReference


def test_cubic_meets_its_end_conditions_and_holds() -> None:
    ref = CubicReference(100.0, -0.05, 70.0, 0.0, 500.0)
    assert ref.value(0) == pytest.approx(100.0)
    assert ref.value(500) == pytest.approx(70.0)
    assert ref.slope(0) == pytest.approx(-0.05)
    assert ref.slope(499.999) == pytest.approx(0.0, abs=1e-6)
    assert ref.value(800) == 70.0
    assert ref.slope(800) == 0.0
    values = [ref.value(t) for t in range(0, 501)]
    assert all(b <= a for a, b in itertools.pairwise(values))


def test_plan_start_day_shifts_the_reference() -> None:
    ref = CubicReference(100.0, -0.05, 70.0, 0.0, 500.0, start_day=10)
    assert ref.value(10) == pytest.approx(100.0)
    assert ref.value(510) == pytest.approx(70.0)


def test_non_monotone_plan_is_rejected() -> None:
    with pytest.raises(PlanError, match="not monotone"):
        CubicReference(100.0, -0.5, 70.0, 0.0, 500.0)  # too steep a start overshoots 70
    with pytest.raises(PlanError, match="not monotone"):
        CubicReference(100.0, +0.05, 70.0, 0.0, 500.0)


def test_rate_limit() -> None:
    CubicReference(100.0, -0.05, 70.0, 0.0, 500.0).check_rate(70.0)
    with pytest.raises(PlanError, match="safe limit"):
        CubicReference(100.0, -0.05, 70.0, 0.0, 180.0).check_rate(70.0)


def test_tdc_law_and_gain_signs() -> None:
    g = TDCGains()
    # heavier than planned -> more activity
    assert tdc(2.0, -0.05, -0.05, 0.5, g) == pytest.approx(2.0 + (-10 * 0.5) / -0.1)
    with pytest.raises(ParameterError, match="g_bar"):
        TDCGains(g_bar=0.1)
    with pytest.raises(ParameterError, match="Pi"):
        TDCGains(Pi=0.0)


def test_switching_starts_on_inc_and_integrates_only_on_pi() -> None:
    g = SwitchingGains()
    step = switching(0.0, 100.0, 100.0, 30.0, g)
    assert step.branch == "inc"
    assert step.delta == pytest.approx(4.0)
    assert step.integral == 0.0
    step = switching(0.0, 100.0, 80.0, 10.0, g)  # INC 14 > PI 2 -> PI, integrate
    assert step.branch == "pi"
    assert step.delta == pytest.approx(2.0)
    assert step.integral == pytest.approx(10.0)


def test_switching_freezes_integral_when_clipped() -> None:
    step = switching(-50.0, 100.0, 80.0, 10.0, SwitchingGains(), DeltaBounds(0.0, 20.0))
    assert step.branch == "pi"
    assert step.delta == 0.0
    assert step.clipped
    assert step.integral == -50.0


def test_delta_bounds_validation() -> None:
    with pytest.raises(ParameterError, match="delta_min"):
        DeltaBounds(5.0, 1.0)
