"""An exact oracle for the allocation QP, written apart from ``app.core.allocation``.

The allocator's own closed form is production's fallback and shares its preparation, so it cannot
disagree with the code it would check (DESIGN, section 5). This oracle shares nothing with it but
the public types that describe an instance (limits, smoothing, floor): it states the problem in
the input's own units and solves it by enumerating active sets in exact rational arithmetic.

The problem, as the allocator's documentation specifies it (module notes and ``Allocator.solve``):

- the objective ``f(u) = 1/2 (u - c)^T W (u - c) + k/2 (A u - b)^2`` with
  ``k = weight / (A W^-1 A^T)``; over the box ``limits``;
- without smoothing, when some input in the box delivers the slope, the *hard* form: ``k = 0``
  and the equality ``A u = b``, ``c = u_bar``; otherwise the *soft* form, ``weight = penalty``;
- with smoothing, the soft form with ``W + R``, ``c = (W u_bar + R u_prev) / (W + R)`` and
  ``weight = tracking``;
- with a floor ``r . u >= v``: if the form's minimiser meets it, that; else the soft objective
  (the form's ``W`` and ``c``, weight ``penalty`` or ``tracking``) minimised over the box cut by
  the half-plane, with ``v`` lowered to the highest level the box reaches when it reaches less.

Every candidate is the minimiser of ``f`` on the affine set where a subset of the constraints
(at most two, the equality included) holds with equality: a small linear KKT system, solved
exactly. The minimiser over the feasible set is one of them (that of its active set), so it is
the feasible candidate of least objective; the oracle also certifies it (its multipliers are
non-negative) and that no other candidate is a KKT point elsewhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from itertools import combinations
from typing import Literal

import numpy as np
import numpy.typing as npt

from app.core.allocation import AllocationLimits, SlopeFloor, Smoothing

Q = Fraction
Vec = tuple[Fraction, Fraction]
Form = Literal["hard", "soft"]
Point = Sequence[float | Fraction] | npt.NDArray[np.float64]


@dataclass(frozen=True)
class Objective:
    """``f(u) = 1/2 sum_i w_i (u_i - c_i)^2 + k/2 (A . u - b)^2``, exactly."""

    w: Vec
    centre: Vec
    k: Fraction
    A: Vec
    b: Fraction

    def __call__(self, u: Point) -> Fraction:
        u0, u1 = Q(u[0]), Q(u[1])
        d0, d1 = u0 - self.centre[0], u1 - self.centre[1]
        residual = self.A[0] * u0 + self.A[1] * u1 - self.b
        return (self.w[0] * d0 * d0 + self.w[1] * d1 * d1 + self.k * residual * residual) / 2

    def gradient(self, u: Point) -> Vec:
        u0, u1 = Q(u[0]), Q(u[1])
        residual = self.A[0] * u0 + self.A[1] * u1 - self.b
        return (
            self.w[0] * (u0 - self.centre[0]) + self.k * residual * self.A[0],
            self.w[1] * (u1 - self.centre[1]) + self.k * residual * self.A[1],
        )

    def hessian_and_linear(self) -> tuple[list[list[Fraction]], list[Fraction]]:
        """``(H, g)`` with ``f(u) = 1/2 u^T H u + g^T u + const``."""
        (a0, a1), k = self.A, self.k
        H = [[self.w[0] + k * a0 * a0, k * a0 * a1], [k * a0 * a1, self.w[1] + k * a1 * a1]]
        g = [-self.w[i] * self.centre[i] - k * self.b * self.A[i] for i in range(2)]
        return H, g


@dataclass(frozen=True)
class Constraint:
    """``row . u <= rhs`` (an inequality) or ``row . u == rhs``."""

    name: str
    row: Vec
    rhs: Fraction

    def slack(self, u: Point) -> Fraction:
        return self.rhs - (self.row[0] * Q(u[0]) + self.row[1] * Q(u[1]))


@dataclass(frozen=True)
class Exact:
    """The oracle's answer for one instance."""

    exact_u: Vec  # the minimiser
    objective: Objective  # what it minimises (of the floored problem when the floor holds it)
    form: Form  # of the day before any floor
    reachable: bool  # some input in the box delivers the slope
    margin: float  # kg/day: how far inside the slopes the box reaches b lies (< 0: outside)
    floor_holds: bool  # the floor moved the answer
    floor_gap: float  # r . u - v at the form's minimiser (< 0: below the floor)
    floor_reachable: bool  # some input in the box meets the floor
    active: tuple[str, ...]  # the constraints of the certified active set

    @property
    def u(self) -> tuple[float, float]:
        """The minimiser, rounded to floats."""
        return float(self.exact_u[0]), float(self.exact_u[1])

    @property
    def value(self) -> Fraction:
        """The least objective."""
        return self.objective(self.exact_u)


def _solve(matrix: list[list[Fraction]], rhs: list[Fraction]) -> list[Fraction] | None:
    """Gaussian elimination in rationals; None if the matrix is singular."""
    n = len(rhs)
    m = [[*row, r] for row, r in zip(matrix, rhs, strict=True)]
    for col in range(n):
        pivot = next((r for r in range(col, n) if m[r][col] != 0), None)
        if pivot is None:
            return None
        m[col], m[pivot] = m[pivot], m[col]
        for r in range(n):
            if r != col and m[r][col] != 0:
                factor = m[r][col] / m[col][col]
                m[r] = [x - factor * y for x, y in zip(m[r], m[col], strict=True)]
    return [m[i][n] / m[i][i] for i in range(n)]


