"""The allocator against an exact oracle written apart from it (issue 29, item 4), on generated
instances, feasible and infeasible, with and without the advice's floor and smoothing.

The oracle (``tests/allocation_oracle.py``) enumerates active sets in rational arithmetic and
imports nothing of the allocator but the types that describe an instance, so it can disagree
with both of production's paths: the cvxpy/Clarabel QP and the closed form it falls back to
(both are checked). Each test also says how many of the answers it checked Clarabel gave
(``AllocationResult.solver_status`` is the cvxpy status then, ``"closed_form"`` otherwise).

What "agrees" means, for the oracle's minimiser ``u*`` and least objective ``f*``:

- ``ACCEPT_EI`` / ``ACCEPT_DELTA`` (0.05 kcal/day, 5e-4 kcal/kg/day): the argmin (the objective
  is strictly convex: W is positive definite), the acceptance tolerances of
  tests/core/test_allocation.py;
- ``ACC_EI`` / ``ACC_DELTA`` (a 25th of those): the objective ``f`` the day's form minimises,
  within what an input error that size could change it by at ``u*`` (to second order, plus
  ``GAP_RTOL`` of ``f*``). Where a bound holds the optimum with a large multiplier (a soft
  day's is about ``penalty`` times its residual) that is far tighter than the argmin's
  tolerance: an input that leaves such a bound by more than ``ACC_EI`` is rejected. The worst
  input errors seen on 800 instances a test, drawn as here, were 4e-5 kcal/day and 3.4e-6
  kcal/kg/day (a smoothed day);
- ``SLOPE_ATOL`` (1e-9 kg/day): the slope met on a hard (``ok``) day; ``FLOOR_ATOL`` the floor
  met when the box reaches it; the box itself exactly (production clips onto it).

At the problem's two edges the answer is not continuous: a slope the box reaches only through
round-off (``b`` computed from a corner) is a hard day or a soft one, a minimiser within
round-off of the floor's line is held by it or not. There either side is right
(``FORM_EDGE``, ``FLOOR_EDGE``, below production's own slack of 1e-12 and 1e-9 in its scaled
units), and the oracle is asked for both.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import assume, given, note, settings
from hypothesis import strategies as st

from app.core.allocation import (
    AllocationLimits,
    AllocationResult,
    Allocator,
    FloatArray,
    SlopeFloor,
    Smoothing,
    solve_closed_form,
)
from tests.allocation_oracle import Exact, solve_exactly
from tests.property.conftest import scaled

ACCEPT_EI = 0.05  # kcal/day
ACCEPT_DELTA = 5e-4  # kcal/kg/day
ACC_EI = ACCEPT_EI / 25
ACC_DELTA = ACCEPT_DELTA / 25
GAP_RTOL = 1e-9
SLOPE_ATOL = 1e-9  # kg/day
FLOOR_ATOL = 1e-6  # the floor's units (kg/day here)
EDGE = 1e-6  # kg/day: closer than this to the feasibility edge, either status is right
FORM_EDGE = 1e-11  # kg/day: closer than this, a hard day or a soft one
FLOOR_EDGE = 1e-8  # the floor's units: closer than this, held by the floor or not

CLARABEL_SHARE = 0.9
"""Of the answers a test without a floor checks, at least this share came from Clarabel (599 of
600 on 200 instances a test; 4 of 1,500 in another run: days Clarabel failed on or solved
inaccurately, mostly boxes a few tenths of a kcal wide, which the closed form answers by design,
see ``Allocator.solve``)."""

FLOORED_CLARABEL_SHARE = 0.5
"""With a floor, production answers on the floor's line in closed form (module notes of
``app.core.allocation``: Floor); the floor test checks each day with and without its floor, so
at least half of its answers are Clarabel's while the QP path works (0.86 seen: 145 of 200
floored days were Clarabel's)."""

Case = tuple[FloatArray, float, FloatArray, AllocationLimits]


@pytest.fixture(scope="module")
def allocator() -> Allocator:
    return Allocator()


@dataclass
class Tally:
    """How many of the answers a test checked Clarabel gave."""

    clarabel: int = 0
    total: int = 0

    def add(self, result: AllocationResult) -> None:
        self.total += 1
        self.clarabel += result.solver_status != "closed_form"

    def assert_share(self, at_least: float) -> None:
        assert self.total > 0
        share = self.clarabel / self.total
        assert share >= at_least, f"{self.clarabel} of {self.total} answers from Clarabel"


def _run(test: Callable[[], None]) -> None:
    test()  # a @given function: runs every example, raising on the first that fails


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


def oracle_answers(
    allocator: Allocator,
    case: Case,
    smoothing: Smoothing | None = None,
    floor: SlopeFloor | None = None,
) -> list[Exact]:
    """The oracle's answer, and within round-off of an edge the other side's too."""
    a, b, u_bar, limits = case

    def exact(**force: object) -> Exact:
        return solve_exactly(a, b, u_bar, limits, weights=allocator.weights,
                             penalty=allocator.penalty, smoothing=smoothing, floor=floor,
                             **force)  # type: ignore[arg-type]  # fmt: skip

    first = exact()
    answers = [first]
    if smoothing is None and abs(first.margin) <= FORM_EDGE:
        answers.append(exact(form="soft" if first.form == "hard" else "hard"))
    if floor is not None and abs(first.floor_gap) <= FLOOR_EDGE:
        answers += [exact(form=e.form, floor_holds=not e.floor_holds) for e in list(answers)]
    return answers


