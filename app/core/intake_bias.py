"""Intake bias as a state: an extended Kalman filter on z = [F, L, ECF, b, s, w, o, u]
beside the observer.

=======  ===========================================================  ==========
symbol   meaning                                                      unit
=======  ===========================================================  ==========
F, L, E  fat, lean and extracellular-fluid mass                       kg
b        intake bias: true intake minus the reference intake I_ref    kcal/day
s        the ECF set-point's offset from the baseline's (a constant   kg
         of the person: the share of the fat-free mass that is ECF
         differs between people, and the baseline's is an estimate)
w        the morning's transient water: what a weigh-in holds beyond  kg
         the tissues (salt, gut content, a weekend), fading day by
         day; the served body mass is F + L + ECF, without it
o        the home scale's offset from the clinic's (the baseline     kg
         weight is the clinic's; the daily weigh-ins read F + L +
         ECF + w + o): a constant, never learnt apart from the body
u        how far an unlogged stretch's intake is off its fill: it    kcal/day
         walks while no intake is logged and restarts at 0 on the
         next logged day (a stop in the logs is not a known intake)
I_ref    the day's logged intake; on a day without an intake log the  kcal/day
         mean logged intake of the last ``window`` days (else the
         previous reference, else the baseline's logged intake)
P        covariance of z, shape (8, 8)                                kg^2, ...
=======  ===========================================================  ==========

The body follows the observer's control model (a + bF, no eta terms) driven by the true intake
EI = I_ref + b, its ECF relaxing to the baseline's set-point plus s. The model's maintenance
(its K) is the subject's expenditure at baseline from a reference independent of the logs
(:mod:`app.core.energy_scale`), so b is what the body took in minus what was logged, up to
that reference's own error, which no weight can reveal: :func:`interval_columns` adds it to
b's interval. A day without an intake log is never read as 0 kcal: it is filled by I_ref + b
with a wider input noise. Each morning the filter predicts from the day before (RK4 for the
mean, the variational equation for the transition matrix) and updates with that morning's
weight (the tissues plus w and o, and the scale's error) and DXA (fat, and lean when
measured) as scalar Joseph-form updates. Its initial mean and covariance come from how each
baseline figure was obtained (:func:`baseline_prior`).

The filter's mean and covariance are the served estimate and its intervals; the paper's
soft-switching observer (:mod:`app.core.observer`) still runs beside it, fed the corrected
intake EI_used = I_ref + b_hat (``Filtered.intake``), and drives the controllers. Everything a
morning's filter depends on is in its :class:`FilterState`, so a replay resumes from any stored
morning and gives what a replay from the baseline gives (docs/decisions/0026).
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
        A morning weigh-in about the body's mass with its transient water (kg): the scale's
        reading-to-reading error.
    water_sd, water_rho : float
        The transient water's stationary sd (kg) and its day-to-day correlation: the shifts
        of water and gut content that a weigh-in holds beyond the tissue compartments and
        that fade over days (an AR(1) state, so a run of high mornings is not read as fat).
    scale_offset_sd : float
        The home scale's constant offset from the clinic's (kg): the prior sd of o.
    unlogged_walk_sd : float
        How fast an unlogged stretch's intake may leave its fill (kcal/day per day^0.5): the
        walk of u, so a stop in the logs widens the intervals day by day.
    outlier_sd : float
        A weigh-in whose innovation is beyond this many standard deviations is Huber-weighted
        (it moves the estimate as one at the threshold would) and the observer is fed it
        pulled in to the threshold; 0: every weigh-in taken whole. 2: 95% of weigh-ins that
        fit the model are taken whole.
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
        Model error of F, L and ECF (kg per day^0.5); the day-to-day water shifts are the
        state w's, not the ECF's walk (decision 0032).
    initial_sd : tuple of 4 floats
        The default prior's uncertainty in F, L, ECF (kg) and b (kcal/day), used when no
        :class:`Prior` is given (the service builds one by source: :func:`baseline_prior`).
    window_days : int
        Days of the intake reference and of the adherence figure.
    """

    weight_sd: float = 0.25
    water_sd: float = 0.55
    water_rho: float = 0.6
    scale_offset_sd: float = 0.3
    unlogged_walk_sd: float = 150.0
    outlier_sd: float = 2.0
    dxa_fat_sd: float = 0.7
    dxa_lean_sd: float = 1.0
    logged_intake_sd: float = 250.0
    missing_intake_sd: float = 450.0
    bias_walk_sd: float = 12.0
    compartment_walk_sd: tuple[float, float, float] = (0.03, 0.04, 0.05)
    initial_sd: tuple[float, float, float, float] = (1.5, 1.5, 1.0, 350.0)
    window_days: int = 14

    def __post_init__(self) -> None:
        for name in ("weight_sd", "dxa_fat_sd", "dxa_lean_sd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(name, f"must be > 0, got {v!r}")
        for name in ("logged_intake_sd", "missing_intake_sd", "bias_walk_sd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(name, f"must be >= 0, got {v!r}")
        for name, n in (("compartment_walk_sd", 3), ("initial_sd", 4)):
            v = getattr(self, name)
            if len(v) != n or not all(math.isfinite(s) and s >= 0 for s in v):
                raise ParameterError(name, f"must be {n} finite numbers >= 0, got {v!r}")
        for name in ("water_sd", "scale_offset_sd", "unlogged_walk_sd", "outlier_sd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(name, f"must be >= 0, got {v!r}")
        if not (math.isfinite(self.water_rho) and 0 <= self.water_rho < 1):
            raise ParameterError("water_rho", f"must be in [0, 1), got {self.water_rho!r}")
        if not 1 <= self.window_days <= 60:
            raise ParameterError("window_days", f"must be in [1, 60], got {self.window_days!r}")

    def vector(self) -> FloatArray:
        """The noise in the kernel's order (``_filter_kernel.Noise``)."""
        return np.array(
            [
                self.weight_sd, self.dxa_fat_sd, self.dxa_lean_sd, self.logged_intake_sd,
                self.missing_intake_sd, self.bias_walk_sd, *self.compartment_walk_sd,
                self.water_sd, self.water_rho, self.scale_offset_sd, self.unlogged_walk_sd,
                self.outlier_sd,
            ],
            dtype=np.float64,
        )  # fmt: skip


NZ = _filter_kernel.NZ  # the filter's states: F, L, ECF, b, s
_NP = NZ * (NZ + 1) // 2  # values in the covariance's upper triangle
_HEAD = 1 + NZ + _NP + 3  # day, z, P, reference, delta, score


@dataclass(frozen=True, slots=True)
class FilterState:
    """The filter on one morning, after that morning's weigh-in and DXA: all a replay needs to
    resume from it.

    ``z`` = (F, L, ECF, b, s, w, o, u); ``P`` the upper triangle of the covariance, row by row (36
    values); ``logged`` and ``implied`` the logged intake (NaN: not logged) and the intake the
    filter filled (I_ref + b_hat) of the ``window`` days before, oldest first (NaN before day
    0); ``reference`` the latest intake reference; ``delta`` the latest logged activity;
    ``score`` that morning's weigh-in innovation in standard deviations (NaN: not weighed).
    """

    day: int
    z: tuple[float, ...]
    P: tuple[float, ...]
    logged: tuple[float, ...]
    implied: tuple[float, ...]
    reference: float
    delta: float
    score: float = math.nan

    @property
    def covariance(self) -> FloatArray:
        """P as a symmetric (8, 8) array."""
        return _unpack(np.asarray(self.P, dtype=np.float64))

    def to_list(self) -> list[float | None]:
        """The state as a flat list (NaN as None): ``[day, *z, *P, reference, delta, score, w,
        *logged, *implied]``, for storage as JSON."""
        values = [float(self.day), *self.z, *self.P, self.reference, self.delta, self.score]
        values += [float(len(self.logged)), *self.logged, *self.implied]
        return [None if v != v else v for v in values]

    @classmethod
    def from_list(cls, values: Sequence[float | None]) -> FilterState:
        """The inverse of :meth:`to_list`; ParameterError for a list of another layout (a state
        stored by an earlier filter: its subject replays from the baseline)."""
        v = [math.nan if x is None else float(x) for x in values]
        w = int(v[_HEAD]) if len(v) > _HEAD and v[_HEAD] == v[_HEAD] else -1
        if w < 0 or len(v) != _HEAD + 1 + 2 * w:
            raise ParameterError("filter_state", f"not a {NZ}-state filter's ({len(v)} values)")
        return cls(
            day=int(v[0]),
            z=tuple(v[1 : 1 + NZ]),
            P=tuple(v[1 + NZ : 1 + NZ + _NP]),
            reference=v[1 + NZ + _NP],
            delta=v[2 + NZ + _NP],
            score=v[3 + NZ + _NP],
            logged=tuple(v[_HEAD + 1 : _HEAD + 1 + w]),
            implied=tuple(v[_HEAD + 1 + w :]),
        )


@dataclass(frozen=True, slots=True)
class Prior:
    """What the filter knows on the baseline morning before its weigh-in and DXA: the mean
    ``z`` = (F, L, ECF, b, s, w, o, u), its covariance ``P`` (8, 8), and ``reference``, the
    baseline's intake in the terms the subject logs (the first days' fill before any intake
    log)."""

    z: tuple[float, ...]
    P: FloatArray
    reference: float

    def __post_init__(self) -> None:
        if len(self.z) != NZ or np.shape(self.P) != (NZ, NZ):
            raise ParameterError(
                "prior", f"needs {NZ} states and a ({NZ}, {NZ}) covariance, got {len(self.z)}"
            )


def baseline_prior(
    F: float,
    L: float,
    ECF: float,
    *,
    fat_sd: float,
    ecf_sd: float,
    lean_sd: float | None = None,
    weight_sd: float = 0.0,
    water_sd: float = 0.0,
    offset_sd: float = 0.0,
    bias: float = 0.0,
    bias_sd: float,
    reference: float,
) -> Prior:
    """The prior of a baseline whose weight was weighed and whose compartments were each
    measured, estimated by an equation or derived as the remainder of the weight.

    Independent errors: the fat's (``fat_sd``), the ECF's (``ecf_sd``) or, when lean was
    measured (``lean_sd`` given), the lean's, the baseline weigh-in's (``weight_sd``), the
    baseline morning's transient water (``water_sd``: the weight held water that is not
    tissue), the home scale's offset from the clinic's (``offset_sd``: the daily weigh-ins
    read it, the baseline weight does not) and the bias's; the remaining compartment is the
    weight minus the other two and the water, so it carries their errors with the opposite
    sign. The ECF set-point's offset s starts as the ECF's own error (the baseline is at
    steady state) and stays: the model's ECF relaxes to it, so no weight forgets it. The bias
    (kcal/day) is ``bias`` +/- ``bias_sd``.
    """
    for name, v in (
        ("fat_sd", fat_sd),
        ("ecf_sd", ecf_sd),
        ("weight_sd", weight_sd),
        ("water_sd", water_sd),
        ("offset_sd", offset_sd),
        ("bias_sd", bias_sd),
        ("lean_sd", 0.0 if lean_sd is None else lean_sd),
    ):
        if not (math.isfinite(v) and v >= 0):
            raise ParameterError(name, f"must be finite and >= 0, got {v!r}")  # fmt: skip
    # rows: F, L, ECF, b, s, w, o, u; columns: the independent errors (fat, ECF or lean,
    # weight, bias, water, offset)
    T = np.zeros((NZ, 6))
    T[0, 0] = 1.0
    remainder = (-1.0, -1.0, 1.0, 0.0, -1.0, 0.0)
    if lean_sd is None:  # ECF measured or by its equation, lean the remainder
        T[2, 1] = 1.0
        T[1] = remainder
        second = ecf_sd
    else:  # lean measured, ECF the remainder
        T[1, 1] = 1.0
        T[2] = remainder
        second = lean_sd
    T[3, 3] = 1.0
    T[4] = T[2]
    T[5, 4] = 1.0
    T[6, 5] = 1.0
    sd = np.array([fat_sd, second, weight_sd, bias_sd, water_sd, offset_sd], dtype=np.float64)
    P = (T * sd**2) @ T.T
    return Prior((F, L, ECF, bias, 0.0, 0.0, 0.0, 0.0), 0.5 * (P + P.T), reference)


def default_prior(model: ControlModel, noise: FilterNoise) -> Prior:
    """The prior from ``noise.initial_sd`` about the model's baseline (fat, ECF and bias
    independent, lean the remainder of the weight): for a core run without sources."""
    base = model.baseline
    sF, _, sE, sb = noise.initial_sd
    return baseline_prior(
        base.F, base.L, base.ECF, fat_sd=sF, ecf_sd=sE, water_sd=noise.water_sd,
        offset_sd=noise.scale_offset_sd, bias_sd=sb, reference=base.EI,
    )  # fmt: skip


def initial_state(
    model: ControlModel, noise: FilterNoise, prior: Prior | None = None
) -> FilterState:
    """The filter at the baseline morning (day 0), before its weigh-in and DXA are used."""
    if prior is None:
        prior = default_prior(model, noise)
    w = noise.window_days
    return FilterState(
        day=0,
        z=tuple(float(v) for v in prior.z),
        P=tuple(_pack(prior.P).tolist()),
        logged=(math.nan,) * w,
        implied=(math.nan,) * w,
        reference=prior.reference,
        delta=model.baseline.delta,
    )


class Filtered(NamedTuple):
    """The filter over consecutive mornings ``day[0] .. day[-1]`` (shape (m,) unless said).

    ``z`` (m, 8) and ``P`` (m, 8, 8) per morning after its measurements; ``intake`` and
    ``delta`` the inputs of each day as the observer is to be fed them (I_ref + b_hat, and the
    latest logged activity where none was logged; the last morning's are those the filter
    would fill for the day it starts); ``adherence`` the logged share of the implied intake
    over the window before each morning (NaN when no day is in the window); ``states`` the
    :class:`FilterState` of each morning, built on demand by :meth:`state`; ``weight`` each
    morning's weigh-in as the observer is to be fed it (the reading, an outlier pulled in to
    the Huber threshold, less the filter's transient water and scale offset: the tissues'
    weight; the first morning of a resumed run: the reading) and ``score`` its innovation in
    standard deviations (NaN: not weighed).
    """

    day: IntArray
    z: FloatArray
    P: FloatArray
    intake: FloatArray
    delta: FloatArray
    adherence: FloatArray
    memory: FloatArray  # (m, 2 + 2 w): reference, delta, logged window, implied window
    weight: FloatArray
    score: FloatArray
    reading: FloatArray  # the weigh-in of each morning as read (NaN: none)

    def state(self, i: int) -> FilterState:
        """The :class:`FilterState` of morning ``i`` (an index into these arrays)."""
        w = (self.memory.shape[1] - 2) // 2
        mem = self.memory[i]
        return FilterState(
            day=int(self.day[i]),
            z=tuple(float(v) for v in self.z[i]),
            P=tuple(_pack(self.P[i]).tolist()),
            reference=float(mem[0]),
            delta=float(mem[1]),
            logged=tuple(mem[2 : 2 + w].tolist()),
            implied=tuple(mem[2 + w :].tolist()),
            score=float(self.score[i]),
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
                self.score[:, None],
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
    prior: Prior | None = None,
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
    prior : Prior, optional
        The baseline's prior (a replay from the baseline); None: :func:`default_prior`.

    Raises
    ------
    ParameterError
        A log before day 0 or two on one day, two measurements on one day, a start whose window
        differs from ``noise.window_days``.
    """
    first = 0 if start is None else start.day
    state = initial_state(model, noise, prior) if start is None else start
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
    Z, P, intake, delta, adherence, memory, fed, score = _filter_kernel.run_filter(
        coefficients(model), noise.vector(), first, start is None,
        np.array(state.z, dtype=np.float64), state.covariance, memory0,
        W, EI, D, mday, mF, mL,
    )  # fmt: skip
    if start is not None:
        score[0] = start.score  # the resumed morning's weigh-in was scored when it was run
    day = np.arange(first, first + m, dtype=np.int64)
    return Filtered(day, Z, P, intake, delta, adherence, memory, fed, score, W)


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
    z: FloatArray, P: FloatArray, scale_sd: float = 0.0, z_value: float = Z90
) -> Intervals:
    """The filter's estimate of one morning with its 90% intervals, from ``z`` (8,) and ``P``
    (8, 8): :func:`interval_columns` for one morning."""
    cols = interval_columns(np.asarray(z)[None, :], np.asarray(P)[None, :, :], scale_sd, z_value)
    v = [float(c[0]) for c in cols]
    return Intervals(
        Interval(v[0], v[1], v[2]), Interval(v[3], v[4], v[5]), Interval(v[6], v[7], v[8]),
        Interval(v[9], v[10], v[11]), Interval(v[12], v[13], v[14]),
    )  # fmt: skip


def interval_columns(
    z: FloatArray, P: FloatArray, scale_sd: float = 0.0, z_value: float = Z90
) -> tuple[FloatArray, ...]:
    """The filter's estimate with 90% intervals for many mornings at once: ``z`` (m, 8), ``P``
    (m, 8, 8).

    Each compartment is z_i +/- z90 sqrt(P_ii), body mass the sum with the sum of the
    compartments' covariance. The bias's variance adds ``scale_sd`` squared (kcal/day): the
    error of the maintenance the model's energy scale rests on, which the weights identify only
    together with the bias (they see the imbalance, not the absolute intake), so it never
    shrinks.

    Returns the columns F, F low, F high, L, L low, L high, ECF, ECF low, ECF high, body mass,
    body mass low, body mass high, b, b low, b high (each shape (m,)).
    """
    out: list[FloatArray] = []
    for i in range(3):
        h = z_value * np.sqrt(np.maximum(P[:, i, i], 0.0))
        out += [z[:, i], np.maximum(z[:, i] - h, 0.0), z[:, i] + h]
    S = z[:, :3].sum(axis=1)
    hS = z_value * np.sqrt(np.maximum(P[:, :3, :3].sum(axis=(1, 2)), 0.0))
    out += [S, np.maximum(S - hS, 0.0), S + hS]
    b = z[:, 3]
    hb = z_value * np.sqrt(np.maximum(P[:, 3, 3], 0.0) + scale_sd * scale_sd)
    return (*out, b, b - hb, b + hb)


def forecast_spread(
    model: ControlModel,
    noise: FilterNoise,
    z0: Sequence[float],
    P0: FloatArray,
    EI: Sequence[float],
    delta: Sequence[float],
) -> FloatArray:
    """How uncertain a forecast is, day by day: the filter's prediction without measurements
    from the state ``z0`` (8,) and covariance ``P0`` (8, 8) under the daily intakes ``EI``
    (kcal/day, what the body takes in) and activities ``delta``. The covariance grows with
    the compartments' walk, each day's intake scatter about its plan and, through the bias's
    own uncertainty, an intake that may be off for good, so the bands widen with the horizon.

    Returns the standard deviation of F, L, ECF and body mass (kg) per morning, shape
    (len(EI) + 1, 4); a 90% band is the forecast +/- ``Z90`` times it.
    """
    if len(EI) != len(delta):
        raise ParameterError("delta", f"needs one value per day ({len(EI)}), got {len(delta)}")
    P = np.asarray(P0, dtype=np.float64)
    if P.shape != (NZ, NZ):
        raise ParameterError("P0", f"expected shape ({NZ}, {NZ}), got {P.shape}")
    return _filter_kernel.propagate(  # type: ignore[no-any-return]
        coefficients(model), noise.vector(), np.asarray(z0, dtype=np.float64), P.copy(),
        np.asarray(EI, dtype=np.float64), np.asarray(delta, dtype=np.float64),
    )  # fmt: skip


def baseline_covariance(prior: Prior, bias_known: bool = False) -> FloatArray:
    """The prior's covariance; with ``bias_known`` the bias's variance is 0 (a stateless
    forecast takes its schedule as the intake eaten)."""
    P = np.array(prior.P, dtype=np.float64)
    if bias_known:
        P[3, :] = 0.0
        P[:, 3] = 0.0
    return P


_UPPER = np.triu_indices(NZ)


def _pack(P: FloatArray) -> FloatArray:
    return np.asarray(P, dtype=np.float64)[_UPPER]


def _unpack(values: FloatArray) -> FloatArray:
    P = np.zeros((NZ, NZ))
    P[_UPPER] = values
    return P + np.triu(P, 1).T


def warm_up() -> None:
    """Compile the filter's kernels, the run and the forecast's spread (or load them from
    numba's cache), with a tiny run of each; the web app calls it at start-up so no request
    does."""
    from app.core.parameters import Baseline, ModelParameters

    base = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3000.0)
    model = ControlModel(ModelParameters(), base, a=0.5, b=0.0)
    logs = [DayInput(0, weight=100.0), DayInput(1, weight=100.0, EI=3000.0, delta=0.0)]
    run(model, FilterNoise(), logs, [Measurement(1, F=30.0)], last_day=2)
    P0 = np.eye(NZ)
    forecast_spread(model, FilterNoise(), [30.0, 45.0, 25.0, 0.0, 0.0, 0.0, 0.0, 0.0], P0,
                    [3000.0], [0.0])  # fmt: skip
