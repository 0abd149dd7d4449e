"""Control allocation: the cvxpy/Clarabel QP against its closed form and analytic special cases.

Tolerances used below, and where they come from:

- ``EXACT_RTOL`` (1e-12): closed form against an analytic formula; both are a few float64
  operations on numbers of order 1e3, so they agree to round-off.
- ``ACCEPT_EI`` / ``ACCEPT_DELTA`` (0.05 kcal/day, 5e-4 kcal/kg/day): the acceptance criterion of
  the QP path against the closed form, on any instance.
- ``QP_EI`` / ``QP_DELTA`` (1e-3 kcal/day, 1e-5 kcal/kg/day): the QP on the hand-made, well
  conditioned instances here. Clarabel at 1e-10 lands within about 1e-6 kcal of the exact
  answer on them; the worst case seen on 28 000 adversarial instances (a bound hundredths of a
  kcal from the solution) was 3e-3 kcal, which is why the random test uses the acceptance
  tolerances instead.
- ``SLOPE_ATOL`` (1e-9 kg/day): residual ``A u - b`` when the equality is met. Clarabel meets it
  to its feasibility tolerance, 1e-10 in the scaled coordinates, which for these rows is below
  1e-10 kg/day (about 1e-14 is observed); the closed form meets it to round-off.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import cvxpy as cp
import numpy as np
import pytest
from cvxpy.reductions.solvers.solving_chain import SolvingChain
from numpy.testing import assert_allclose

from app.core.allocation import (
    AllocationLimits,
    AllocationResult,
    Allocator,
    FloatArray,
    ei_lower_bound,
    solve_closed_form,
)
from app.core.errors import InfeasibleAllocation, ParameterError, ShapeError

EXACT_RTOL = 1e-12
ACCEPT_EI = 0.05
ACCEPT_DELTA = 5e-4
QP_EI = 1e-3
QP_DELTA = 1e-5
SLOPE_ATOL = 1e-9

W = np.array([0.2, 1000.0])
A_TYPICAL = np.array([8e-5, -1.3e-2])
U_BAR = np.array([3500.0, 0.0])
LIMITS = AllocationLimits(ei_min=3000.0, ei_max=3500.0, delta_min=0.0, delta_max=30.0)


@pytest.fixture(scope="module")
def allocator() -> Allocator:
    return Allocator()


def _least_norm(a: FloatArray, b: float, u_bar: FloatArray) -> FloatArray:
    """u_bar + W^-1 A^T (A W^-1 A^T)^-1 (b - A u_bar): the equality-only weighted minimiser."""
    w_inv_at = a / W
    u: FloatArray = u_bar + w_inv_at * (b - a @ u_bar) / (a @ w_inv_at)
    return u


def _assert_close(
    result: AllocationResult,
    expected: AllocationResult | FloatArray,
    ei_tol: float,
    delta_tol: float,
) -> None:
    target = expected.u if isinstance(expected, AllocationResult) else expected
    assert_allclose(result.energy_intake, target[0], rtol=0, atol=ei_tol)
    assert_allclose(result.delta, target[1], rtol=0, atol=delta_tol)


# -- construction -------------------------------------------------------------------------------


def test_both_problems_are_dpp(allocator: Allocator) -> None:
    hard, soft = allocator.problems
    assert hard.is_dpp()
    assert soft.is_dpp()
    assert allocator.is_dpp


def test_solves_reuse_the_compiled_problems(
    allocator: Allocator, monkeypatch: pytest.MonkeyPatch
) -> None:
    # cvxpy rebuilds its reduction chain (Problem._construct_chain) when the cache key changes and
    # re-applies it (SolvingChain.apply) whenever it has no cached parametrised program; the fast
    # path does neither. Count both, and check the cached program objects stay the same.
    calls = {"construct": 0, "apply": 0}

    def counting(name: str, original: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            calls[name] += 1
            return original(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(
        cp.Problem, "_construct_chain", counting("construct", cp.Problem._construct_chain)
    )
    monkeypatch.setattr(SolvingChain, "apply", counting("apply", SolvingChain.apply))
    hard, soft = allocator.problems
    programs = (hard._cache.param_prog, soft._cache.param_prog)
    assert all(p is not None for p in programs)

    feasible = allocator.solve(A_TYPICAL, -0.02, U_BAR, LIMITS)
    saturated = allocator.solve(A_TYPICAL, -0.5, U_BAR, LIMITS)  # hard then soft form
    again = allocator.solve([9e-5, -1.1e-2], 0.01, [3300.0, 2.0], LIMITS)

    assert (feasible.status, saturated.status, again.status) == ("ok", "saturated", "ok")
    assert calls == {"construct": 0, "apply": 0}
    assert hard._cache.param_prog is programs[0]
    assert soft._cache.param_prog is programs[1]

    # Positive control: the counters do see a compilation (a fresh allocator compiles twice).
    Allocator()
    assert calls["construct"] >= 2
    assert calls["apply"] >= 2


def test_allocator_rejects_bad_settings() -> None:
    with pytest.raises(ParameterError) as err:
        Allocator(weights=(0.2, 0.0))
    assert err.value.field == "weights"
    with pytest.raises(ParameterError) as err:
        Allocator(penalty=-1.0)
    assert err.value.field == "penalty"
    with pytest.raises(ParameterError) as err:
        Allocator(tolerance=float("nan"))
    assert err.value.field == "tolerance"


# -- analytic cases -----------------------------------------------------------------------------


def test_wide_bounds_give_the_weighted_least_norm_solution(allocator: Allocator) -> None:
    rng = np.random.default_rng(20240601)
    wide = AllocationLimits(ei_min=0.0, ei_max=7000.0, delta_min=-200.0, delta_max=200.0)
    for _ in range(20):
        a = np.array([rng.uniform(3e-5, 1.5e-4), -rng.uniform(5e-3, 2.5e-2)])
        b = float(rng.uniform(-0.05, 0.05))
        u_bar = np.array([rng.uniform(2500.0, 4000.0), rng.uniform(0.0, 10.0)])
        expected = _least_norm(a, b, u_bar)

        exact = solve_closed_form(a, b, u_bar, wide)
        assert_allclose(exact.u, expected, rtol=EXACT_RTOL)
        assert exact.status == "ok"
        assert exact.active_bounds == ()

        result = allocator.solve(a, b, u_bar, wide)
        _assert_close(result, expected, QP_EI, QP_DELTA)
        assert result.status == "ok"
        assert result.solver_status == "optimal"
        assert result.active_bounds == ()
        assert abs(result.residual) < SLOPE_ATOL


def test_energy_intake_at_its_floor_leaves_the_rest_to_activity(allocator: Allocator) -> None:
    # Unconstrained, this day would cut EI to about 2843 kcal: ei_min = 3000 binds and delta
    # must deliver the remaining slope, delta = (b - A_EI * ei_min) / A_delta.
    b = -0.05
    assert _least_norm(A_TYPICAL, b, U_BAR)[0] < LIMITS.ei_min
    expected = np.array([LIMITS.ei_min, (b - A_TYPICAL[0] * LIMITS.ei_min) / A_TYPICAL[1]])
    assert LIMITS.delta_min < expected[1] < LIMITS.delta_max

    exact = solve_closed_form(A_TYPICAL, b, U_BAR, LIMITS)
    assert_allclose(exact.u, expected, rtol=EXACT_RTOL)

    for result in (
        allocator.solve(A_TYPICAL, b, U_BAR, LIMITS),
        allocator.solve_hard(A_TYPICAL, b, U_BAR, LIMITS),
    ):
        _assert_close(result, expected, QP_EI, QP_DELTA)
        assert result.status == "ok"
        assert result.active_bounds == ("ei_min",)
        assert abs(result.residual) < SLOPE_ATOL


def test_day_zero_box_of_zero_width_puts_everything_on_activity(allocator: Allocator) -> None:
    ei_bar = 3500.0
    day0 = AllocationLimits(ei_lower_bound(0.0, ei_bar), ei_bar, 0.0, 20.0)
    assert day0.ei_min == day0.ei_max
    b = 0.1
    expected = np.array([ei_bar, (b - A_TYPICAL[0] * ei_bar) / A_TYPICAL[1]])

    result = allocator.solve(A_TYPICAL, b, U_BAR, day0)
    _assert_close(result, expected, QP_EI, QP_DELTA)
    assert result.status == "ok"
    assert set(result.active_bounds) == {"ei_min", "ei_max"}


def test_infeasible_day_is_saturated_not_failed(allocator: Allocator) -> None:
    # The steepest slope in the box is A u at (ei_min, delta_max) = 0.24 - 0.39 = -0.15 kg/day:
    # -0.5 cannot be delivered.
    b = -0.5
    with pytest.raises(InfeasibleAllocation):
        allocator.solve_hard(A_TYPICAL, b, U_BAR, LIMITS)

    exact = solve_closed_form(A_TYPICAL, b, U_BAR, LIMITS)
    result = allocator.solve(A_TYPICAL, b, U_BAR, LIMITS)
    assert exact.status == result.status == "saturated"
    _assert_close(result, exact, QP_EI, QP_DELTA)
    # Deeply saturated, the soft solution is the steepest vertex (the penalty limit).
    _assert_close(exact, np.array([LIMITS.ei_min, LIMITS.delta_max]), 1e-9, 1e-12)
    assert result.active_bounds == ("ei_min", "delta_max")
    expected_residual = A_TYPICAL @ [LIMITS.ei_min, LIMITS.delta_max] - b
    assert_allclose(result.residual, expected_residual, rtol=0, atol=SLOPE_ATOL)
    assert result.residual > 0.3
    assert result.solver_status == "optimal"


def test_barely_infeasible_soft_solution_matches_closed_form(allocator: Allocator) -> None:
    # Just past the steepest vertex, the penalty is no longer overwhelming: the finite-penalty
    # soft solution is what both paths must agree on.
    b = float(A_TYPICAL @ [LIMITS.ei_min, LIMITS.delta_max]) - 1e-7
    exact = solve_closed_form(A_TYPICAL, b, U_BAR, LIMITS)
    result = allocator.solve(A_TYPICAL, b, U_BAR, LIMITS)
    assert exact.status == result.status == "saturated"
    _assert_close(result, exact, QP_EI, QP_DELTA)
    assert_allclose(result.residual, exact.residual, rtol=0, atol=SLOPE_ATOL)


def test_input_without_slope_authority_stays_at_its_habit(allocator: Allocator) -> None:
    # EI does not move the slope: it stays at EI_bar (= ei_max, active with a zero multiplier,
    # which the interior-point method resolves only to about 1e-2 kcal, hence the acceptance
    # tolerances) and delta does all the work, or saturates at delta_max.
    row = np.array([0.0, -1.3e-2])
    feasible = allocator.solve(row, -0.1, U_BAR, LIMITS)
    _assert_close(feasible, np.array([3500.0, 0.1 / 1.3e-2]), ACCEPT_EI, ACCEPT_DELTA)
    assert feasible.status == "ok"
    assert feasible.active_bounds == ("ei_max",)

    saturated = allocator.solve(row, -0.5, U_BAR, LIMITS)
    _assert_close(saturated, solve_closed_form(row, -0.5, U_BAR, LIMITS), ACCEPT_EI, ACCEPT_DELTA)
    _assert_close(saturated, np.array([3500.0, LIMITS.delta_max]), ACCEPT_EI, 1e-6)
    assert saturated.status == "saturated"
    assert saturated.active_bounds == ("ei_max", "delta_max")


def test_saturated_day_keeps_the_finite_penalty_trade_off(allocator: Allocator) -> None:
    # EI has almost no authority here (whitened row about [4e-5, 1]) and the day is 1e-4 kg/day
    # beyond reach. Cutting EI to the floor would win back only 4e-6 kg/day, which the
    # penalty -> infinity limit would still do; the finite penalty keeps EI near EI_bar.
    row = np.array([8e-9, -1.3e-2])
    b = float(row @ [LIMITS.ei_min, LIMITS.delta_max]) - 1e-4
    exact = solve_closed_form(row, b, U_BAR, LIMITS)
    result = allocator.solve(row, b, U_BAR, LIMITS)
    assert exact.status == result.status == "saturated"
    _assert_close(result, exact, ACCEPT_EI, ACCEPT_DELTA)
    assert result.energy_intake > LIMITS.ei_min + 400.0
    assert result.delta == pytest.approx(LIMITS.delta_max, abs=1e-6)


def test_different_parameters_give_different_answers(allocator: Allocator) -> None:
    first_args = (A_TYPICAL, -0.02, U_BAR, LIMITS)
    second_args = (
        np.array([1.1e-4, -9e-3]),
        0.01,
        np.array([3200.0, 4.0]),
        AllocationLimits(2900.0, 3300.0, 1.0, 15.0),
    )
    first = allocator.solve(*first_args)
    second = allocator.solve(*second_args)
    first_again = allocator.solve(*first_args)

    _assert_close(first, solve_closed_form(*first_args), QP_EI, QP_DELTA)
    _assert_close(second, solve_closed_form(*second_args), QP_EI, QP_DELTA)
    assert abs(first.energy_intake - second.energy_intake) > 10.0
    assert abs(first.delta - second.delta) > 0.1
    assert first_again == first


def test_row_without_authority_is_saturated_unless_already_met(allocator: Allocator) -> None:
    met = allocator.solve([0.0, 0.0], 0.0, U_BAR, LIMITS)
    assert met.status == "ok"
    assert met.u.tolist() == [3500.0, 0.0]

    behind = allocator.solve([0.0, 0.0], -0.02, U_BAR, LIMITS)
    assert behind.status == "saturated"
    assert_allclose(behind.residual, 0.02, rtol=EXACT_RTOL)
    with pytest.raises(InfeasibleAllocation):
        allocator.solve_hard([0.0, 0.0], -0.02, U_BAR, LIMITS)


def test_row_may_be_given_as_a_1x2_matrix(allocator: Allocator) -> None:
    flat = allocator.solve(A_TYPICAL, -0.02, U_BAR, LIMITS)
    matrix = allocator.solve(A_TYPICAL.reshape(1, 2), -0.02, U_BAR, LIMITS)
    assert matrix == flat


# -- the acceptance criterion -------------------------------------------------------------------


def test_random_instances_agree_with_the_closed_form(allocator: Allocator) -> None:
    rng = np.random.default_rng(7)
    statuses = {"ok": 0, "saturated": 0}
    for _ in range(500):
        a = np.array([rng.uniform(3e-5, 1.5e-4), -rng.uniform(5e-3, 2.5e-2)])
        b = float(rng.uniform(-0.3, 0.3))
        ei_bar = rng.uniform(2200.0, 4000.0)
        delta_min = rng.uniform(0.0, 3.0)
        limits = AllocationLimits(
            ei_min=ei_bar - rng.uniform(0.0, 600.0),
            ei_max=ei_bar,
            delta_min=delta_min,
            delta_max=delta_min + rng.uniform(0.0, 30.0),
        )
        u_bar = np.array([ei_bar, rng.uniform(0.0, 5.0)])

        exact = solve_closed_form(a, b, u_bar, limits)
        result = allocator.solve(a, b, u_bar, limits)
        _assert_close(result, exact, ACCEPT_EI, ACCEPT_DELTA)
        assert limits.ei_min <= result.energy_intake <= limits.ei_max
        assert limits.delta_min <= result.delta <= limits.delta_max

        # Feasibility margin of the slope over the box, in kg/day; away from the edge the two
        # must also agree on the status.
        corners = [
            a @ [e, d]
            for e in (limits.ei_min, limits.ei_max)
            for d in (limits.delta_min, limits.delta_max)
        ]
        margin = min(b - min(corners), max(corners) - b)
        if abs(margin) > 1e-6:
            assert result.status == exact.status == ("ok" if margin > 0 else "saturated")
        if result.status == "ok":
            assert abs(result.residual) < SLOPE_ATOL
        statuses[result.status] += 1
    assert min(statuses.values()) > 100, statuses


def test_concurrent_solves_are_serialised(allocator: Allocator) -> None:
    rng = np.random.default_rng(11)
    cases = [
        (float(b), np.array([3500.0, float(d)]))
        for b, d in zip(rng.uniform(-0.2, 0.1, 40), rng.uniform(0.0, 5.0, 40), strict=True)
    ]
    expected = [solve_closed_form(A_TYPICAL, b, u_bar, LIMITS) for b, u_bar in cases]
    results: dict[int, AllocationResult] = {}

    def worker(offset: int) -> None:
        for i in range(offset, len(cases), 4):
            results[i] = allocator.solve(A_TYPICAL, cases[i][0], cases[i][1], LIMITS)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, exact in enumerate(expected):
        _assert_close(results[i], exact, QP_EI, QP_DELTA)


# -- EI floor and validation --------------------------------------------------------------------


def test_ei_lower_bound_relaxes_from_ei_bar() -> None:
    assert ei_lower_bound(0.0, 3500.0) == 3500.0  # rho2 = 1: no cut on day 0
    assert_allclose(
        ei_lower_bound(5.0, 3500.0), 3500.0 - 500.0 * (1.0 - np.exp(-1.0)), rtol=EXACT_RTOL
    )
    assert_allclose(ei_lower_bound(1000.0, 3500.0), 3000.0, rtol=EXACT_RTOL)
    assert_allclose(
        ei_lower_bound(0.0, 3000.0, rho1=400.0, rho2=0.5, tau=2.0), 2800.0, rtol=EXACT_RTOL
    )
    with pytest.raises(ParameterError) as err:
        ei_lower_bound(1.0, 3500.0, tau=0.0)
    assert err.value.field == "tau"
    with pytest.raises(ParameterError) as err:
        ei_lower_bound(-1.0, 3500.0)
    assert err.value.field == "t_days"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"ei_min": 3600.0}, "ei_min"),
        ({"delta_min": 31.0}, "delta_min"),
        ({"ei_max": float("nan")}, "ei_max"),
        ({"delta_max": float("inf")}, "delta_max"),
    ],
)
def test_invalid_limits_name_the_field(kwargs: dict[str, float], field: str) -> None:
    values = {"ei_min": 3000.0, "ei_max": 3500.0, "delta_min": 0.0, "delta_max": 30.0} | kwargs
    with pytest.raises(ParameterError, match=field) as err:
        AllocationLimits(**values)
    assert err.value.field == field


def test_equal_bounds_are_valid() -> None:
    limits = AllocationLimits(3500.0, 3500.0, 0.0, 0.0)
    assert limits.lower.tolist() == [3500.0, 0.0]
    assert limits.upper.tolist() == [3500.0, 0.0]


def test_bad_shapes_and_values_are_rejected(allocator: Allocator) -> None:
    with pytest.raises(ShapeError, match="A"):
        allocator.solve([1e-4, -1e-2, 0.0], 0.0, U_BAR, LIMITS)
    with pytest.raises(ShapeError, match="u_bar"):
        allocator.solve(A_TYPICAL, 0.0, [3500.0], LIMITS)
    with pytest.raises(ParameterError) as err:
        allocator.solve(A_TYPICAL, float("nan"), U_BAR, LIMITS)
    assert err.value.field == "b"
    with pytest.raises(ParameterError) as err:
        solve_closed_form([np.inf, 0.0], 0.0, U_BAR, LIMITS)
    assert err.value.field == "A"


def test_smoothing_agrees_with_its_closed_form_and_moves_a_share_of_the_way() -> None:
    from app.core.allocation import Smoothing, solve_closed_form

    allocator = Allocator()
    limits = AllocationLimits(ei_min=2000.0, ei_max=3500.0, delta_min=0.0, delta_max=20.0)
    A, u_bar, prev = (8e-5, -1.3e-2), (3500.0, 0.0), (3000.0, 2.0)
    smooth = Smoothing(prev, (200.0, 2e6), 0.05)
    for b in (-0.2, -0.05, 0.0, 0.05):
        got = allocator.solve(A, b, u_bar, limits, smooth)
        want = solve_closed_form(A, b, u_bar, limits, smoothing=smooth)
        assert got.energy_intake == pytest.approx(want.energy_intake, abs=0.05)
        assert got.delta == pytest.approx(want.delta, abs=5e-4)
        assert got.status == want.status
    # a demand far from yesterday's input moves the input a small share of the way
    hard = allocator.solve(A, -0.2, u_bar, limits)
    soft = allocator.solve(A, -0.2, u_bar, limits, smooth)
    assert abs(soft.energy_intake - prev[0]) < 0.2 * abs(hard.energy_intake - prev[0])
    assert soft.status == "ok"
    # yesterday's input on the line: the advice stays there
    b_on = float(np.dot(A, prev))
    stay = allocator.solve(A, b_on, u_bar, limits, smooth)
    assert stay.energy_intake == pytest.approx(prev[0], abs=2.0)


def test_a_box_that_is_almost_a_point_is_answered_by_the_closed_form(allocator: Allocator) -> None:
    # Found by tests/property/test_allocation.py: activity fixed (zero width) and an intake range
    # of 0.002 kcal; Clarabel ends with NumericalError on the hard form, which was a 500.
    a = np.array([8.935657985697486e-05, -7.8125e-03])
    b = 0.34822241717806096
    u_bar = np.array([3897.0, 0.0])
    limits = AllocationLimits(3896.998046875, 3897.0, 0.0, 0.0)
    result = allocator.solve(a, b, u_bar, limits)
    exact = solve_closed_form(a, b, u_bar, limits)
    assert result == exact
    assert result.status == "ok"
    assert abs(result.residual) < SLOPE_ATOL


def _objective(
    u: FloatArray, a: FloatArray, b: float, u_bar: FloatArray, smooth: Any, penalty: float
) -> float:
    """The day's objective in the input's units (module notes of app.core.allocation)."""
    w = W.copy()
    if smooth is not None:
        r = np.asarray(smooth.weights)
        u_bar, w = (W * u_bar + r * np.asarray(smooth.previous)) / (W + r), W + r
        penalty = smooth.tracking
    return float(0.5 * np.sum(w * (u - u_bar) ** 2)
                 + 0.5 * penalty * (a @ u - b) ** 2 / np.sum(a * a / w))  # fmt: skip


def test_a_slope_floor_holds_the_input_on_its_line_and_agrees_with_the_closed_form(
    allocator: Allocator,
) -> None:
    # random days with a weekly-loss-like floor (its own row, not the demand's); with and
    # without the change penalty
    from app.core.allocation import SlopeFloor, Smoothing

    rng = np.random.default_rng(11)
    seen = {"held": 0, "free": 0, "out_of_reach": 0}
    for k in range(400):
        a = np.array([rng.uniform(3e-5, 6e-4), -rng.uniform(5e-3, 2.5e-2)])
        c = np.array([rng.uniform(3e-5, 1.5e-4), -rng.uniform(5e-3, 2.5e-2)])
        ei_bar = rng.uniform(2200.0, 4000.0)
        limits = AllocationLimits(ei_min=ei_bar - rng.uniform(0.0, 900.0), ei_max=ei_bar,
                                  delta_min=0.0, delta_max=rng.uniform(0.0, 15.0))  # fmt: skip
        u_bar = np.array([ei_bar, 0.0])
        b = float(a @ u_bar + rng.uniform(-0.8, 0.2))
        # the floor somewhere across the box's range of c . u (sometimes beyond it)
        lo = c @ [limits.ei_min, limits.delta_max]
        hi = c @ [limits.ei_max, limits.delta_min]
        floor = SlopeFloor(
            (float(c[0]), float(c[1])), float(lo + rng.uniform(-0.1, 1.1) * (hi - lo))
        )
        smooth = None
        if k % 2:
            prev = (rng.uniform(limits.ei_min, limits.ei_max), rng.uniform(0.0, limits.delta_max))
            smooth = Smoothing(prev, (200.0, 2e6), 0.05)
        free = solve_closed_form(a, b, u_bar, limits, smoothing=smooth)
        exact = solve_closed_form(a, b, u_bar, limits, smoothing=smooth, floor=floor)
        got = allocator.solve(a, b, u_bar, limits, smooth, floor)
        _assert_close(got, exact, ACCEPT_EI, ACCEPT_DELTA)
        assert got.floor_active == exact.floor_active
        assert limits.ei_min <= got.energy_intake <= limits.ei_max
        assert limits.delta_min <= got.delta <= limits.delta_max
        margin = floor.value - c @ free.u  # kg/day the unfloored input falls short of the floor
        if abs(margin) < 1e-6:  # on the edge, within the solvers' accuracy: either is right
            continue
        if margin < 0:  # the floor is not in the way: nothing changes
            assert not exact.floor_active
            _assert_close(exact, free, 1e-9, 1e-12)
            seen["free"] += 1
            continue
        assert exact.floor_active
        if c @ [limits.ei_max, limits.delta_min] < floor.value:  # out of the box's reach
            assert exact.status == "saturated"
            seen["out_of_reach"] += 1
            continue
        seen["held"] += 1
        assert c @ exact.u == pytest.approx(floor.value, abs=1e-9)
        # the best point on the floor's line: moving along it, within the box, costs more
        along = np.array([-c[1], c[0]]) / np.hypot(c[0], c[1])
        best = _objective(exact.u, a, b, u_bar, smooth, allocator.penalty)
        for step in (1e-3, -1e-3):
            u = exact.u + step * along
            if np.all(u >= limits.lower) and np.all(u <= limits.upper):
                assert _objective(u, a, b, u_bar, smooth, allocator.penalty) >= best - 1e-9
    assert min(seen.values()) > 20, seen