def objective_tolerance(exact: Exact) -> Fraction:
    """What an input error of ``ACC_EI``, ``ACC_DELTA`` can change the objective by, at the
    oracle's minimiser, to second order; plus ``GAP_RTOL`` of the objective."""
    g, (H, _) = exact.objective.gradient(exact.exact_u), exact.objective.hessian_and_linear()
    acc = (Fraction(ACC_EI), Fraction(ACC_DELTA))
    first = sum((abs(g[i]) * acc[i] for i in range(2)), Fraction(0))
    second = sum((abs(H[i][j]) * acc[i] * acc[j] for i in range(2) for j in range(2)), Fraction(0))
    second /= 2
    return first + second + Fraction(GAP_RTOL) * abs(exact.value)


def disagreements(result: AllocationResult, exact: Exact, floor: SlopeFloor | None) -> list[str]:
    """Why ``result`` is not the oracle's answer ``exact`` (empty when it is)."""
    why = []
    (e, d), (e_star, d_star) = result.u, exact.u
    if abs(e - e_star) > ACCEPT_EI or abs(d - d_star) > ACCEPT_DELTA:
        why.append(f"argmin: {(e, d)} against {(e_star, d_star)}")
    f, f_star = exact.objective(result.u), exact.value
    if abs(f - f_star) > objective_tolerance(exact):
        why.append(f"objective: {float(f)!r} against {float(f_star)!r}")
    if exact.form == "hard" and not exact.floor_holds:
        o = exact.objective
        residual = float(o.A[0] * Fraction(e) + o.A[1] * Fraction(d) - o.b)
        if abs(residual) > SLOPE_ATOL:
            why.append(f"slope: residual {residual!r} kg/day")
    if floor is not None and exact.floor_reachable:
        below = floor.value - (floor.row[0] * e + floor.row[1] * d)
        if below > FLOOR_ATOL:
            why.append(f"floor: {below!r} below it")
    return why


def assert_agrees(
    result: AllocationResult,
    answers: list[Exact],
    limits: AllocationLimits,
    floor: SlopeFloor | None = None,
) -> None:
    """``result`` lies in the box and agrees with one of the oracle's answers."""
    assert limits.ei_min <= result.energy_intake <= limits.ei_max, result
    assert limits.delta_min <= result.delta <= limits.delta_max, result
    reasons = [disagreements(result, exact, floor) for exact in answers]
    assert any(not r for r in reasons), (result, answers[0].u, reasons)


def _check(allocator: Allocator, case: Case, tally: Tally) -> None:
    a, b, u_bar, limits = case
    answers = oracle_answers(allocator, case)
    result = allocator.solve(a, b, u_bar, limits)
    tally.add(result)
    assert_agrees(result, answers, limits)
    closed = solve_closed_form(a, b, u_bar, limits, allocator.weights, penalty=allocator.penalty)
    assert_agrees(closed, answers, limits)
    margin = answers[0].margin
    if abs(margin) > EDGE:
        expected = "ok" if margin > 0 else "saturated"
        assert result.status == closed.status == expected, (margin, result, closed)


def test_feasible_days_agree_with_the_oracle(allocator: Allocator) -> None:
    tally = Tally()

    @settings(max_examples=scaled(60))
    @given(instances(feasible=True))
    def check(case: Case) -> None:
        _check(allocator, case, tally)

    _run(check)
    tally.assert_share(CLARABEL_SHARE)


def test_infeasible_days_agree_with_the_oracle(allocator: Allocator) -> None:
    tally = Tally()

    @settings(max_examples=scaled(60))
    @given(instances(feasible=False))
    def check(case: Case) -> None:
        assume(oracle_answers(allocator, case)[0].margin < -EDGE)
        _check(allocator, case, tally)  # which checks the status: "saturated"

    _run(check)
    tally.assert_share(CLARABEL_SHARE)


def test_any_day_agrees_with_the_oracle(allocator: Allocator) -> None:
    tally = Tally()

    @settings(max_examples=scaled(60))
    @given(instances())
    def check(case: Case) -> None:
        _check(allocator, case, tally)

    _run(check)
    tally.assert_share(CLARABEL_SHARE)


