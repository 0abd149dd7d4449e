"""The allocator against its closed form (issue 21, item 6) on generated instances, feasible
and infeasible: the cvxpy/Clarabel QP and ``solve_closed_form`` agree within the acceptance
tolerances of tests/core/test_allocation.py, stay in the box, and agree on the status away
from the feasibility edge; a feasible day meets the slope."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, note, settings
from hypothesis import strategies as st

from app.core.allocation import AllocationLimits, Allocator, FloatArray, solve_closed_form
from tests.property.conftest import scaled

ACCEPT_EI = 0.05  # kcal/day
ACCEPT_DELTA = 5e-4  # kcal/kg/day
SLOPE_ATOL = 1e-9  # kg/day
EDGE = 1e-6  # kg/day: closer than this to the feasibility edge, either status is right


Case = tuple[FloatArray, float, FloatArray, AllocationLimits]


@pytest.fixture(scope="module")
def allocator() -> Allocator:
    return Allocator()


@st.composite
def instances(draw: st.DrawFn, feasible: bool | None = None) -> Case:
    """(A, b, u_bar, limits) around the service's operating range: a sensitivity row with
    intake raising and activity lowering the slope, a box below the habitual intake, and a
    demanded slope inside the box's reach (``feasible``), beyond it, or anywhere."""
    a = np.array([draw(st.floats(3e-5, 1.5e-4)), -draw(st.floats(5e-3, 2.5e-2))], dtype=np.float64)
    ei_bar = draw(st.floats(1500.0, 5000.0))
    ei_min = ei_bar - draw(st.floats(0.0, 1000.0))
    delta_min = draw(st.floats(0.0, 10.0))
    delta_max = delta_min + draw(st.floats(0.0, 40.0))
    limits = AllocationLimits(ei_min, ei_bar, delta_min, delta_max)
    u_bar = np.array([ei_bar, draw(st.floats(0.0, 10.0))])
    corners = [a @ [e, d] for e in (ei_min, ei_bar) for d in (delta_min, delta_max)]
    low, high = min(corners), max(corners)
    if feasible is True:
        b = low + (high - low) * draw(st.floats(0.0, 1.0))
    elif feasible is False:
        beyond = draw(st.floats(1e-7, 0.5))
        b = high + beyond if draw(st.booleans()) else low - beyond
    else:
        b = draw(st.floats(-0.4, 0.4))
    return a, float(b), u_bar, limits


def _margin(a: FloatArray, b: float, limits: AllocationLimits) -> float:
    corners = [
        a @ [e, d]
        for e in (limits.ei_min, limits.ei_max)
        for d in (limits.delta_min, limits.delta_max)
    ]
    return float(min(b - min(corners), max(corners) - b))


def _check(
    allocator: Allocator, a: FloatArray, b: float, u_bar: FloatArray, limits: AllocationLimits
) -> None:
    exact = solve_closed_form(a, b, u_bar, limits)
    result = allocator.solve(a, b, u_bar, limits)
    assert abs(result.energy_intake - exact.energy_intake) <= ACCEPT_EI, (result, exact)
    assert abs(result.delta - exact.delta) <= ACCEPT_DELTA, (result, exact)
    for r in (result, exact):
        assert limits.ei_min <= r.energy_intake <= limits.ei_max
        assert limits.delta_min <= r.delta <= limits.delta_max
    margin = _margin(a, b, limits)
    if abs(margin) > EDGE:
        expected = "ok" if margin > 0 else "saturated"
        assert result.status == exact.status == expected, (margin, result, exact)
    if result.status == "ok":
        assert abs(result.residual) < SLOPE_ATOL
    if exact.status == "ok":
        assert abs(float(a @ exact.u) - b) < SLOPE_ATOL


@settings(max_examples=scaled(60))
@given(instances(feasible=True))
def test_feasible_days_agree_with_the_closed_form(allocator: Allocator, case: Case) -> None:
    _check(allocator, *case)


@settings(max_examples=scaled(60))
@given(instances(feasible=False))
def test_infeasible_days_agree_with_the_closed_form(allocator: Allocator, case: Case) -> None:
    a, b, u_bar, limits = case
    assume(_margin(a, b, limits) < -EDGE)
    _check(allocator, a, b, u_bar, limits)
    assert allocator.solve(a, b, u_bar, limits).status == "saturated"


@settings(max_examples=scaled(60))
@given(instances())
def test_any_day_agrees_with_the_closed_form(allocator: Allocator, case: Case) -> None:
    _check(allocator, *case)


@settings(max_examples=scaled(60))
@given(instances(), st.data())
def test_days_with_a_slope_floor_and_smoothing_agree_with_the_closed_form(
    allocator: Allocator, case: Case, data: st.DataObject
) -> None:
    # the advice's own form: the change penalty, and the weekly cap's half-plane with a row of
    # its own placed anywhere across (or beyond) the box's reach
    from app.core.allocation import SlopeFloor, Smoothing

    a, b, u_bar, limits = case
    c = np.array([data.draw(st.floats(3e-5, 1.5e-4)), -data.draw(st.floats(5e-3, 2.5e-2))])
    lo = float(c @ [limits.ei_min, limits.delta_max])
    hi = float(c @ [limits.ei_max, limits.delta_min])
    floor = SlopeFloor((float(c[0]), float(c[1])), lo + (hi - lo) * data.draw(st.floats(-0.2, 1.2)))
    smoothing = None
    if data.draw(st.booleans()):
        prev = (data.draw(st.floats(limits.ei_min, limits.ei_max)),
                data.draw(st.floats(limits.delta_min, limits.delta_max)))  # fmt: skip
        smoothing = Smoothing(prev, (200.0, 2e6), 0.05)
    exact = solve_closed_form(a, b, u_bar, limits, smoothing=smoothing, floor=floor)
    result = allocator.solve(a, b, u_bar, limits, smoothing, floor)
    note(repr((a.tolist(), b, u_bar.tolist(), limits, floor, smoothing)))
    assert abs(result.energy_intake - exact.energy_intake) <= ACCEPT_EI, (result, exact)
    assert abs(result.delta - exact.delta) <= ACCEPT_DELTA, (result, exact)
    for r in (result, exact):
        assert limits.ei_min <= r.energy_intake <= limits.ei_max
        assert limits.delta_min <= r.delta <= limits.delta_max
    if hi >= floor.value + 1e-6:  # the floor within reach: no advice below it
        for r in (result, exact):
            assert float(c @ r.u) >= floor.value - 1e-6, (r, floor)
