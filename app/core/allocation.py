"""Control allocation: split a demanded weight slope between energy intake and activity.

The feedback laws (FL, SMC) give one scalar equation per day, ``A u = b``: the slope ``b`` (kg/day)
the plan needs, and the sensitivity row ``A = C g`` of that slope to the two inputs. The allocation
picks the input closest to the subject's habits that delivers it within the day's bounds:

    min 1/2 (u - u_bar)^T W (u - u_bar)   s.t.  A u = b,  u_min <= u <= u_max

=========  ==========================================  =========================
symbol     meaning                                     unit
=========  ==========================================  =========================
u          [EI, delta]                                 [kcal/day, kcal/kg/day]
u_bar      habitual input [EI_bar, delta_bar]          [kcal/day, kcal/kg/day]
W          diag(w1, w2), default diag(0.2, 1000)       1/(unit of u)^2
A          slope sensitivity row C g                   [kg/kcal, kg^2/kcal]
b          demanded slope                              kg/day
=========  ==========================================  =========================

Numerics. Both solvers work in whitened, centred, scaled coordinates
``z = W^(1/2) (u - u_bar) / s``, where ``s`` (>= 1) is the largest whitened distance from ``u_bar``
to a bound: the box lies inside ``[-1, 1]^2``, the objective is ``1/2 ||z||^2`` whatever the
instance, and an error ``e`` in ``z_i`` is an error ``s e / sqrt(w_i)`` in ``u_i`` (with the default
weights the kcal error is 71 times the delta error, close to the 100:1 ratio of the accuracy
targets 0.05 kcal/day and 5e-4 kcal/kg/day). The equality row is divided by ``||A W^(-1/2)||``:
``a . z = r`` with ``||a|| = 1``, so ``|a . z - r|`` is the scaled distance from ``z`` to the line.
``u_bar`` enters the parametrised problem only through ``r`` and the bounds, which keeps the
objective free of parameters.

Saturation. When the bounds cannot deliver the slope (the segment of the line ``A u = b`` inside
the box is empty), the soft form is solved instead:

    min 1/2 (u - u_bar)^T W (u - u_bar) + penalty/2 (A u - b)^2 / (A W^-1 A^T)   over the box,

i.e. ``1/2 ||z||^2 + penalty/2 (a . z - r)^2``: the penalty is dimensionless (it weighs the
residual in the same whitened metric as the distance to ``u_bar``), so it does not depend on the
units of ``A`` or on the internal scale ``s``. Whenever the hard form is feasible, the soft and
hard solutions differ by ``O(1/penalty)``. As ``penalty -> inf`` the soft solution tends to the
box point that minimises ``|A u - b|`` and then the weighted distance; with the finite default it
differs from that limit only when the shortfall is small and one input has little authority over
the slope (the soft form then keeps that input near its habit rather than spend it on a
negligible gain).

Floor. A safety limit may add the half-plane ``c . u >= v`` (:class:`SlopeFloor`; e.g. the body
mass lost over the next week no faster than a cap), with its own row ``c``. Of a convex problem
whose solution without a half-plane lies outside it, the solution with it lies on its edge; so
the day is solved as before and, only if that input falls below the floor, again on the line
``c . u = v`` (the line's point within the box closest to it, when the floor is out of the box's
reach), the form's objective unchanged. On that line one dimension is left, a scalar quadratic
minimised exactly (``_on_floor_closed_form``): an interior-point solve of it resolves the
position along the line only to about the square root of its tolerance when the penalty's
part that the line fixes is large (0.5 kcal/day off on a day whose floor row is the demand's).
"""

from __future__ import annotations

import math
import numbers
import threading
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, Final, Literal

import cvxpy as cp
import numpy as np
import numpy.typing as npt

from app.core.errors import InfeasibleAllocation, ParameterError, ShapeError, SolverFailure

FloatArray = npt.NDArray[np.float64]

BOUND_NAMES: Final[tuple[str, str, str, str]] = ("ei_min", "ei_max", "delta_min", "delta_max")
"""Names of the four bounds, in the order ``(lower EI, upper EI, lower delta, upper delta)``."""

DEFAULT_WEIGHTS: Final[tuple[float, float]] = (0.2, 1000.0)
"""Diagonal of W: 0.2 per (kcal/day)^2 and 1000 per (kcal/kg/day)^2 (the paper's values)."""

DEFAULT_PENALTY: Final[float] = 1e6
"""Dimensionless weight of the squared, normalised slope residual in the soft form."""

ACTIVE_TOLERANCE: Final[tuple[float, float]] = (0.05, 5e-4)
"""A bound is reported active within (0.05 kcal/day, 5e-4 kcal/kg/day) of the solution.

The accuracy the QP path is held to against the exact solution: a bound that close may be active
in the exact solution (typical errors are 1e-7 kcal/day, but a bound that is active with a zero
multiplier, e.g. EI left at EI_bar = ei_max, is only resolved to about 1e-2 kcal/day)."""

SLOPE_TOLERANCE: Final[float] = 1e-9
"""kg/day. A row whose slope authority over the box is below this is treated as zero, and a
residual below it as met."""

_SCALE_FLOOR: Final[float] = 1.0
"""Smallest internal scale s (whitened units): a box within 1 unit of u_bar is not blown up."""

_SEGMENT_SLACK: Final[float] = 1e-12
"""Scaled units (the box is inside [-1, 1]^2). The closed form widens the box by this much before
intersecting it with the line, so that round-off in the inputs (b computed as A u for a u on a
bound, a box of zero width) does not turn a feasible day into a saturated one."""

_NOMINAL_A: Final[tuple[float, float]] = (8e-5, -1.3e-2)
_NOMINAL_B: Final[float] = -0.02
_NOMINAL_U_BAR: Final[tuple[float, float]] = (3500.0, 0.0)

Status = Literal["ok", "saturated"]