def _minimise(
    objective: Objective, inequalities: Sequence[Constraint], equality: Constraint | None
) -> tuple[Vec, tuple[str, ...]]:
    """The minimiser of a strictly convex quadratic over a polygon, by active-set enumeration."""
    H, g = objective.hessian_and_linear()
    fixed = [] if equality is None else [equality]
    candidates: list[tuple[Fraction, Vec, tuple[str, ...], bool]] = []
    for size in range(0, 3 - len(fixed)):
        for subset in combinations(inequalities, size):
            active = [*fixed, *subset]
            n = 2 + len(active)
            kkt = [[Q(0)] * n for _ in range(n)]
            for i in range(2):
                for j in range(2):
                    kkt[i][j] = H[i][j]
            for c_i, con in enumerate(active):
                for j in range(2):
                    kkt[2 + c_i][j] = con.row[j]
                    kkt[j][2 + c_i] = con.row[j]
            sol = _solve(kkt, [-g[0], -g[1], *(con.rhs for con in active)])
            if sol is None:
                continue
            u: Vec = (sol[0], sol[1])
            if any(con.slack(u) < 0 for con in inequalities):
                continue
            multipliers = sol[2 + len(fixed) :]  # of the inequalities, row . u <= rhs
            kkt_point = all(m >= 0 for m in multipliers)
            candidates.append((objective(u), u, tuple(con.name for con in active), kkt_point))
    if not candidates:
        raise ValueError("the oracle found no feasible point")
    best_value = min(c[0] for c in candidates)
    certified = [c for c in candidates if c[3]]
    # the certificate: a KKT point exists, every KKT point is the same point, and it is the
    # feasible candidate of least objective (strict convexity makes all three hold together)
    if not certified or len({c[1] for c in certified}) != 1 or certified[0][0] != best_value:
        raise AssertionError(f"the oracle's enumeration is inconsistent: {candidates!r}")
    return certified[0][1], certified[0][2]


def _box(limits: AllocationLimits) -> list[Constraint]:
    one, zero = Q(1), Q(0)
    return [
        Constraint("ei_min", (-one, zero), -Q(limits.ei_min)),
        Constraint("ei_max", (one, zero), Q(limits.ei_max)),
        Constraint("delta_min", (zero, -one), -Q(limits.delta_min)),
        Constraint("delta_max", (zero, one), Q(limits.delta_max)),
    ]


def _corners(limits: AllocationLimits) -> list[Vec]:
    return [
        (Q(e), Q(d))
        for e in (limits.ei_min, limits.ei_max)
        for d in (limits.delta_min, limits.delta_max)
    ]


def solve_exactly(
    A: Point,
    b: float,
    u_bar: Point,
    limits: AllocationLimits,
    *,
    weights: tuple[float, float],
    penalty: float,
    smoothing: Smoothing | None = None,
    floor: SlopeFloor | None = None,
    form: Form | None = None,
    floor_holds: bool | None = None,
) -> Exact:
    """The exact minimiser of the allocation QP for one instance (module notes).

    ``form`` and ``floor_holds`` force the decisions the problem takes at its two edges (whether
    the box reaches the slope, whether the form's minimiser meets the floor): within round-off
    of an edge either side is a right answer, and a test may ask for the other one."""
    a: Vec = (Q(A[0]), Q(A[1]))
    if a[0] == 0 and a[1] == 0:
        raise ValueError("the oracle needs a row with some authority over the slope")
    b_q = Q(b)
    w: Vec = (Q(weights[0]), Q(weights[1]))
    centre: Vec = (Q(u_bar[0]), Q(u_bar[1]))
    if smoothing is not None:
        r = (Q(smoothing.weights[0]), Q(smoothing.weights[1]))
        prev = (Q(smoothing.previous[0]), Q(smoothing.previous[1]))
        centre = (
            (w[0] * centre[0] + r[0] * prev[0]) / (w[0] + r[0]),
            (w[1] * centre[1] + r[1] * prev[1]) / (w[1] + r[1]),
        )
        w = (w[0] + r[0], w[1] + r[1])
    soft_weight = Q(penalty) if smoothing is None else Q(smoothing.tracking)
    k_soft = soft_weight / (a[0] * a[0] / w[0] + a[1] * a[1] / w[1])

    levels = [a[0] * e + a[1] * d for e, d in _corners(limits)]
    reachable = min(levels) <= b_q <= max(levels)
    margin = min(b_q - min(levels), max(levels) - b_q)
    if form is None:
        form = "hard" if smoothing is None and reachable else "soft"
    box = _box(limits)
    if form == "hard":  # b moved onto the reachable slopes when forced from just outside
        b_eq = min(max(b_q, min(levels)), max(levels))
        objective = Objective(w, centre, Q(0), a, b_eq)
        u, active = _minimise(objective, box, Constraint("slope", a, b_eq))
    else:
        objective = Objective(w, centre, k_soft, a, b_q)
        u, active = _minimise(objective, box, None)

    floor_reachable, floor_gap = False, 0.0
    if floor is not None:
        c: Vec = (Q(floor.row[0]), Q(floor.row[1]))
        top = max(c[0] * e + c[1] * d for e, d in _corners(limits))
        value = Q(floor.value)
        floor_reachable = value <= top
        floor_gap = float(c[0] * u[0] + c[1] * u[1] - value)
        if floor_holds is None:
            floor_holds = floor_gap < 0
        if floor_holds:
            cut = Constraint("floor", (-c[0], -c[1]), -min(value, top))
            objective = Objective(w, centre, k_soft, a, b_q)
            u, active = _minimise(objective, [*box, cut], None)
    return Exact(
        exact_u=u,
        objective=objective,
        form=form,
        reachable=reachable,
        margin=float(margin),
        floor_holds=bool(floor_holds),
        floor_gap=floor_gap,
        floor_reachable=floor_reachable,
        active=active,
    )