def test_days_with_a_slope_floor_and_smoothing_agree_with_the_oracle(
    allocator: Allocator,
) -> None:
    # the advice's own form: the change penalty, and the weekly cap's half-plane with a row of
    # its own placed anywhere across (or beyond) the box's reach
    tally = Tally()

    @settings(max_examples=scaled(60))
    @given(instances(), st.data())
    def check(case: Case, data: st.DataObject) -> None:
        a, b, u_bar, limits = case
        c = np.array([data.draw(st.floats(3e-5, 1.5e-4)), -data.draw(st.floats(5e-3, 2.5e-2))])
        lo = float(c @ [limits.ei_min, limits.delta_max])
        hi = float(c @ [limits.ei_max, limits.delta_min])
        place = data.draw(st.floats(-0.2, 1.2))
        floor = SlopeFloor((float(c[0]), float(c[1])), lo + (hi - lo) * place)
        smoothing = None
        if data.draw(st.booleans()):
            prev = (data.draw(st.floats(limits.ei_min, limits.ei_max)),
                    data.draw(st.floats(limits.delta_min, limits.delta_max)))  # fmt: skip
            smoothing = Smoothing(prev, (200.0, 2e6), 0.05)
        note(repr((a.tolist(), b, u_bar.tolist(), limits, floor, smoothing)))
        for with_floor in (None, floor):
            answers = oracle_answers(allocator, case, smoothing, with_floor)
            result = allocator.solve(a, b, u_bar, limits, smoothing, with_floor)
            tally.add(result)
            assert_agrees(result, answers, limits, with_floor)
            closed = solve_closed_form(a, b, u_bar, limits, allocator.weights,
                                       penalty=allocator.penalty, smoothing=smoothing,
                                       floor=with_floor)  # fmt: skip
            assert_agrees(closed, answers, limits, with_floor)
        if hi >= floor.value + 1e-6:  # the floor within reach: no advice below it
            assert float(c @ result.u) >= floor.value - 1e-6, (result, floor)

    _run(check)
    tally.assert_share(FLOORED_CLARABEL_SHARE)


# -- the oracle can disagree -------------------------------------------------------------------

A_ROW = np.array([8e-5, -1.3e-2])
U_BAR = np.array([3500.0, 0.0])
BOX = AllocationLimits(ei_min=3000.0, ei_max=3500.0, delta_min=0.0, delta_max=30.0)


def _moved(result: AllocationResult, d_ei: float, d_delta: float) -> AllocationResult:
    return dataclasses.replace(
        result, energy_intake=result.energy_intake + d_ei, delta=result.delta + d_delta
    )


def test_the_oracle_finds_the_analytic_minimiser(allocator: Allocator) -> None:
    # the least-norm input would take EI below ei_min, so EI sits there and delta meets the
    # slope: (3000, (b - 8e-5 * 3000) / -1.3e-2) = (3000, 20)
    exact = oracle_answers(allocator, (A_ROW, -0.02, U_BAR, BOX))[0]
    assert exact.form == "hard"
    assert exact.active == ("slope", "ei_min")
    assert exact.u[0] == 3000.0
    assert exact.u[1] == pytest.approx((-0.02 - 8e-5 * 3000.0) / -1.3e-2, rel=1e-12)


def test_a_feasible_but_worse_answer_is_rejected(allocator: Allocator) -> None:
    case = (A_ROW, -0.02, U_BAR, BOX)
    answers = oracle_answers(allocator, case)
    result = allocator.solve(A_ROW, -0.02, U_BAR, BOX)
    assert_agrees(result, answers, BOX)
    assert result.solver_status != "closed_form"
    # 0.5 kcal/day up along the line A u = b: inside the box and on the slope, but not optimal
    along = _moved(result, 0.5, 0.5 * 8e-5 / 1.3e-2)
    assert BOX.ei_min <= along.energy_intake <= BOX.ei_max
    assert abs(float(A_ROW @ along.u) - -0.02) < SLOPE_ATOL
    reasons = disagreements(along, answers[0], None)
    assert [r.split(":")[0] for r in reasons] == ["argmin", "objective"], reasons
    with pytest.raises(AssertionError):
        assert_agrees(along, answers, BOX)


def test_an_answer_off_the_slope_is_rejected_though_close(allocator: Allocator) -> None:
    answers = oracle_answers(allocator, (A_ROW, -0.02, U_BAR, BOX))
    result = allocator.solve(A_ROW, -0.02, U_BAR, BOX)
    # delta 1e-5 kcal/kg/day off (within the argmin's tolerance): 1.3e-7 kg/day off the slope
    off = _moved(result, 0.0, 1e-5)
    reasons = disagreements(off, answers[0], None)
    assert [r.split(":")[0] for r in reasons] == ["slope"], reasons
    with pytest.raises(AssertionError):
        assert_agrees(off, answers, BOX)


def test_a_saturated_answer_moved_along_its_bound_is_rejected(allocator: Allocator) -> None:
    b = float(A_ROW @ [BOX.ei_min, BOX.delta_max]) - 0.01  # beyond the box's reach
    answers = oracle_answers(allocator, (A_ROW, b, U_BAR, BOX))
    result = allocator.solve(A_ROW, b, U_BAR, BOX)
    assert result.status == "saturated"
    assert answers[0].form == "soft"
    assert_agrees(result, answers, BOX)
    moved = _moved(result, 0.1, 0.0)  # off the corner (ei_min, delta_max), still in the box
    assert "ei_min" in answers[0].active
    assert BOX.ei_min <= moved.energy_intake <= BOX.ei_max
    with pytest.raises(AssertionError, match="objective"):
        assert_agrees(moved, answers, BOX)
