"""Intake bias as a state: an extended Kalman filter on z = [F, L, ECF, b] beside the observer.

=======  ===========================================================  ==========
symbol   meaning                                                      unit
=======  ===========================================================  ==========
F, L, E  fat, lean and extracellular-fluid mass                       kg
b        intake bias: true intake minus the reference intake I_ref    kcal/day
I_ref    the day's logged intake; on a day without an intake log the  kcal/day
         mean logged intake of the last ``window`` days (else the
         previous reference, else the baseline intake)
P        covariance of z, shape (4, 4)                                kg^2, ...
=======  ===========================================================  ==========

The body follows the observer's control model (a + bF, no eta terms) driven by the true intake
EI = I_ref + b, so b is the expenditure offset the weight and DXA residuals reveal: a 20%
under-report, a missed snack, an error in the baseline intake, a model mismatch. A day without
an intake log is never read as 0 kcal: it is filled by I_ref + b with a wider input noise.
Each morning the filter predicts from the day before (RK4 for the mean, the variational
equation for the transition matrix) and updates with that morning's weight (scale and water
noise) and DXA (fat, and lean when measured) as scalar Joseph-form updates.

The soft-switching observer (:mod:`app.core.observer`) keeps its role: it is fed the corrected
intake EI_used = I_ref + b_hat (``Filtered.intake``) instead of the logs at face value, and the
filter's covariance gives the intervals (:func:`interval`). Everything a morning's filter
depends on is in its :class:`FilterState`, so a replay resumes from any stored morning and
gives what a replay from the baseline gives (docs/decisions/0023).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from app.core import _filter_kernel
from app.core.errors import ParameterError
from app.core.model import ControlModel
from app.core.observer import DayInput, Measurement

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# the two-sided 90% interval of a normal distribution: +/- 1.645 standard deviations
Z90 = 1.6448536269514722


@dataclass(frozen=True, slots=True)
class FilterNoise:
    """Noise model of the intake-bias filter (standard deviations).

    Parameters
    ----------
    weight_sd : float
        A morning weigh-in about the body's mass (kg): scale error and the day-to-day water
        and gut-content shifts together.
    dxa_fat_sd, dxa_lean_sd : float
        DXA fat and lean mass about the truth (kg).
    logged_intake_sd : float
        A logged day's true intake about its log plus the bias (kcal/day): what a log misses
        from one day to the next.
    missing_intake_sd : float
        An unlogged day's true intake about its fill I_ref + b (kcal/day).
    bias_walk_sd : float
        Day-to-day change of the bias (kcal/day per day^0.5): habits drift.
    compartment_walk_sd : tuple of 3 floats
        Model error of F, L and ECF (kg per day^0.5).
    initial_sd : tuple of 4 floats
        The baseline's uncertainty in F, L, ECF (kg) and b (kcal/day).
    ffm_split_sd : float
        How far the split of the fat-free mass between lean and ECF may differ from the
        baseline's (kg) when the baseline derived it from the paper's fixed share (ECF 25/70 of
        the fat-free mass): the ECF share differs between people, and neither the weight nor a
        fat DXA tells it. 1.6 kg is the RMS difference of that rule from Silva's published ECF
        equation over adults drawn as the synthetic population is (1,000 people). The filter
        itself carries the split as known (its ECF relaxes to the baseline's), so the error does
        not decay: :func:`split_sd` turns it into the intervals' allowance.
    window_days : int
        Days of the intake reference and of the adherence figure.
    """

    weight_sd: float = 0.6
    dxa_fat_sd: float = 0.7
    dxa_lean_sd: float = 1.0
    logged_intake_sd: float = 250.0
    missing_intake_sd: float = 450.0
    bias_walk_sd: float = 12.0
    compartment_walk_sd: tuple[float, float, float] = (0.03, 0.04, 0.3)
    ffm_split_sd: float = 1.6
    initial_sd: tuple[float, float, float, float] = (1.5, 1.5, 1.0, 350.0)
    window_days: int = 14

    def __post_init__(self) -> None:
        for name in ("weight_sd", "dxa_fat_sd", "dxa_lean_sd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(name, f"must be > 0, got {v!r}")
        for name in ("logged_intake_sd", "missing_intake_sd", "bias_walk_sd", "ffm_split_sd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(name, f"must be >= 0, got {v!r}")
        for name, n in (("compartment_walk_sd", 3), ("initial_sd", 4)):
            v = getattr(self, name)
            if len(v) != n or not all(math.isfinite(s) and s >= 0 for s in v):
                raise ParameterError(name, f"must be {n} finite numbers >= 0, got {v!r}")
        if not 1 <= self.window_days <= 60:
            raise ParameterError("window_days", f"must be in [1, 60], got {self.window_days!r}")

    def vector(self) -> FloatArray:
        """The noise in the kernel's order (``_filter_kernel.Noise``)."""
        return np.array(
            [
                self.weight_sd, self.dxa_fat_sd, self.dxa_lean_sd, self.logged_intake_sd,
                self.missing_intake_sd, self.bias_walk_sd, *self.compartment_walk_sd,
            ],
            dtype=np.float64,
        )  # fmt: skip


@dataclass(frozen=True, slots=True)
class FilterState:
    """The filter on one morning, after that morning's weigh-in and DXA: all a replay needs to
    resume from it.

    ``z`` = (F, L, ECF, b); ``P`` the upper triangle of the covariance, row by row (10 values);
    ``logged`` and ``implied`` the logged intake (NaN: not logged) and the intake the filter
    filled (I_ref + b_hat) of the ``window`` days before, oldest first (NaN before day 0);
    ``reference`` the latest intake reference; ``delta`` the latest logged activity.
    """

    day: int
    z: tuple[float, float, float, float]
    P: tuple[float, ...]
    logged: tuple[float, ...]
    implied: tuple[float, ...]
    reference: float
    delta: float

    @property
    def covariance(self) -> FloatArray:
        """P as a symmetric (4, 4) array."""
        return _unpack(np.asarray(self.P, dtype=np.float64))

    def to_list(self) -> list[float | None]:
        """The state as a flat list (NaN as None): ``[day, *z, *P, reference, delta, w,
        *logged, *implied]``, for storage as JSON."""
        values = [float(self.day), *self.z, *self.P, self.reference, self.delta]
        values += [float(len(self.logged)), *self.logged, *self.implied]
        return [None if v != v else v for v in values]

    @classmethod
    def from_list(cls, values: Sequence[float | None]) -> FilterState:
        """The inverse of :meth:`to_list`."""
        v = [math.nan if x is None else float(x) for x in values]
        w = int(v[17])
        if len(v) != 18 + 2 * w:
            raise ParameterError("filter_state", f"expected {18 + 2 * w} values, got {len(v)}")
        return cls(
            day=int(v[0]),
            z=(v[1], v[2], v[3], v[4]),
            P=tuple(v[5:15]),
            reference=v[15],
            delta=v[16],
            logged=tuple(v[18 : 18 + w]),
            implied=tuple(v[18 + w :]),
        )


def initial_state(model: ControlModel, noise: FilterNoise) -> FilterState:
    """The filter at the baseline morning (day 0), before its weigh-in and DXA are used."""
    base = model.baseline
    P = np.diag(np.square(np.asarray(noise.initial_sd, dtype=np.float64)))
    w = noise.window_days
    return FilterState(
        day=0,
        z=(base.F, base.L, base.ECF, 0.0),
        P=tuple(_pack(P).tolist()),
        logged=(math.nan,) * w,
        implied=(math.nan,) * w,
        reference=base.EI,
        delta=base.delta,
    )


class Filtered(NamedTuple):
    """The filter over consecutive mornings ``day[0] .. day[-1]`` (shape (m,) unless said).

    ``z`` (m, 4) and ``P`` (m, 4, 4) per morning after its measurements; ``intake`` and
    ``delta`` the inputs of each day as the observer is to be fed them (I_ref + b_hat, and the
    latest logged activity where none was logged; the last morning's are those the filter
    would fill for the day it starts); ``adherence`` the logged share of the implied intake
    over the window before each morning (NaN when no day is in the window); ``states`` the
    :class:`FilterState` of each morning, built on demand by :meth:`state`.
    """

    day: IntArray
    z: FloatArray
    P: FloatArray
    intake: FloatArray
    delta: FloatArray
    adherence: FloatArray
    memory: FloatArray  # (m, 2 + 2 w): reference, delta, logged window, implied window

    def state(self, i: int) -> FilterState:
        """The :class:`FilterState` of morning ``i`` (an index into these arrays)."""
        w = (self.memory.shape[1] - 2) // 2
        mem = self.memory[i]
        return FilterState(
            day=int(self.day[i]),
            z=(float(self.z[i, 0]), float(self.z[i, 1]), float(self.z[i, 2]), float(self.z[i, 3])),
            P=tuple(_pack(self.P[i]).tolist()),
            reference=float(mem[0]),
            delta=float(mem[1]),
            logged=tuple(mem[2 : 2 + w].tolist()),
            implied=tuple(mem[2 + w :].tolist()),
        )

    def state_lists(self) -> list[list[float | None]]:
        """:meth:`FilterState.to_list` of every morning, built from the arrays at once."""
        m = len(self.day)
        w = (self.memory.shape[1] - 2) // 2
        table = np.hstack(
            [
                self.day[:, None].astype(np.float64),
                self.z,
                self.P[:, _UPPER[0], _UPPER[1]],
                self.memory[:, :2],
                np.full((m, 1), float(w)),
                self.memory[:, 2:],
            ]
        )
        return [[None if v != v else v for v in row] for row in table.tolist()]

    @property
    def bias(self) -> FloatArray:
        """b_hat per morning (kcal/day)."""
        return self.z[:, 3]


def run(
    model: ControlModel,
    noise: FilterNoise,
    logs: Sequence[DayInput],
    measurements: Sequence[Measurement],
    last_day: int,
    start: FilterState | None = None,
) -> Filtered:
    """Run the filter over a subject's history, mornings ``start.day`` (or 0) to ``last_day``.

    Parameters
    ----------
    model : ControlModel
        The subject's control model (its baseline is the initial estimate).
    noise : FilterNoise
        The noise model.
    logs : sequence of DayInput
        Logged days, at most one per day (weights in kg, intake in kcal/day, activity delta);
        None or NaN: not logged. ``ci_ratio`` is not used (the carbohydrate share is held).
    measurements : sequence of Measurement
        Composition measurements, at most one per day (fat, and lean where measured).
    last_day : int
        The last morning.
    start : FilterState, optional
        Resume from this stored morning (its measurements are already used); None: from the
        baseline, whose own weigh-in and DXA are used.

    Raises
    ------
    ParameterError
        A log before day 0 or two on one day, two measurements on one day, a start whose window
        differs from ``noise.window_days``.
    """
    first = 0 if start is None else start.day
    state = initial_state(model, noise) if start is None else start
    w = noise.window_days
    if len(state.logged) != w or len(state.implied) != w:
        raise ParameterError("start", f"its window is {len(state.logged)} days, not {w}")
    m = max(last_day - first, 0) + 1
    W, EI, D = np.full((3, m), np.nan)
    seen: set[int] = set()
    for log in logs:
        if log.day < 0:
            raise ParameterError("day", f"must be >= 0 (the baseline is day 0), got {log.day}")
        if log.day in seen:
            raise ParameterError("day", f"day {log.day} is logged twice")
        seen.add(log.day)
        i = log.day - first
        if 0 <= i < m:
            W[i] = math.nan if log.weight is None else log.weight
            EI[i] = math.nan if log.EI is None else log.EI
            D[i] = math.nan if log.delta is None else log.delta
    meas = sorted(measurements, key=lambda x: x.day)
    mday = np.array([x.day for x in meas], dtype=np.int64)
    if len(mday) > 1 and (np.diff(mday) == 0).any():
        raise ParameterError("measurements", "two measurements on one day")
    mF = np.array([x.F for x in meas], dtype=np.float64)
    mL = np.array([math.nan if x.L is None else x.L for x in meas], dtype=np.float64)
    memory0 = np.array(
        [state.reference, state.delta, *state.logged, *state.implied], dtype=np.float64
    )
    Z, P, intake, delta, adherence, memory = _filter_kernel.run_filter(
        coefficients(model), noise.vector(), first, start is None,
        np.array(state.z, dtype=np.float64), state.covariance, memory0,
        W, EI, D, mday, mF, mL,
    )  # fmt: skip
    day = np.arange(first, first + m, dtype=np.int64)
    return Filtered(day, Z, P, intake, delta, adherence, memory)


def coefficients(model: ControlModel) -> FloatArray:
    """The control model's constants in the kernel's order (``_filter_kernel.Coef``)."""
    p = model.params
    return np.array(
        [
            model.a, model.b, model.K, 1.0 - p.beta, p.gamma_L, p.gamma_F, 1.0 / p.rho_F,
            1.0 / p.rho_L, p.rho_w / p.Na * p.zeta_Na, p.rho_w / p.Na,
            p.zeta_Na * model.baseline.ECF, p.zeta_ci, model.baseline.EI,
        ],
        dtype=np.float64,
    )  # fmt: skip


@dataclass(frozen=True, slots=True)
class Interval:
    """A 90% interval (``low``, ``high``) about ``value`` (same unit)."""

    value: float
    low: float
    high: float


@dataclass(frozen=True, slots=True)
class Intervals:
    """90% intervals of one morning: fat, lean, ECF, body mass (kg) and the bias (kcal/day)."""

    F: Interval
    L: Interval
    ECF: Interval
    weight: Interval
    bias: Interval


def intervals(
    x: tuple[float, float, float],
    z: FloatArray,
    P: FloatArray,
    z_value: float = Z90,
    split_sd: float = 0.0,
) -> Intervals:
    """90% intervals about the observer's estimate ``x`` = (F, L, ECF) from the filter's
    ``z`` (4,) and ``P`` (4, 4).

    The half-width of a compartment is z90 sqrt(P_ii + (x_i - z_i)^2): the filter's variance
    and, added to it, the observer's distance from the filter's mean (the two estimators'
    disagreement is part of the uncertainty); body mass the same with the sums. ``split_sd``
    (kg, ``FilterNoise.ffm_split_sd``) adds the unknown lean/ECF split to those two.
    """
    out = []
    for i in range(3):
        var = float(P[i, i]) + (x[i] - float(z[i])) ** 2 + (split_sd**2 if i else 0.0)
        h = z_value * math.sqrt(max(var, 0.0))
        out.append(Interval(x[i], max(x[i] - h, 0.0), x[i] + h))
    S = x[0] + x[1] + x[2]
    zS = float(z[0] + z[1] + z[2])
    var_S = float(P[:3, :3].sum()) + (S - zS) ** 2
    hS = z_value * math.sqrt(max(var_S, 0.0))
    b = float(z[3])
    hb = z_value * math.sqrt(max(float(P[3, 3]), 0.0))
    return Intervals(
        out[0], out[1], out[2], Interval(S, max(S - hS, 0.0), S + hS), Interval(b, b - hb, b + hb)
    )


def split_sd(noise: FilterNoise, split_derived: bool) -> float:
    """The standard deviation of the lean/ECF split about the baseline's (kg), the allowance
    :func:`intervals` adds to lean and ECF.

    The filter's ECF relaxes to the baseline's ECF within days, so an error in the baseline's
    split of the fat-free mass stays whole however many weigh-ins and fat DXAs follow, and the
    filter's own covariance forgets it: its size is the baseline's. Derived from the fixed
    share (``split_derived``, no lean or ECF given): ``noise.ffm_split_sd``, the spread of that
    rule about a published equation. Given (a measured lean or ECF, the other the remainder of
    the weight): the measurement's, ``noise.dxa_lean_sd``.
    """
    return noise.ffm_split_sd if split_derived else noise.dxa_lean_sd


def interval_columns(
    x: FloatArray, z: FloatArray, P: FloatArray, split_sd: float = 0.0, z_value: float = Z90
) -> tuple[FloatArray, ...]:
    """:func:`intervals` for many mornings at once: ``x`` (m, 3), ``z`` (m, 4), ``P`` (m, 4, 4).

    Returns the columns F low, F high, L low, L high, ECF low, ECF high, body mass low, body
    mass high, b, b low, b high (each shape (m,)).
    """
    var = np.stack([P[:, i, i] for i in range(3)], axis=1) + (x - z[:, :3]) ** 2
    var[:, 1:] += split_sd * split_sd
    h = z_value * np.sqrt(np.maximum(var, 0.0))
    S = x.sum(axis=1)
    var_S = P[:, :3, :3].sum(axis=(1, 2)) + (S - z[:, :3].sum(axis=1)) ** 2
    hS = z_value * np.sqrt(np.maximum(var_S, 0.0))
    b = z[:, 3]
    hb = z_value * np.sqrt(np.maximum(P[:, 3, 3], 0.0))
    out: list[FloatArray] = []
    for i in range(3):
        out += [np.maximum(x[:, i] - h[:, i], 0.0), x[:, i] + h[:, i]]
    return (*out, np.maximum(S - hS, 0.0), S + hS, b, b - hb, b + hb)


def forecast_spread(
    model: ControlModel,
    noise: FilterNoise,
    z0: Sequence[float],
    P0: FloatArray,
    EI: Sequence[float],
    delta: Sequence[float],
) -> FloatArray:
    """How uncertain a forecast is, day by day: the filter's prediction without measurements
    from the state ``z0`` (4,) and covariance ``P0`` (4, 4) under the daily intakes ``EI``
    (kcal/day, what the body takes in) and activities ``delta``. The covariance grows with
    the compartments' walk, each day's intake scatter about its plan and, through the bias's
    own uncertainty, an intake that may be off for good, so the bands widen with the horizon.

    Returns the standard deviation of F, L, ECF and body mass (kg) per morning, shape
    (len(EI) + 1, 4); a 90% band is the forecast +/- ``Z90`` times it.
    """
    if len(EI) != len(delta):
        raise ParameterError("delta", f"needs one value per day ({len(EI)}), got {len(delta)}")
    P = np.asarray(P0, dtype=np.float64)
    if P.shape != (4, 4):
        raise ParameterError("P0", f"expected shape (4, 4), got {P.shape}")
    return _filter_kernel.propagate(  # type: ignore[no-any-return]
        coefficients(model), noise.vector(), np.asarray(z0, dtype=np.float64), P.copy(),
        np.asarray(EI, dtype=np.float64), np.asarray(delta, dtype=np.float64),
    )  # fmt: skip


def baseline_covariance(noise: FilterNoise, bias_known: bool = False) -> FloatArray:
    """The baseline's covariance (``noise.initial_sd``); with ``bias_known`` the bias's
    variance is 0 (a stateless forecast takes its schedule as the intake eaten)."""
    sd = np.asarray(noise.initial_sd, dtype=np.float64).copy()
    if bias_known:
        sd[3] = 0.0
    return np.diag(sd * sd)


_UPPER = np.triu_indices(4)


def _pack(P: FloatArray) -> FloatArray:
    return np.asarray(P, dtype=np.float64)[_UPPER]


def _unpack(values: FloatArray) -> FloatArray:
    P = np.zeros((4, 4))
    P[_UPPER] = values
    return P + np.triu(P, 1).T


def warm_up() -> None:
    """Compile the filter kernel (or load it from numba's cache) with a tiny run."""
    from app.core.parameters import Baseline, ModelParameters

    base = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3000.0)
    model = ControlModel(ModelParameters(), base, a=0.5, b=0.0)
    logs = [DayInput(0, weight=100.0), DayInput(1, weight=100.0, EI=3000.0, delta=0.0)]
    run(model, FilterNoise(), logs, [Measurement(1, F=30.0)], last_day=2)
