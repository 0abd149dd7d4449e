"""Weekly check-ins in the core (issue 32 item 2, decision 0038): the check-in days, when the
week's advice stands, and what a check-in's solve does differently from a day's."""

from dataclasses import replace

import pytest

from app.core.advisor import (
    CHECK_IN_DAYS,
    AdviceInputs,
    PlanSpec,
    advise_from,
    output_of,
    week_holds,
    weekly_tracking,
)
from app.core.allocation import Allocator
from app.core.errors import ParameterError
from app.core.model import ControlModel
from app.core.observer import StateEstimate
from app.core.parameters import Baseline, ModelParameters
from app.core.trajectory import CubicReference


def _plan(start: float = 3.0, **kw: object) -> PlanSpec:
    ref = CubicReference(100.0, -0.05, 92.0, 0.0, 180.0, start)
    return PlanSpec("body_mass", "allocation_fl", ref, 1200.0, 2300.0, **kw)  # type: ignore[arg-type]


def test_check_ins_fall_every_seven_days_from_the_plan_start() -> None:
    plan = _plan(start=3.0)
    assert [plan.check_in_day(d) for d in (3, 4, 9, 10, 16, 17)] == [3, 3, 3, 10, 10, 17]
    assert plan.check_in_day(1) == 1  # before the plan: every day is its own
    assert CHECK_IN_DAYS == 7


@pytest.mark.parametrize(
    ("day", "told", "holds"),
    [
        (5, 3, True),  # told at this week's check-in
        (9, 4, True),  # told late in the week, after the check-in: it stands
        (10, 9, False),  # the next check-in
        (12, 8, False),  # told last week: this week's check-in is now
        (5, 5, False),  # the same day is re-advised, not held
        (5, None, False),
        (2, 1, False),  # before the plan starts
    ],
)
def test_the_week_holds_what_was_told_since_its_check_in(
    day: int, told: int | None, holds: bool
) -> None:
    assert week_holds(_plan(cadence="weekly"), day, told) is holds
    assert week_holds(_plan(), day, told) is False  # daily plans hold nothing


def test_one_weekly_solve_moves_as_far_as_seven_daily_ones() -> None:
    daily = 0.05
    share = daily / (1 + daily)
    week = weekly_tracking(daily)
    assert week / (1 + week) == pytest.approx(1 - (1 - share) ** 7)
    assert week > 6 * daily  # not simply seven times


def test_weekly_advice_needs_an_allocation_controller() -> None:
    ref = CubicReference(100.0, -0.05, 92.0, 0.0, 180.0)
    with pytest.raises(ParameterError, match="allocation"):
        PlanSpec("body_mass", "tdc", ref, 1200.0, 2300.0, cadence="weekly")
    with pytest.raises(ParameterError, match="maintenance_band"):
        PlanSpec("body_mass", "allocation_fl", ref, 1200.0, 2300.0, maintenance_band=0.0)


def _clinic() -> tuple[ControlModel, StateEstimate]:
    base = Baseline(30.0, 45.0, 25.0, EI=2300.0)
    model = ControlModel.fitted(ModelParameters(), base, 10.0, 35.0)
    return model, StateEstimate(40, 30.0, 45.0, 25.0, 101.5, 0.0, None, False, 0.0)


def test_a_weekly_check_in_reads_the_estimate_not_the_mornings_weigh_in() -> None:
    _, est = _clinic()
    assert output_of("body_mass", est) == 101.5
    assert output_of("body_mass", est, "weekly") == pytest.approx(100.0)
    assert output_of("fat_mass", est, "weekly") == 30.0


def test_a_weekly_check_in_does_not_make_up_past_errors() -> None:
    # sliding mode sums the past errors: a large sum (weeks below the plan) moves the daily
    # advice; a weekly check-in answers its own morning's error only
    model, est = _clinic()
    alloc = Allocator()
    for cadence, moved in (("daily", True), ("weekly", False)):
        plan = replace(_plan(start=0.0), controller="allocation_smc", cadence=cadence)
        told = (2000.0, 1.0)
        inputs = [AdviceInputs(est, 100.0, memory, 40, told, told) for memory in (0.0, -100.0)]
        advice = [advise_from(model, plan, i, alloc) for i in inputs]
        changed = abs(advice[0].energy_intake - advice[1].energy_intake) > 1.0
        assert changed is moved, cadence


def test_on_a_maintenance_reference_the_band_keeps_last_weeks_targets() -> None:
    model, est = _clinic()
    flat = CubicReference(100.3, 0.0, 100.3, 0.0, 180.0, 0.0)  # a maintenance plan
    plan = PlanSpec("body_mass", "allocation_fl", flat, 1200.0, 2300.0, cadence="weekly")
    told = (2100.0, 1.5)
    inside = advise_from(model, plan, AdviceInputs(est, 100.0, 0.0, 40, told, told), Allocator())
    assert (inside.energy_intake, inside.delta, inside.status) == (2100.0, 1.5, "ok")
    # 2 kg above the maintenance weight: outside the band, the check-in solves
    heavy = replace(est, F=32.0)
    outside = advise_from(model, plan, AdviceInputs(heavy, 102.0, 0.0, 40, told, told),
                          Allocator())  # fmt: skip
    assert (outside.energy_intake, outside.delta) != told
    # a narrower band set on the plan solves where the default held
    narrow = replace(plan, maintenance_band=0.1)
    solved = advise_from(model, narrow, AdviceInputs(est, 100.0, 0.0, 40, told, told),
                         Allocator())  # fmt: skip
    assert (solved.energy_intake, solved.delta) != told