@dataclass(frozen=True, slots=True)
class AllocationLimits:
    """Box bounds on the allocated input for one day.

    Parameters
    ----------
    ei_min, ei_max : float
        Energy-intake bounds, kcal/day (``ei_min`` usually from :func:`ei_lower_bound`,
        ``ei_max`` the habitual intake EI_bar).
    delta_min, delta_max : float
        Physical-activity-coefficient bounds, kcal/kg/day (default subject bounds are 0 to 20).

    Raises
    ------
    ParameterError
        If a bound is not a finite real number, or a lower bound exceeds its upper bound. The
        error's ``field`` names the offending bound.
    """

    ei_min: float
    ei_max: float
    delta_min: float
    delta_max: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ParameterError(f.name, f"must be a real number, got {value!r}")
            if not math.isfinite(value):
                raise ParameterError(f.name, f"must be finite, got {value!r}")
        if self.ei_min > self.ei_max:
            raise ParameterError(
                "ei_min", f"must be <= ei_max ({self.ei_max!r}), got {self.ei_min!r}"
            )
        if self.delta_min > self.delta_max:
            raise ParameterError(
                "delta_min", f"must be <= delta_max ({self.delta_max!r}), got {self.delta_min!r}"
            )

    @property
    def lower(self) -> FloatArray:
        """Lower bounds ``[ei_min, delta_min]`` as a new array."""
        return np.array([self.ei_min, self.delta_min], dtype=np.float64)

    @property
    def upper(self) -> FloatArray:
        """Upper bounds ``[ei_max, delta_max]`` as a new array."""
        return np.array([self.ei_max, self.delta_max], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class AllocationResult:
    """The allocated input for one day.

    Attributes
    ----------
    energy_intake : float
        Allocated EI, kcal/day, within ``[ei_min, ei_max]``.
    delta : float
        Allocated physical-activity coefficient, kcal/kg/day, within ``[delta_min, delta_max]``.
    status : {"ok", "saturated"}
        ``"saturated"`` when the bounds cannot deliver the demanded slope; the input is then the
        soft-form solution and ``residual`` says how far behind the plan it leaves the subject.
    residual : float
        ``A u - b``, kg/day, with the caller's (unnormalised) ``A`` and ``b``; about 0 when ok.
    active_bounds : tuple of str
        The bounds (names from :data:`BOUND_NAMES`) within :data:`ACTIVE_TOLERANCE` of the input.
    solver_status : str
        The cvxpy status of the problem that produced the input, or ``"closed_form"``.
    inaccurate : bool
        True when the solver reported ``optimal_inaccurate``.
    floor_active : bool
        True when a :class:`SlopeFloor` holds the input (on its line, or as close to it as the
        box allows).
    """

    energy_intake: float
    delta: float
    status: Status
    residual: float
    active_bounds: tuple[str, ...]
    solver_status: str
    inaccurate: bool = False
    floor_active: bool = False

    @property
    def u(self) -> FloatArray:
        """The input ``[energy_intake, delta]`` as a new array."""
        return np.array([self.energy_intake, self.delta], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Smoothing:
    """A penalty on the day-to-day change of the input, with the demanded slope made soft.

    The objective becomes ``1/2 (u - u_bar)^T W (u - u_bar) + 1/2 (u - u_prev)^T R (u - u_prev)
    + tracking/2 (A u - b)^2 / (A W'^-1 A^T)`` with ``W' = W + R``: the same QP with weights
    ``W'`` centred on ``(W u_bar + R u_prev) / W'``, whose slope is soft with the dimensionless
    weight ``tracking``. Each day the input moves from that centre a share
    ``tracking / (1 + tracking)`` of the way (in the ``W'`` metric) to the line ``A u = b``: a
    demand that swings from day to day (a noisy weigh-in times the feedback gain) moves the
    advice by that share only, and a steady one is reached over ``(1 + tracking) / tracking``
    days. ``R`` much larger than ``W`` keeps the pull back to the habit small.

    Parameters
    ----------
    previous : tuple of float
        ``u_prev``, yesterday's input [EI, delta].
    weights : tuple of float
        Diagonal of R, per (kcal/day)^2 and per (kcal/kg/day)^2, both > 0.
    tracking : float
        Dimensionless weight of the slope residual, > 0.
    """

    previous: tuple[float, float]
    weights: tuple[float, float] = (200.0, 2e6)
    tracking: float = 0.05

    def __post_init__(self) -> None:
        _check_weights(self.weights)
        _as_pair("previous", self.previous, allow_row=False)
        if not (math.isfinite(self.tracking) and self.tracking > 0.0):
            raise ParameterError("tracking", f"must be finite and > 0, got {self.tracking!r}")

    def apply(self, weights: FloatArray, u_bar: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The weights ``W + R`` and the centre ``(W u_bar + R u_prev) / (W + R)``."""
        r = np.asarray(self.weights, dtype=np.float64)
        total = weights + r
        centre = (weights * _as_pair("u_bar", u_bar, allow_row=False) + r * np.asarray(
            self.previous, dtype=np.float64)) / total  # fmt: skip
        return total, centre


@dataclass(frozen=True, slots=True)
class SlopeFloor:
    """A safety limit on the input: ``row . u >= value``, whatever the demand.

    Parameters
    ----------
    row : tuple of float
        Sensitivity of the limited quantity to [EI, delta] (e.g. kg/day per kcal/day and per
        kcal/kg/day).
    value : float
        Its smallest allowed value once ``row . u`` is added (same unit as the row times u).
    """

    row: tuple[float, float]
    value: float

    def __post_init__(self) -> None:
        _as_pair("floor.row", self.row, allow_row=False)
        if not math.isfinite(self.value):
            raise ParameterError("floor.value", f"must be finite, got {self.value!r}")


def ei_lower_bound(
    t_days: float, ei_bar: float, rho1: float = 500.0, rho2: float = 1.0, tau: float = 5.0
) -> float:
    """Lower energy-intake bound on day ``t``: ``EI_bar - rho1 (1 - rho2 exp(-t / tau))``.

    With the defaults the bound starts at EI_bar on day 0 (no restriction overnight) and relaxes
    to ``EI_bar - 500`` kcal/day with a 5-day time constant.

    Parameters
    ----------
    t_days : float
        Days since the start of the plan, >= 0.
    ei_bar : float
        Habitual energy intake, kcal/day.
    rho1 : float
        Largest cut below EI_bar, kcal/day.
    rho2 : float
        Share of the cut withheld on day 0 (1 = none of it allowed on day 0).
    tau : float
        Time constant of the relaxation, days, > 0.

    Returns
    -------
    float
        EI_min(t), kcal/day.

    Raises
    ------
    ParameterError
        If an argument is not finite, ``t_days < 0`` or ``tau <= 0``.
    """
    for name, value in (
        ("t_days", t_days),
        ("ei_bar", ei_bar),
        ("rho1", rho1),
        ("rho2", rho2),
        ("tau", tau),
    ):
        if not math.isfinite(value):
            raise ParameterError(name, f"must be finite, got {value!r}")
    if t_days < 0.0:
        raise ParameterError("t_days", f"must be >= 0, got {t_days!r}")
    if not tau > 0.0:
        raise ParameterError("tau", f"must be > 0, got {tau!r}")
    return float(ei_bar - rho1 * (1.0 - rho2 * math.exp(-t_days / tau)))


# --------------------------------------------------------------------------------------------
# Shared preparation: validation, whitening, centring, scaling, normalisation.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Instance:
    """One allocation instance in original and in scaled coordinates (see the module notes)."""

    A: FloatArray  # caller's row, kg/day per unit of u
    b: float  # caller's slope, kg/day
    u_bar: FloatArray
    lower: FloatArray
    upper: FloatArray
    sqrt_w: FloatArray
    scale: float  # s: z = sqrt_w (u - u_bar) / s
    degenerate: bool  # the bounds give (almost) no authority over the slope
    row: FloatArray  # a, unit norm (zeros when degenerate)
    rhs: float  # r / s
    z_lower: FloatArray
    z_upper: FloatArray
    reach: tuple[float, float]  # range of a . z over the box
    min_residual: float  # min over the box of |a . z - r / s|; > 0 iff the hard form is infeasible

    def scaled(self, u: FloatArray) -> FloatArray:
        """The scaled coordinates ``z`` of an input ``u`` (the inverse of :meth:`to_u` inside
        the box)."""
        return self.sqrt_w * (u - self.u_bar) / self.scale

    def to_u(self, z: FloatArray) -> FloatArray:
        """Map scaled coordinates back to the input and clip onto the box (solver round-off)."""
        (z0, z1), (b0, b1) = z.tolist(), self.u_bar.tolist()
        (w0, w1), (l0, l1), (h0, h1) = (
            self.sqrt_w.tolist(),
            self.lower.tolist(),
            self.upper.tolist(),
        )
        u0 = min(max(b0 + (self.scale / w0) * z0, l0), h0)
        u1 = min(max(b1 + (self.scale / w1) * z1, l1), h1)
        return np.array([u0, u1])


def _as_pair(name: str, value: npt.ArrayLike, *, allow_row: bool) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,) and not (allow_row and arr.shape == (1, 2)):
        expected = "(2,) or (1, 2)" if allow_row else "(2,)"
        raise ShapeError(f"{name}: expected shape {expected}, got {arr.shape}")
    arr = arr.reshape(2).copy()
    first, second = arr.tolist()
    if not (math.isfinite(first) and math.isfinite(second)):
        raise ParameterError(name, f"must be finite, got {arr.tolist()!r}")
    return arr


def _check_weights(weights: tuple[float, float]) -> FloatArray:
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (2,):
        raise ShapeError(f"weights: expected shape (2,), got {w.shape}")
    if not (np.all(np.isfinite(w)) and np.all(w > 0.0)):
        raise ParameterError("weights", f"must be finite and > 0, got {w.tolist()!r}")
    return w


def _prepare(
    A: npt.ArrayLike,
    b: float,
    u_bar: npt.ArrayLike,
    limits: AllocationLimits,
    sqrt_w: FloatArray,
) -> _Instance:
    row_u = _as_pair("A", A, allow_row=True)
    b_f = float(b)
    if not math.isfinite(b_f):
        raise ParameterError("b", f"must be finite, got {b!r}")
    ubar = _as_pair("u_bar", u_bar, allow_row=False)
    # Two-vectors in plain floats (numpy's per-call overhead would be most of the cost here);
    # the operations and their order are numpy's elementwise ones, so the results are too.
    a0, a1 = row_u.tolist()
    u0, u1 = ubar.tolist()
    w0, w1 = sqrt_w.tolist()
    lo0, hi0 = float(limits.ei_min), float(limits.ei_max)
    lo1, hi1 = float(limits.delta_min), float(limits.delta_max)

    yl0, yl1 = w0 * (lo0 - u0), w1 * (lo1 - u1)
    yu0, yu1 = w0 * (hi0 - u0), w1 * (hi1 - u1)
    scale = max(_SCALE_FLOOR, abs(yl0), abs(yl1), abs(yu0), abs(yu1))

    rw0, rw1 = a0 / w0, a1 / w1  # the row in whitened coordinates
    row_norm = math.hypot(rw0, rw1)
    # row_norm * scale bounds the slope change any input in the box can make (up to sqrt 2).
    degenerate = not row_norm * scale > SLOPE_TOLERANCE
    if degenerate:
        r0 = r1 = rhs = 0.0
    else:
        r0, r1 = rw0 / row_norm, rw1 / row_norm
        rhs = (b_f - (a0 * u0 + a1 * u1)) / (row_norm * scale)
    zl0, zl1, zu0, zu1 = yl0 / scale, yl1 / scale, yu0 / scale, yu1 / scale
    # a . z is linear, so its range over the box is reached at vertices.
    reach_lo = min(r0 * zl0, r0 * zu0) + min(r1 * zl1, r1 * zu1)
    reach_hi = max(r0 * zl0, r0 * zu0) + max(r1 * zl1, r1 * zu1)
    return _Instance(
        A=row_u,
        b=b_f,
        u_bar=ubar,
        lower=np.array([lo0, lo1]),
        upper=np.array([hi0, hi1]),
        sqrt_w=sqrt_w,
        scale=scale,
        degenerate=degenerate,
        row=np.array([r0, r1]),
        rhs=rhs,
        z_lower=np.array([zl0, zl1]),
        z_upper=np.array([zu0, zu1]),
        reach=(reach_lo, reach_hi),
        min_residual=max(0.0, reach_lo - rhs, rhs - reach_hi),
    )


def _reachable(inst: _Instance) -> bool:
    """Whether some input in the box delivers the slope (up to round-off, see _SEGMENT_SLACK)."""
    return inst.min_residual <= _SEGMENT_SLACK


@dataclass(frozen=True, slots=True)
class _FloorLine:
    """A :class:`SlopeFloor` in an instance's scaled coordinates: ``row . z >= rhs``."""

    row: FloatArray  # unit norm
    rhs: float  # clipped onto the largest level the box reaches
    reachable: bool  # some input in the box meets the floor


def _floor_line(inst: _Instance, floor: SlopeFloor | None) -> _FloorLine | None:
    """The floor in ``inst``'s coordinates; None without a floor or when the box gives its row
    no authority (nothing the input can change)."""
    if floor is None:
        return None
    c0, c1 = floor.row
    (w0, w1), (u0, u1) = inst.sqrt_w.tolist(), inst.u_bar.tolist()
    cz0, cz1 = c0 * inst.scale / w0, c1 * inst.scale / w1
    norm = math.hypot(cz0, cz1)
    if not norm > SLOPE_TOLERANCE:
        return None
    r0, r1 = cz0 / norm, cz1 / norm
    rhs = (floor.value - (c0 * u0 + c1 * u1)) / norm
    (zl0, zl1), (zu0, zu1) = inst.z_lower.tolist(), inst.z_upper.tolist()
    top = max(r0 * zl0, r0 * zu0) + max(r1 * zl1, r1 * zu1)
    return _FloorLine(np.array([r0, r1]), min(rhs, top), rhs <= top + _SEGMENT_SLACK)


_FLOOR_SLACK: Final[float] = 1e-9
"""Scaled units. An input this close to a floor's line meets it: the solver's accuracy, so the QP
path and the closed form agree on whether the floor holds the input."""


def _below(line: _FloorLine | None, z: FloatArray) -> bool:
    """Whether ``z`` falls short of the floor (always, when the floor is out of reach)."""
    if line is None:
        return False
    return not line.reachable or float(line.row @ z) < line.rhs - _FLOOR_SLACK


def _on_floor_closed_form(inst: _Instance, line: _FloorLine, weight: float) -> FloatArray:
    """Minimise ``1/2 ||z||^2 + weight/2 (a . z - r)^2`` on the segment ``c . z = s`` inside
    the box, exactly: along ``z = s c + t p`` (``p`` the unit normal of ``c``) the objective is a
    convex quadratic in ``t``, minimised at ``-weight alpha beta / (1 + weight beta^2)`` with
    ``alpha = a . (s c) - r`` and ``beta = a . p``, clipped onto the segment."""
    base, p, (t_lo, t_hi) = _segment(inst, line.row, line.rhs)
    alpha = float(inst.row @ base) - inst.rhs
    beta = float(inst.row @ p)
    t = -weight * alpha * beta / (1.0 + weight * beta * beta)
    if t_lo <= t_hi:
        t = max(t_lo, min(t, t_hi))
    elif math.isfinite(t_lo) and math.isfinite(t_hi):  # touches the box at a point (round-off)
        t = 0.5 * (t_lo + t_hi)
    z: FloatArray = base + t * p
    return z


def _active_bounds(u: FloatArray, lower: FloatArray, upper: FloatArray) -> tuple[str, ...]:
    (u0, u1), (l0, l1), (h0, h1) = u.tolist(), lower.tolist(), upper.tolist()
    t0, t1 = ACTIVE_TOLERANCE
    flags = (u0 - l0 <= t0, h0 - u0 <= t0, u1 - l1 <= t1, h1 - u1 <= t1)
    return tuple(name for name, flag in zip(BOUND_NAMES, flags, strict=True) if flag)


def _result(
    inst: _Instance,
    u: FloatArray,
    status: Status,
    solver_status: str,
    *,
    inaccurate: bool = False,
) -> AllocationResult:
    (u0, u1), (a0, a1) = u.tolist(), inst.A.tolist()
    return AllocationResult(
        energy_intake=u0,
        delta=u1,
        status=status,
        residual=a0 * u0 + a1 * u1 - inst.b,
        active_bounds=_active_bounds(u, inst.lower, inst.upper),
        solver_status=solver_status,
        inaccurate=inaccurate,
    )


def _smoothed_status(
    inst: _Instance, active: tuple[str, ...], line: _FloorLine | None = None
) -> Status:
    """A smoothed day is saturated when a bound stops the advice short of a slope the box
    cannot deliver; a demand out of reach that the day's step does not even get to the bound
    (one noisy weigh-in) is not saturation, nor one the safety floor would stop anyway (the
    slopes reachable within the box and the floor's half-plane, when they meet)."""
    return "saturated" if active and not _reachable_within(inst, line) else "ok"


def _reachable_within(inst: _Instance, line: _FloorLine | None) -> bool:
    """Whether the demand is within the slopes the box, cut by the floor, delivers (the box's
    alone when there is no floor or the floor is out of its reach)."""
    if line is None or not line.reachable or inst.degenerate:
        return _reachable(inst)
    (zl0, zl1), (zu0, zu1) = inst.z_lower.tolist(), inst.z_upper.tolist()
    corners = [np.array(v) for v in ((zl0, zl1), (zu0, zl1), (zu0, zu1), (zl0, zu1))]
    points = [z for z in corners if float(line.row @ z) >= line.rhs - _SEGMENT_SLACK]
    for k in range(4):  # the floor's line crosses the box's edges
        p, q = corners[k], corners[(k + 1) % 4]
        hp, hq = float(line.row @ p) - line.rhs, float(line.row @ q) - line.rhs
        if hp * hq < 0.0:
            points.append(p + (hp / (hp - hq)) * (q - p))
    levels = [float(inst.row @ z) for z in points]
    return min(levels) - _SEGMENT_SLACK <= inst.rhs <= max(levels) + _SEGMENT_SLACK


def _degenerate_result(inst: _Instance) -> AllocationResult:
    """No slope authority: keep the closest point to u_bar; ok only if the slope is already met."""
    u = np.clip(inst.u_bar, inst.lower, inst.upper)
    met = abs(float(inst.A @ u) - inst.b) <= SLOPE_TOLERANCE
    return _result(inst, u, "ok" if met else "saturated", "closed_form")


# --------------------------------------------------------------------------------------------
# Closed form (exact; the test oracle).
# --------------------------------------------------------------------------------------------


def _segment(
    inst: _Instance, row: FloatArray, level: float
) -> tuple[FloatArray, FloatArray, tuple[float, float]]:
    """The line ``row . z = level`` (``row`` of unit norm) as ``base + t p``, with the range of
    ``t`` inside the box widened by :data:`_SEGMENT_SLACK` (empty: ``t_lo > t_hi``)."""
    p = np.array([-row[1], row[0]])
    base = level * row
    t_lo, t_hi = -math.inf, math.inf
    for i in range(2):
        lo = float(inst.z_lower[i] - base[i]) - _SEGMENT_SLACK
        hi = float(inst.z_upper[i] - base[i]) + _SEGMENT_SLACK
        if p[i] == 0.0:
            if not lo <= 0.0 <= hi:
                return base, p, (math.inf, -math.inf)
            continue
        ends = (lo / p[i], hi / p[i])
        t_lo, t_hi = max(t_lo, min(ends)), min(t_hi, max(ends))
    return base, p, (t_lo, t_hi)


def _hard_closed_form(inst: _Instance) -> FloatArray | None:
    """Minimise 1/2 ||z||^2 on the segment {a . z = r} inside the box; None if it is empty.

    Along the line ``z = r a + t p`` (``p`` the unit normal of ``a``) the objective is
    ``1/2 (r^2 + t^2)``, so the minimiser is the feasible ``t`` closest to 0.
    """
    base, p, (t_lo, t_hi) = _segment(inst, inst.row, inst.rhs)
    if t_lo > t_hi:
        return None
    t = min(max(0.0, t_lo), t_hi)
    z: FloatArray = base + t * p
    return z  # callers clip onto the unwidened box


def _soft_closed_form(inst: _Instance, penalty: float) -> FloatArray:
    """Minimise ``1/2 ||z||^2 + penalty/2 (a . z - r)^2`` over the box, exactly.

    Strictly convex in 2-D: either the free minimiser lies in the box, or one coordinate sits at
    a bound and the other minimises the 1-D restriction (clipped, which covers the vertices).
    Of the four such candidates the minimiser is the one satisfying the sign condition on the
    fixed coordinate's gradient; picking the smallest violation is robust to round-off, because
    with strong convexity (modulus 1) a violation of e puts a candidate within about e of it.
    """
    a, r = inst.row, inst.rhs
    lo, hi = inst.z_lower, inst.z_upper
    free = (penalty * r / (1.0 + penalty)) * a
    if np.all(free >= lo) and np.all(free <= hi):
        return free

    best: FloatArray = np.clip(free, lo, hi)
    best_violation = math.inf
    for i in range(2):
        j = 1 - i
        for fixed, is_lower in ((float(lo[i]), True), (float(hi[i]), False)):
            zj = penalty * a[j] * (r - a[i] * fixed) / (1.0 + penalty * a[j] ** 2)
            z = np.empty(2)
            z[i] = fixed
            z[j] = min(max(zj, float(lo[j])), float(hi[j]))
            grad_i = z[i] + penalty * a[i] * (float(a @ z) - r)
            violation = max(0.0, -grad_i) if is_lower else max(0.0, grad_i)
            if lo[i] == hi[i]:
                violation = 0.0
            if violation < best_violation:
                best, best_violation = z, violation
    return best


def solve_closed_form(
    A: npt.ArrayLike,
    b: float,
    u_bar: npt.ArrayLike,
    limits: AllocationLimits,
    weights: tuple[float, float] = DEFAULT_WEIGHTS,
    *,
    penalty: float = DEFAULT_PENALTY,
    smoothing: Smoothing | None = None,
    floor: SlopeFloor | None = None,
) -> AllocationResult:
    """Solve the allocation QP exactly (no solver); the oracle for :class:`Allocator`.

    The feasible set is the segment of the line ``A u = b`` inside the box: the minimiser is the
    segment point closest, in the W metric, to the weighted least-norm point. If the segment is
    empty, the soft form (module notes) is minimised over the box instead and the status is
    ``"saturated"``.

    Parameters
    ----------
    A : array_like, shape (2,) or (1, 2)
        Slope sensitivity row, kg/day per kcal/day and per kcal/kg/day.
    b : float
        Demanded slope, kg/day.
    u_bar : array_like, shape (2,)
        Habitual input ``[EI_bar, delta_bar]``.
    limits : AllocationLimits
        The day's bounds.
    weights : tuple of float
        Diagonal of W, both > 0.
    penalty : float
        Dimensionless weight of the soft form's residual (same meaning as in :class:`Allocator`).
    smoothing : Smoothing or None
        A day-to-day change penalty with a soft slope (:class:`Smoothing`): the status is then
        ``"saturated"`` only when no input in the box delivers the slope.
    floor : SlopeFloor or None
        A half-plane the input must lie in, as in :meth:`Allocator.solve`.

    Returns
    -------
    AllocationResult
        With ``solver_status="closed_form"``.

    Raises
    ------
    ShapeError
        If ``A`` or ``u_bar`` has the wrong shape.
    ParameterError
        If an input is not finite, or a weight or the penalty is not positive.
    """
    w = _check_weights(weights)
    if not (math.isfinite(penalty) and penalty > 0.0):
        raise ParameterError("penalty", f"must be finite and > 0, got {penalty!r}")
    if smoothing is not None:
        w, u_bar = smoothing.apply(w, u_bar)
    inst = _prepare(A, b, u_bar, limits, np.sqrt(w))
    line = _floor_line(inst, floor)
    result = _unfloored_closed_form(inst, penalty, smoothing, line)
    z = inst.scaled(result.u)
    if not _below(line, z):
        return result
    assert line is not None
    weight = 0.0 if inst.degenerate else penalty if smoothing is None else smoothing.tracking
    return _solve_on_floor(inst, line, weight)


def _solve_on_floor(inst: _Instance, line: _FloorLine, weight: float) -> AllocationResult:
    """The day's form on the floor's line: one dimension left, minimised exactly (module notes:
    Floor); ok when the floor is within the box's reach, else saturated."""
    u = inst.to_u(_on_floor_closed_form(inst, line, weight))
    held = _result(inst, u, "ok" if line.reachable else "saturated", "closed_form")
    return replace(held, floor_active=True)


def _unfloored_closed_form(
    inst: _Instance, penalty: float, smoothing: Smoothing | None, line: _FloorLine | None
) -> AllocationResult:
    if inst.degenerate:
        return _degenerate_result(inst)
    if smoothing is not None:
        z_soft = _soft_closed_form(inst, smoothing.tracking)
        result = _result(inst, inst.to_u(z_soft), "ok", "closed_form")
        return replace(result, status=_smoothed_status(inst, result.active_bounds, line))
    z = _hard_closed_form(inst) if _reachable(inst) else None
    if z is not None:
        return _result(inst, inst.to_u(z), "ok", "closed_form")
    return _result(inst, inst.to_u(_soft_closed_form(inst, penalty)), "saturated", "closed_form")


# --------------------------------------------------------------------------------------------
# The cvxpy allocator.
# --------------------------------------------------------------------------------------------


class _CompiledClarabel:
    """Clarabel called directly on the data cvxpy compiled for one parametrised problem.

    A cvxpy re-solve of a compiled DPP problem spends about 1 ms in Python per call: it applies
    the parameter tensor to rebuild the solver's data and builds a new Clarabel solver, which
    then solves in about 20 us. The map from the parameter values to that data is affine, so it
    is read off once here by evaluating cvxpy's compiled program
    (``ParamConeProg.apply_parameters``) at zero and at each unit parameter vector. A solve is
    then one small matrix product, a ``DefaultSolver.update`` of the entries that depend on
    parameters, and ``solve``, with the settings the cvxpy path would pass. The problem, its
    compilation and its parameters stay cvxpy's: only the per-call glue is skipped.
    :class:`Allocator` uses this only after checking that it agrees with ``problem.solve``.
    """

    def __init__(self, problem: cp.Problem, z: cp.Variable, solver_opts: dict[str, float]) -> None:
        import clarabel
        import scipy.sparse as sp
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones
        from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver

        data, chain, _ = problem.get_problem_data(
            cp.CLARABEL, enforce_dpp=True, solver_opts=solver_opts
        )
        prog = data[cp.settings.PARAM_PROB]
        self._params: list[cp.Parameter] = list(prog.parameters)
        n_theta = sum(int(p.size) for p in self._params)
        stops = np.cumsum([int(p.size) for p in self._params])
        self._slices = [
            (p.id, int(lo), int(hi))
            for p, lo, hi in zip(self._params, (0, *stops[:-1]), stops, strict=True)
        ]

        def solver_data(theta: FloatArray) -> tuple[Any, FloatArray, Any, FloatArray]:
            values, k = {}, 0
            for param in self._params:
                values[param.id] = theta[k : k + param.size].reshape(param.shape, order="F")
                k += param.size
            P, c, _, A, b = prog.apply_parameters(values, quad_obj=True, keep_zeros=True)
            # cvxpy's program is A x + b in K, Clarabel's A' x + s = b with s in K: A' = -A
            A = sp.csc_matrix(-A)
            A.sort_indices()
            P = sp.csc_matrix(sp.triu(P))
            P.sort_indices()
            return P, np.asarray(c, dtype=np.float64), A, np.asarray(b, dtype=np.float64)

        P0, c0, A0, b0 = solver_data(np.zeros(n_theta))

        def flat(theta: FloatArray) -> FloatArray:
            P, c, A, b = solver_data(theta)
            for got, want in ((A, A0), (P, P0)):
                if not (np.array_equal(got.indices, want.indices)
                        and np.array_equal(got.indptr, want.indptr)):  # fmt: skip
                    raise RuntimeError("the compiled data changed its sparsity pattern")
            return np.concatenate([P.data, c, A.data, b])

        base = flat(np.zeros(n_theta))
        jac = np.column_stack([flat(e) - base for e in np.eye(n_theta)])
        ends = np.cumsum([P0.nnz, len(c0), A0.nnz, len(b0)])
        self._blocks = [
            (key, lo, hi)
            for key, lo, hi in zip("PqAb", (0, *ends[:-1]), ends, strict=True)
            if np.any(jac[lo:hi])  # only the blocks some parameter moves are updated
        ]
        self._base, self._jac = base, jac
        self._theta = np.empty(n_theta)
        self._status_map: dict[str, str] = chain.solver.STATUS_MAP
        self._z_col = int(prog.var_id_to_col[z.id])
        settings = chain.solver.parse_solver_opts(False, dict(solver_opts))
        cones = dims_to_solver_cones(data[ConicSolver.DIMS])  # type: ignore[no-untyped-call]
        self._solver = clarabel.DefaultSolver(P0, c0, A0, b0, cones, settings)
        if not self._solver.is_data_update_allowed():
            raise RuntimeError("Clarabel does not allow data updates with these settings")

    def solve(self, values: Mapping[int, FloatArray | float]) -> tuple[str, FloatArray | None]:
        """Solve with ``values`` (parameter id -> value; the parameters here are vectors or
        scalars, so no reordering is needed); the status is cvxpy's name for it."""
        theta = self._theta
        for pid, lo, hi in self._slices:
            theta[lo:hi] = values[pid]
        v = self._base + self._jac @ theta
        self._solver.update(**{key: v[lo:hi] for key, lo, hi in self._blocks})
        solution = self._solver.solve()
        status = self._status_map.get(str(solution.status), cp.SOLVER_ERROR)
        if status == cp.SOLVER_ERROR:
            raise SolverFailure(f"Clarabel failed on the allocation QP: {solution.status}")
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.USER_LIMIT):
            return status, None
        return status, np.array(solution.x[self._z_col : self._z_col + 2], dtype=np.float64)


class Allocator:
    """Parametrised allocation QP, compiled once and re-solved with Clarabel.

    Two DPP problems share the variables and parameters. The variable is the scaled input ``z``
    (module notes), written as ``z = mid + half * v`` with ``-1 <= v <= 1``: the box enters
    through its centre and half-widths, so Clarabel always sees a unit box with an interior,
    even on day 0 when ``ei_min == ei_max`` (with plain bounds ``lo <= z <= hi`` Clarabel cycled
    to its iteration limit on one narrow box in 28 000). Parameters: the unit row ``a``, the
    right-hand side ``r / s``, ``mid``, ``half`` and the soft form's objective scale. The hard
    form has ``a . z == r / s``; the soft form relaxes it with a slack weighed by
    ``penalty / 2``. Both are compiled and solved once with nominal values here, so a call only
    assigns parameter values and solves. Calls are serialised with a lock (cvxpy problems are
    not thread-safe).

    A day is routed by the exact range of slopes the box can deliver (a linear function's range
    over a box): reachable -> hard form; otherwise, and if the hard form reports infeasibility
    anyway -> soft form, then the hard form again at the slope the soft solution delivers
    (:meth:`_polish`). Asking the interior-point method to decide feasibility itself fails on
    days that are infeasible by less than about 1e-6 kg/day (iteration limit or numerical
    error on about 5% of such days).

    Parameters
    ----------
    weights : tuple of float
        Diagonal of W, both > 0 (default ``(0.2, 1000.0)``).
    penalty : float
        Dimensionless weight of the squared normalised residual in the soft form (> 0).
    tolerance : float
        Clarabel's ``tol_gap_abs``, ``tol_gap_rel`` and ``tol_feas`` (> 0). With the default
        1e-10, on about 70 000 random instances (narrow and zero-width boxes, days just inside
        and just outside the reachable slopes) the worst error against the closed form was
        3e-3 kcal/day and 1.5e-5 kcal/kg/day for rows like the model's (typically 1e-7 kcal/day),
        and 0.035 kcal/day for rows in which an input has no or almost no authority over the
        slope (that input stays at its bound ``u_bar`` with a zero multiplier, which an
        interior-point method resolves only to about the square root of its tolerance). 1e-8
        gives a worst case of 0.08 kcal/day on the first kind.

    Raises
    ------
    ParameterError
        If a weight, the penalty or the tolerance is not finite and positive.
    SolverFailure
        If the warm-up solve with nominal values fails.
    """

    def __init__(
        self,
        weights: tuple[float, float] = DEFAULT_WEIGHTS,
        *,
        penalty: float = DEFAULT_PENALTY,
        tolerance: float = 1e-10,
    ) -> None:
        self._sqrt_w = np.sqrt(_check_weights(weights))
        self.weights: tuple[float, float] = (float(weights[0]), float(weights[1]))
        if not (math.isfinite(penalty) and penalty > 0.0):
            raise ParameterError("penalty", f"must be finite and > 0, got {penalty!r}")
        if not (math.isfinite(tolerance) and tolerance > 0.0):
            raise ParameterError("tolerance", f"must be finite and > 0, got {tolerance!r}")
        self.penalty = float(penalty)
        self.tolerance = float(tolerance)
        self._solver_opts: dict[str, float] = {
            "tol_gap_abs": self.tolerance,
            "tol_gap_rel": self.tolerance,
            "tol_feas": self.tolerance,
        }
        self._lock = threading.Lock()
        # Clarabel on cvxpy's compiled data, once both forms are compiled (see _compile_direct)
        self._direct: dict[int, _CompiledClarabel] | None = None
        self._values: dict[int, FloatArray | float] = {}  # parameter id -> value

        self._z = cp.Variable(2, name="z")  # scaled input
        self._v = cp.Variable(2, name="v")  # position in the box, in [-1, 1]^2
        self._slack = cp.Variable(name="slack")  # soft form: a . z - r / s
        self._row = cp.Parameter(2, name="row")
        self._rhs = cp.Parameter(name="rhs")
        self._z_mid = cp.Parameter(2, name="z_mid")
        self._z_half = cp.Parameter(2, nonneg=True, name="z_half")
        self._soft_scale = cp.Parameter(nonneg=True, name="soft_scale")

        # Parameters multiply only parameter-free expressions (DPP); the objective has none.
        # (cvxpy re-exports its atoms by a star import that strict mypy does not follow, hence
        # the attr-defined ignores.)
        offset = cp.multiply(self._z_half, self._v)  # type: ignore[attr-defined]
        box = [
            self._z - offset == self._z_mid,
            self._v >= -1.0,
            self._v <= 1.0,
        ]
        distance = 0.5 * cp.sum_squares(self._z)  # type: ignore[attr-defined]
        self._hard = cp.Problem(cp.Minimize(distance), [self._row @ self._z == self._rhs, *box])
        # soft_scale = 1 / (1 + penalty * min_residual) multiplies the whole objective, which
        # leaves the minimiser unchanged but brings the box multipliers (about penalty times the
        # residual) to O(1): unscaled, Clarabel stalls (max iterations or "almost solved") on
        # strongly saturated days.
        slack_cost = cp.square(self._slack)  # type: ignore[attr-defined]
        penalised = distance + (0.5 * self.penalty) * slack_cost
        self._soft = cp.Problem(
            cp.Minimize(self._soft_scale * penalised),
            [self._row @ self._z - self._slack == self._rhs, *box],
        )
        if not all(p.is_dpp() for p in self._forms):  # a programming error, not input
            raise RuntimeError("allocation problems must be DPP")

        nominal = AllocationLimits(ei_min=3000.0, ei_max=3500.0, delta_min=0.0, delta_max=20.0)
        self.solve_hard(_NOMINAL_A, _NOMINAL_B, _NOMINAL_U_BAR, nominal)  # compiles the hard form
        inst = _prepare(_NOMINAL_A, _NOMINAL_B, _NOMINAL_U_BAR, nominal, self._sqrt_w)
        with self._lock:
            self._assign(inst)
            self._run(self._soft)  # compiles the soft form
            self._direct = self._compile_direct()

    @property
    def _forms(self) -> tuple[cp.Problem, cp.Problem]:
        return self._hard, self._soft

    def _compile_direct(self) -> dict[int, _CompiledClarabel] | None:
        """Clarabel on cvxpy's compiled data for both forms, if it reproduces ``problem.solve``
        on the nominal instance (else None, and every solve goes through cvxpy)."""
        try:
            direct = {
                id(problem): _CompiledClarabel(problem, self._z, self._solver_opts)
                for problem in self._forms
            }
            for problem in self._forms:
                want_status, want = self._run(problem)
                got_status, got = direct[id(problem)].solve(self._values)
                if got_status != want_status or got is None or want is None:
                    return None
                if not np.allclose(got, want, rtol=0.0, atol=1e-9):  # scaled units, |z| <= 1
                    return None
        except (AttributeError, ImportError, KeyError, RuntimeError, TypeError, ValueError):
            return None  # cvxpy's compiled-program interface moved: keep the cvxpy path
        return direct

    @property
    def is_dpp(self) -> bool:
        """Whether both the hard and the soft problem are DPP (always True once constructed)."""
        return all(p.is_dpp() for p in self._forms)

    @property
    def problems(self) -> tuple[cp.Problem, cp.Problem]:
        """The ``(hard, soft)`` cvxpy problems, for inspection only: never solve them directly
        (on the direct Clarabel path their parameters do not carry the latest values)."""
        return self._hard, self._soft

    def solve(
        self,
        A: npt.ArrayLike,
        b: float,
        u_bar: npt.ArrayLike,
        limits: AllocationLimits,
        smoothing: Smoothing | None = None,
        floor: SlopeFloor | None = None,
    ) -> AllocationResult:
        """Allocate one day's input; never fails because the bounds cannot deliver the slope.

        With ``smoothing`` (:class:`Smoothing`) the day-to-day change is penalised and the slope
        is soft: the soft form is solved with the smoothing's weights, centre and tracking
        weight, and the status is ``"saturated"`` only when no input in the box delivers the
        slope.

        If the box can reach the slope, solves the hard form. Otherwise, or if the hard form
        reports ``infeasible`` or ``infeasible_inaccurate``, solves the soft form, polishes its
        solution with the hard form at the slope it delivers, and returns ``status="saturated"``
        with the residual slope; ``solver_status`` is then the soft form's, and ``inaccurate`` is
        set if either solve was ``optimal_inaccurate`` or the polish failed (the soft solution is
        then returned as is).

        Parameters
        ----------
        A : array_like, shape (2,) or (1, 2)
            Slope sensitivity row ``C g``, kg/day per kcal/day and per kcal/kg/day.
        b : float
            Demanded slope, kg/day.
        u_bar : array_like, shape (2,)
            Habitual input ``[EI_bar, delta_bar]``.
        limits : AllocationLimits
            The day's bounds.
        smoothing : Smoothing or None
            The change penalty and soft slope, or None (the paper's QP).
        floor : SlopeFloor or None
            A safety limit ``c . u >= v``: when the input found without it lies below, the
            day is solved again on its line (module notes: Floor) and ``floor_active`` is set;
            the status is then ``"ok"``, or ``"saturated"`` if no input in the box meets it.

        Returns
        -------
        AllocationResult

        Raises
        ------
        ShapeError
            If ``A`` or ``u_bar`` has the wrong shape.
        ParameterError
            If an input is not finite.

        Notes
        -----
        If Clarabel fails for any reason other than infeasibility (a ``NumericalError`` on a box
        that is almost a point: an activity range of zero width and an intake range of a few
        thousandths of a kcal), or ends ``optimal_inaccurate`` (a feasible day's slope then met
        only to 2e-9 kg/day), the exact closed form answers instead, with ``solver_status``
        ``"closed_form"``.
        """
        if smoothing is not None:
            w, centre = smoothing.apply(np.square(self._sqrt_w), u_bar)
            inst = _prepare(A, b, centre, limits, np.sqrt(w))
            weight = smoothing.tracking
            line = _floor_line(inst, floor)
            result = self._solve_smoothed(inst, smoothing.tracking, line)
        else:
            inst = _prepare(A, b, u_bar, limits, self._sqrt_w)
            weight = self.penalty
            line = _floor_line(inst, floor)
            if inst.degenerate:
                result = _degenerate_result(inst)
            else:
                try:
                    result = self._solve_prepared(inst)
                except SolverFailure:
                    result = solve_closed_form(A, b, u_bar, limits, self.weights,
                                               penalty=self.penalty)  # fmt: skip
        if result.inaccurate:  # Clarabel's "almost solved" (or a failed polish): exact instead
            return solve_closed_form(A, b, u_bar, limits, self.weights, penalty=self.penalty,
                                     smoothing=smoothing, floor=floor)  # fmt: skip
        if line is None or not _below(line, inst.scaled(result.u)):
            return result
        return _solve_on_floor(inst, line, 0.0 if inst.degenerate else weight)

    def _solve_prepared(self, inst: _Instance) -> AllocationResult:
        with self._lock:
            self._assign(inst)
            if _reachable(inst):
                status, z = self._run(self._hard)
                if status not in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
                    return self._accept(inst, status, z, "ok")
            status, z = self._run(self._soft)
            soft = self._accept(inst, status, z, "saturated")
            polished = None if z is None else self._polish(inst, z)
        if polished is None:
            return replace(soft, inaccurate=True)
        return replace(
            polished,
            solver_status=soft.solver_status,
            inaccurate=soft.inaccurate or polished.inaccurate,
        )

    def _solve_smoothed(
        self, inst: _Instance, tracking: float, line: _FloorLine | None
    ) -> AllocationResult:
        """The soft form with the smoothing's metric, centre (``inst``) and tracking weight (see
        :class:`Smoothing`); polished like a saturated day."""
        if inst.degenerate:
            return _degenerate_result(inst)
        with self._lock:
            self._assign(inst, tracking)
            status, z = self._run(self._soft)
            soft = self._accept(inst, status, z, "saturated")
            polished = None if z is None else self._polish(inst, z)
        result = soft if polished is None else replace(polished, solver_status=soft.solver_status)
        outcome = _smoothed_status(inst, result.active_bounds, line)
        return replace(result, status=outcome, inaccurate=result.inaccurate or polished is None)

    def solve_hard(
        self, A: npt.ArrayLike, b: float, u_bar: npt.ArrayLike, limits: AllocationLimits
    ) -> AllocationResult:
        """Allocate with the equality enforced; raise if the bounds cannot deliver the slope.

        Parameters
        ----------
        A, b, u_bar, limits
            As in :meth:`solve`.

        Returns
        -------
        AllocationResult
            Always with ``status="ok"``.

        Raises
        ------
        InfeasibleAllocation
            If no input in the box delivers the slope (checked exactly beforehand), or the hard
            form reports ``infeasible`` or ``infeasible_inaccurate``.
        ShapeError, ParameterError, SolverFailure
            As in :meth:`solve`.
        """
        inst = _prepare(A, b, u_bar, limits, self._sqrt_w)
        if inst.degenerate:
            result = _degenerate_result(inst)
            if result.status != "ok":
                raise InfeasibleAllocation(
                    f"the bounds give no authority over the slope; residual {result.residual:.3g}"
                    " kg/day"
                )
            return result
        if not _reachable(inst):
            raise InfeasibleAllocation(
                f"no input within the bounds delivers a slope of {inst.b:.6g} kg/day"
            )
        with self._lock:
            self._assign(inst)
            status, z = self._run(self._hard)
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise InfeasibleAllocation(
                f"no input within the bounds delivers a slope of {inst.b:.6g} kg/day ({status})"
            )
        return self._accept(inst, status, z, "ok")

    # -- internals; _assign, _run and _polish are called with the lock held -----------------

    def _polish(self, inst: _Instance, z_soft: FloatArray) -> AllocationResult | None:
        """Re-solve the hard form at the slope the soft solution delivers; None if that fails.

        The soft minimiser is also the minimiser of the hard form with right-hand side
        ``t = a . z_soft`` (on that level set the penalty is constant). The soft form resolves
        ``t`` well but, its objective being dominated by the penalty, resolves the position along
        the level set poorly when that direction carries little or no slope (an input with no
        authority over the slope can be off by tens of kcal); the hard form at ``t`` resolves it
        to its usual accuracy. ``t`` is clipped onto the slopes the box can reach.
        """
        reach_lo, reach_hi = inst.reach
        self._set(self._row, inst.row)
        self._set(self._rhs, min(max(float(inst.row @ z_soft), reach_lo), reach_hi))
        try:
            status, z = self._run(self._hard)
        except SolverFailure:
            return None
        finally:
            self._set(self._rhs, inst.rhs)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or z is None:
            return None
        return _result(
            inst, inst.to_u(z), "saturated", status, inaccurate=status == cp.OPTIMAL_INACCURATE
        )

    def _assign(self, inst: _Instance, penalty: float | None = None) -> None:
        """Set the parameters for ``inst``. A ``penalty`` other than the soft form's compiled
        one is had by scaling the row and right-hand side by sqrt(penalty / self.penalty)
        (the row parameter need not be a unit vector)."""
        k = 1.0 if penalty is None else math.sqrt(penalty / self.penalty)
        self._set(self._row, k * inst.row)
        self._set(self._rhs, k * inst.rhs)
        self._set(self._z_mid, 0.5 * (inst.z_lower + inst.z_upper))
        self._set(self._z_half, np.maximum(0.5 * (inst.z_upper - inst.z_lower), 0.0))
        p = self.penalty if penalty is None else penalty
        self._set(self._soft_scale, 1.0 / (1.0 + p * inst.min_residual))

    def _set(self, param: cp.Parameter, value: FloatArray | float) -> None:
        """Give a parameter its value for the next solve. The direct path reads ``_values``;
        cvxpy's validating ``Parameter.value`` setter (most of a direct solve's time) is used
        only while the cvxpy path is, i.e. before the direct one is ready or without it."""
        self._values[param.id] = value
        if self._direct is None:
            param.value = value

    def _run(self, problem: cp.Problem) -> tuple[str, FloatArray | None]:
        if self._direct is not None:
            return self._direct[id(problem)].solve(self._values)
        try:
            problem.solve(  # type: ignore[no-untyped-call]
                solver=cp.CLARABEL, enforce_dpp=True, **self._solver_opts
            )
        except cp.error.SolverError as exc:
            raise SolverFailure(f"Clarabel failed on the allocation QP: {exc}") from exc
        status = str(problem.status)
        value = self._z.value
        z = None if value is None else np.array(value, dtype=np.float64)
        return status, z

    @staticmethod
    def _accept(
        inst: _Instance, status: str, z: FloatArray | None, outcome: Status
    ) -> AllocationResult:
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or z is None:
            form = "hard" if outcome == "ok" else "soft"
            raise SolverFailure(f"allocation QP ({form} form) ended with status {status!r}")
        return _result(
            inst, inst.to_u(z), outcome, status, inaccurate=status == cp.OPTIMAL_INACCURATE
        )
